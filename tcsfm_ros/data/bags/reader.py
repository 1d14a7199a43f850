"""BagReader: camera frames, CameraInfos and trajectories from a bag of any storage format.

See :mod:`tcsfm_ros.data.bags` for what is read and how errors are reported.
"""

from bisect import bisect_right
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np

from tcsfm_ros.camera.images import decode_image, IMAGE_MSGTYPE
from tcsfm_ros.data.bags.messages import camera_info_from_msg, header_stamp, pose_msg_to_matrix
from tcsfm_ros.data.bags.records import (BagError, CAMERA_INFO_MSGTYPE, CameraFrame,
                                         CameraInfoData, FrameError, IMAGE_MSGTYPES,
                                         POSE_MSGTYPES, POSE_STAMPED_MSGTYPE, PoseSample,
                                         TF_MSGTYPE, TRANSFORM_STAMPED_MSGTYPE)
from tcsfm_ros.data.bags.storage import open_source
from tcsfm_ros.data.bags.tf_chain import DynamicEdges, sample_chain, StaticEdges, strip_frame


class BagReader:
    """Read camera frames and poses from a ROS 1 or ROS 2 bag; a context manager.

    Args:
        path: a ROS 1 ``.bag`` file, a rosbag2 folder (with ``metadata.yaml``) or a bare
            ``.mcap`` / ``.db3`` file.

    Raises:
        BagError: missing or unreadable bag (naming the path).

    """

    def __init__(self, path):
        self.path = Path(path)
        self._source = open_source(self.path)

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._source is not None:
            self._source.close()
            self._source = None

    @property
    def truncated(self) -> bool:
        """Whether the bag was cut short (only its leading messages can be read)."""
        return self._open().truncation is not None

    def _open(self):
        if self._source is None:
            raise BagError(self.path, 'bag reader is closed')
        return self._source

    def topics(self) -> Dict[str, str]:
        """Return topic name -> message type (``'sensor_msgs/msg/Image'``...)."""
        return dict(self._open().topics)

    def _topics_of(self, msgtypes) -> List[str]:
        return sorted(t for t, m in self._open().topics if m in msgtypes)

    def _messages(self, topic: str, raise_on_truncation: bool = True,
                  raise_on_storage_error: bool = True):
        """Yield ``(index, msgtype, bag_time_ns, msg)`` for one topic, in bag order.

        A storage error (a corrupt chunk or page) raises :class:`BagError`, or just ends the
        messages without ``raise_on_storage_error``.
        """
        source = self._open()
        index = 0
        for item, storage_error in _guarded(source.messages([topic])):
            if storage_error is not None:
                if not raise_on_storage_error:
                    return
                raise BagError(self.path, f'bag unreadable after the previous message '
                               f'({_describe(storage_error)})', topic, index) from storage_error
            _, msgtype, bag_time, raw = item
            try:
                msg = source.deserialize(raw, msgtype)
            except Exception as err:  # noqa: B902 - serde errors of any kind
                raise BagError(self.path, f'cannot deserialise {msgtype} ({err})', topic,
                               index) from err
            yield index, msgtype, bag_time, msg
            index += 1
        if raise_on_truncation and source.truncation is not None:
            raise BagError(self.path, f'the bag is truncated or damaged after message '
                           f'{source.message_count} ({source.truncation}); the {index} '
                           'earlier messages of this topic were delivered', topic, index)

    def _require_topic(self, topic: str, msgtypes) -> str:
        topics = self.topics()
        if topic not in topics:
            raise BagError(self.path, f'no topic {topic!r}; topics of type '
                           f'{"/".join(msgtypes)}: {self._topics_of(msgtypes)}')
        if topics[topic] not in msgtypes:
            raise BagError(self.path, f'topic {topic!r} is {topics[topic]}, not one of '
                           f'{list(msgtypes)}')
        return topic

    def pick_image_topic(self, image_topic: Optional[str] = None) -> str:
        """Return the image topic to read: ``image_topic`` checked, or the bag's only one.

        Raises:
            BagError: ``image_topic`` is missing or not an Image/CompressedImage topic; none
                given and the bag has no image topic or several (naming them).
        """
        if image_topic is not None:
            return self._require_topic(image_topic, IMAGE_MSGTYPES)
        candidates = self._topics_of(IMAGE_MSGTYPES)
        if len(candidates) == 1:
            return candidates[0]
        if not candidates:
            raise BagError(self.path, f'no Image or CompressedImage topic (topics: '
                           f'{self.topics()})')
        raise BagError(self.path, f'several image topics, pass image_topic= one of {candidates}')

    def pick_info_topic(self, image_topic: str,
                        info_topic: Optional[str] = None) -> Optional[str]:
        """Return the CameraInfo topic of ``image_topic`` (None: the bag has none).

        ``info_topic`` is checked; None picks the sibling ``.../camera_info`` or the bag's
        only CameraInfo topic (several and no sibling: :class:`BagError`).
        """
        if info_topic is not None:
            return self._require_topic(info_topic, (CAMERA_INFO_MSGTYPE,))
        candidates = self._topics_of((CAMERA_INFO_MSGTYPE,))
        base = image_topic[:-len('/compressed')] if image_topic.endswith('/compressed') \
            else image_topic
        sibling = base.rsplit('/', 1)[0] + '/camera_info'
        if sibling in candidates:
            return sibling
        if len(candidates) <= 1:
            return candidates[0] if candidates else None
        raise BagError(self.path, f'several CameraInfo topics and none next to {image_topic!r}; '
                       f'pass info_topic= one of {candidates}')

    def camera_infos(self, topic: str) -> List[CameraInfoData]:
        """Return every CameraInfo of ``topic`` that was recorded, in bag order."""
        return self._camera_infos(topic, complete=True)

    def _camera_infos(self, topic: str, complete: bool) -> List[CameraInfoData]:
        """Return the CameraInfos of ``topic``; without ``complete``, those before a break.

        The image iterators read the CameraInfos first: where the bag breaks (a corrupt chunk
        or page) they keep those before the break, so that the frames before it are still
        delivered and the image stream reports the break itself.
        """
        self._require_topic(topic, (CAMERA_INFO_MSGTYPE,))
        infos = []
        for index, _, bag_time, msg in self._messages(topic, raise_on_truncation=False,
                                                      raise_on_storage_error=complete):
            try:
                infos.append(camera_info_from_msg(msg, bag_time))
            except (AttributeError, ValueError) as err:
                raise BagError(self.path, f'malformed CameraInfo ({err})', topic, index) from err
        return infos

    def frames(self, image_topic: Optional[str] = None,
               info_topic: Optional[str] = None) -> Iterator[CameraFrame]:
        """Iterate over the decoded images of one topic, in bag order.

        Args:
            image_topic: an Image or CompressedImage topic; None picks the bag's only one.
            info_topic: its CameraInfo topic; None picks the sibling ``.../camera_info`` or
                the bag's only CameraInfo topic (none: frames carry no intrinsics).

        Returns:
            An iterator of :class:`CameraFrame`. Topic choice is checked now; a message that
            cannot be decoded raises :class:`BagError` (topic, index) when reached, after
            all earlier frames, and so does the end of a truncated bag.

        """
        image_topic, infos = self._image_stream(image_topic, info_topic)
        return self._frames(image_topic, infos)

    def _image_stream(self, image_topic: Optional[str],
                      info_topic: Optional[str]) -> Tuple[str, List[CameraInfoData]]:
        """Pick the image topic and read its CameraInfos (those before a break), by stamp."""
        image_topic = self.pick_image_topic(image_topic)
        info_topic = self.pick_info_topic(image_topic, info_topic)
        infos = self._camera_infos(info_topic, complete=False) if info_topic else []
        # Latest CameraInfo at or before a stamp: stable sort keeps bag order among equals.
        return image_topic, sorted(infos, key=lambda info: info.stamp_ns)

    def _frames(self, topic: str, infos: List[CameraInfoData]) -> Iterator[CameraFrame]:
        info_stamps = [info.stamp_ns for info in infos]
        for index, msgtype, bag_time, msg in self._messages(topic):
            try:
                image, kind = decode_image(msgtype, msg)
                frame = _camera_frame(index, header_stamp(msg, bag_time), msgtype, msg, image,
                                      kind, infos, info_stamps)
            except (AttributeError, ValueError) as err:
                raise BagError(self.path, str(err), topic, index) from err
            yield frame

    def frames_with_errors(self, image_topic: Optional[str] = None,
                           info_topic: Optional[str] = None) -> Iterator:
        """Iterate over one image topic like :meth:`frames`, yielding errors instead of raising.

        Each image message gives either a :class:`CameraFrame` or a :class:`FrameError` (it
        cannot be deserialised or decoded); reading goes on with the next message. A storage
        error or the end of a truncated bag gives a last, ``fatal`` :class:`FrameError`. Topic
        choice and the CameraInfo topic are checked now (``BagError``), as in :meth:`frames`.
        """
        image_topic, infos = self._image_stream(image_topic, info_topic)
        return _iterate_with_errors(self._open(), image_topic, infos)

    def message_count(self, topic: str) -> Optional[int]:
        """Return how many messages ``topic`` has according to the bag's index (None: unknown)."""
        counter = getattr(self._open(), 'topic_message_count', None)
        return None if counter is None else counter(topic)

    def poses(self, topic: Optional[str] = None, parent: Optional[str] = None,
              child: Optional[str] = None) -> List[PoseSample]:
        """Read a trajectory.

        Args:
            topic: a PoseStamped / PoseWithCovarianceStamped / TransformStamped / Odometry
                topic, or a TFMessage topic. None: with ``parent`` and ``child`` the TF
                topics, otherwise the bag's only pose topic.
            parent: TF chain parent frame (TF only).
            child: TF chain child frame (TF only).

        Returns:
            Samples in bag order. PoseStamped and PoseWithCovarianceStamped carry no child
            frame (``child_frame_id == ''``). A TF chain ``parent -> ... -> child`` (through
            their common ancestor; ``/tf_static`` edges are constant) is sampled at the
            stamps of its dynamic edge nearest the child; the other dynamic edges are
            interpolated (linear / slerp) and stamps outside their time span are dropped,
            as tf2 refuses to extrapolate. An all-static chain gives one sample stamped 0.

        Raises:
            BagError: unknown or ambiguous topic, no chain, malformed message, or a
                truncated bag (``partial`` holds the samples read before the end).

        """
        tf_topics = self._topics_of((TF_MSGTYPE,))
        if topic is None and parent is None and child is None:
            candidates = self._topics_of(POSE_MSGTYPES)
            if len(candidates) != 1:
                hint = (f'several pose topics, pass topic= one of {candidates}' if candidates
                        else 'no pose topic')
                if tf_topics:
                    hint += f' (or parent= and child= for a chain through {tf_topics})'
                raise BagError(self.path, hint)
            topic = candidates[0]
        if topic is not None and self.topics().get(topic) != TF_MSGTYPE:
            self._require_topic(topic, POSE_MSGTYPES)
            if parent is not None or child is not None:
                raise BagError(self.path, 'parent/child select a TF chain; they do not apply '
                               f'to the {self.topics()[topic]} topic {topic!r}', topic)
            return self._pose_topic(topic)
        if parent is None or child is None:
            raise BagError(self.path, 'a TF trajectory needs both parent= and child= frames',
                           topic)
        if topic is None:
            if not tf_topics:
                raise BagError(self.path, f'no TFMessage topic (topics: {self.topics()})')
            chain_topics = tf_topics
        else:
            chain_topics = sorted({topic} | {t for t in tf_topics if t.endswith('tf_static')})
        return self._tf_chain(chain_topics, strip_frame(parent), strip_frame(child))

    def _pose_topic(self, topic: str) -> List[PoseSample]:
        samples: List[PoseSample] = []
        try:
            for index, msgtype, bag_time, msg in self._messages(topic):
                try:
                    if msgtype == TRANSFORM_STAMPED_MSGTYPE:
                        matrix = pose_msg_to_matrix(msg.transform)
                    elif msgtype == POSE_STAMPED_MSGTYPE:
                        matrix = pose_msg_to_matrix(msg.pose)
                    else:
                        matrix = pose_msg_to_matrix(msg.pose.pose)
                except (AttributeError, ValueError) as err:
                    raise BagError(self.path, f'malformed {msgtype} ({err})', topic,
                                   index) from err
                samples.append(PoseSample(
                    stamp_ns=header_stamp(msg, bag_time), parent_T_child=matrix,
                    frame_id=str(msg.header.frame_id),
                    child_frame_id=str(getattr(msg, 'child_frame_id', ''))))
        except BagError as err:
            err.partial = samples
            raise
        return samples

    def _tf_chain(self, topics: List[str], parent: str, child: str) -> List[PoseSample]:
        """Sample ``parent_T_child`` through the TF tree of ``topics`` (see :meth:`poses`)."""
        static, dynamic, error = self._tf_edges(topics)
        samples = sample_chain(static, dynamic, parent, child, self.path, topics)
        if error is not None:
            error.partial = samples
            raise error
        return samples

    def _tf_edges(self, topics: List[str]) -> Tuple[StaticEdges, DynamicEdges,
                                                    Optional[BagError]]:
        """Read the TF edges of ``topics`` (``*tf_static`` topics give static edges).

        Returns ``(static, dynamic, error)``; ``error`` is the truncation :class:`BagError`
        of a bag cut short (the edges read before it are kept), else None.
        """
        dynamic: DynamicEdges = {}
        static: StaticEdges = {}
        error = None
        for topic in topics:
            is_static = topic.endswith('tf_static')
            try:
                for index, _, bag_time, msg in self._messages(topic):
                    for transform in msg.transforms:
                        edge = (strip_frame(str(transform.header.frame_id)),
                                strip_frame(str(transform.child_frame_id)))
                        try:
                            matrix = pose_msg_to_matrix(transform.transform)
                        except (AttributeError, ValueError) as err:
                            raise BagError(self.path, f'malformed transform {edge} ({err})',
                                           topic, index) from err
                        if is_static:
                            static[edge] = matrix
                        else:
                            stamp = header_stamp(transform, bag_time)
                            dynamic.setdefault(edge, {})[stamp] = matrix
            except BagError as err:
                if err.reason.startswith('the bag is truncated'):
                    error = err
                else:
                    raise
        return static, dynamic, error


def _guarded(stream: Iterator) -> Iterator[Tuple[Optional[tuple], Optional[Exception]]]:
    """Yield ``(item, None)`` per item of a message stream, then ``(None, error)`` on failure.

    The error is a storage error (a corrupt chunk or page); the stream ends there.
    """
    while True:
        try:
            item = next(stream)
        except StopIteration:
            return
        except Exception as err:  # noqa: B902 - storage errors of any kind
            yield None, err
            return
        yield item, None


def _describe(error: Exception) -> str:
    return f'{type(error).__name__}: {error}'


def _camera_frame(index: int, stamp: int, msgtype: str, msg, image: np.ndarray, kind: str,
                  infos: List[CameraInfoData], info_stamps: List[int]) -> CameraFrame:
    """Build the CameraFrame of a decoded image with the latest CameraInfo at its stamp."""
    source_encoding = msg.encoding if msgtype == IMAGE_MSGTYPE else msg.format
    position = bisect_right(info_stamps, stamp)
    info = infos[position - 1] if position else None
    intrinsics = info.intrinsics(image.shape[1], image.shape[0]) if info else None
    return CameraFrame(index=index, stamp_ns=stamp, image=image, encoding=kind,
                       frame_id=str(msg.header.frame_id), intrinsics=intrinsics,
                       camera_info=info, source_encoding=str(source_encoding))


def _iterate_with_errors(source, topic: str, infos: List[CameraInfoData]) -> Iterator:
    """Yield a CameraFrame or a FrameError per message of ``topic`` (see frames_with_errors)."""
    info_stamps = [info.stamp_ns for info in infos]
    index, bag_time = 0, 0
    for item, storage_error in _guarded(source.messages([topic])):
        if storage_error is not None:
            yield FrameError(index, int(bag_time), topic, f'bag unreadable after the previous '
                             f'message ({_describe(storage_error)})', fatal=True)
            return
        _, msgtype, bag_time, raw = item
        try:
            msg = source.deserialize(raw, msgtype)
        except Exception as err:  # noqa: B902 - serde errors of any kind
            yield FrameError(index, int(bag_time), topic,
                             f'cannot deserialise {msgtype} ({type(err).__name__}: {err})')
            index += 1
            continue
        try:
            stamp = header_stamp(msg, bag_time)
        except (AttributeError, TypeError, ValueError) as err:
            stamp = int(bag_time)
            yield FrameError(index, stamp, topic, f'malformed {msgtype} ({err})')
            index += 1
            continue
        try:
            image, kind = decode_image(msgtype, msg)
            frame = _camera_frame(index, stamp, msgtype, msg, image, kind, infos, info_stamps)
        except (AttributeError, ValueError) as err:
            yield FrameError(index, stamp, topic, str(err))
            index += 1
            continue
        yield frame
        index += 1
    if source.truncation is not None:
        yield FrameError(index, int(bag_time), topic, f'the bag is truncated or damaged after '
                         f'message {source.message_count} ({source.truncation})', fatal=True)
