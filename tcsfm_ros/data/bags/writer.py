"""Write rosbag2 folders: :func:`write_bag` (frames + ground truth) and :class:`BagWriter`.

Both write a rosbag2 folder (MCAP by default, sqlite3 optional, metadata version 8, message
definitions embedded) through the newest ROS 2 typestore, every message with its stamp as bag
time, and ``/clock`` (``rosgraph_msgs/msg/Clock``) whenever the stamp advances (optional).
"""

from pathlib import Path
import shutil
from typing import Dict, Iterable, Optional, Sequence, Tuple

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from tcsfm_ros.camera.images import IMAGE_MSGTYPE
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.bags.messages import (camera_info_msg, depth_image_content, ground_truth_msg,
                                          header_msg, image_content, image_msg, odometry_content,
                                          odometry_msg, pose_msg, time_msg, transform_msg)
from tcsfm_ros.data.bags.records import (CAMERA_INFO_MSGTYPE, CameraFrame, CameraInfoData,
                                         CLOCK_MSGTYPE, DEPTH_ENCODING, ODOMETRY_MSGTYPE,
                                         PATH_MSGTYPE, POSE_STAMPED_MSGTYPE, PoseSample,
                                         TF_MSGTYPE, TRANSFORM_STAMPED_MSGTYPE)
from tcsfm_ros.data.bags.typestores import newest_typestore

_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


def _storage_plugin(storage: str):
    if storage not in _PLUGINS:
        raise ValueError(f'storage must be one of {sorted(_PLUGINS)}, got {storage!r}')
    return _PLUGINS[storage]


def _frame_camera_info(frame: CameraFrame) -> CameraInfoData:
    """Choose the CameraInfo written for a frame (see :func:`write_bag`); else ValueError."""
    height, width = np.asarray(frame.image).shape[:2]
    info = frame.camera_info
    if info is not None and (frame.intrinsics is None or info.intrinsics() == frame.intrinsics):
        chosen = info
    elif frame.intrinsics is not None:
        if info is not None and np.any(np.asarray(info.d) != 0):
            raise ValueError(f'frame {frame.index}: intrinsics differ from its distorted '
                             'camera_info; drop one of them')
        chosen = CameraInfoData.from_intrinsics(frame.intrinsics)
    else:
        raise ValueError(f'frame {frame.index} has no intrinsics (nor camera_info); a bag '
                         'needs them for its CameraInfo')
    if (chosen.width, chosen.height) != (width, height):
        raise ValueError(f'frame {frame.index}: calibration is for {chosen.width}x'
                         f'{chosen.height} but the image is {width}x{height}')
    return chosen


def write_bag(path, frames: Iterable[CameraFrame], poses: Iterable[PoseSample] = (), *,
              image_topic: str = '/camera/image_raw', info_topic: str = '/camera/camera_info',
              gt_topic: str = '/ground_truth/pose', frame_id: str = 'camera_optical_frame',
              storage: str = 'mcap', clock: bool = True,
              gt_msgtype: str = POSE_STAMPED_MSGTYPE) -> int:
    """Write frames (+ ground truth) to a new rosbag2 folder.

    Args:
        path: the bag folder to create (must not exist); MCAP writes ``<path>/<name>.mcap``.
        frames: frames in non-decreasing stamp order, each with ``intrinsics`` or
            ``camera_info`` (written as CameraInfo: the frame's ``camera_info`` verbatim when
            it agrees with ``intrinsics``, else plumb_bob with D = 0, R = I, P = [K | 0]).
            Images are written raw in their ``encoding`` (``mono8``, ``mono16`` little
            endian, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``) with ``step = width * bpp``.
            Each frame's CameraInfo is written just before its image (same stamp).
        poses: ground truth; written in stamp order, interleaved with the frames.
        image_topic: Image topic.
        info_topic: CameraInfo topic.
        gt_topic: ground-truth topic (only created when there are poses).
        frame_id: header frame of Image and CameraInfo for frames whose ``frame_id`` is
            empty.
        storage: ``'mcap'`` or ``'sqlite3'``.
        clock: also write ``/clock`` (rosgraph_msgs/msg/Clock) once per distinct stamp,
            before the messages of that stamp.
        gt_msgtype: ``'geometry_msgs/msg/PoseStamped'`` (header frame = ``frame_id`` of the
            sample; the child frame is not stored) or ``'nav_msgs/msg/Odometry'`` (keeps
            ``child_frame_id``; twist and covariances are left zero: not known).

    Returns:
        The number of frames written.

    Raises:
        FileExistsError: ``path`` exists.
        ValueError: bad arguments or a frame/pose that cannot be written (naming it); the
            partial output folder is removed.

    """
    path = Path(path)
    plugin = _storage_plugin(storage)
    if gt_msgtype not in (POSE_STAMPED_MSGTYPE, ODOMETRY_MSGTYPE):
        raise ValueError(f'gt_msgtype must be {POSE_STAMPED_MSGTYPE} or {ODOMETRY_MSGTYPE}, '
                         f'got {gt_msgtype!r}')
    if path.exists():
        raise FileExistsError(f'{path} exists; write_bag creates a new bag folder')
    poses = sorted(poses, key=lambda pose: int(pose.stamp_ns))
    store = newest_typestore()
    try:
        with Writer(path, version=8, storage_plugin=plugin) as writer:
            count = _write(writer, store, frames, poses, image_topic, info_topic, gt_topic,
                           frame_id, clock, gt_msgtype)
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        raise
    return count


def _write(writer, store, frames, poses, image_topic, info_topic, gt_topic, frame_id, clock,
           gt_msgtype) -> int:
    """Write the frames' CameraInfo and Image, the poses interleaved by stamp; return the count."""
    types = store.types
    connections = {}
    state = {'clock': None}

    def put(topic, msgtype, msg, stamp):
        if clock and (state['clock'] is None or stamp > state['clock']):
            clock_msg = types[CLOCK_MSGTYPE](clock=time_msg(types, stamp))
            _write_message(writer, connections, store, '/clock', CLOCK_MSGTYPE, clock_msg, stamp)
            state['clock'] = stamp
        _write_message(writer, connections, store, topic, msgtype, msg, stamp)

    pose_index = 0
    last_stamp = None
    count = 0
    for frame in frames:
        stamp = int(frame.stamp_ns)
        if stamp < 0 or (last_stamp is not None and stamp < last_stamp):
            raise ValueError(f'frame {frame.index}: stamp {stamp} ns is negative or earlier '
                             f'than the previous frame ({last_stamp} ns)')
        last_stamp = stamp
        content = image_content(frame)
        info = _frame_camera_info(frame)
        while pose_index < len(poses) and int(poses[pose_index].stamp_ns) <= stamp:
            put(gt_topic, gt_msgtype, ground_truth_msg(types, poses[pose_index], gt_msgtype),
                int(poses[pose_index].stamp_ns))
            pose_index += 1
        frame_name = frame.frame_id or frame_id
        # CameraInfo before its image: a live subscriber (tcsfm play into vo_node) then has
        # the camera model when the first image arrives.
        put(info_topic, CAMERA_INFO_MSGTYPE,
            camera_info_msg(types, header_msg(types, stamp, frame_name), info), stamp)
        put(image_topic, IMAGE_MSGTYPE,
            image_msg(types, header_msg(types, stamp, frame_name), content), stamp)
        count += 1
    for pose in poses[pose_index:]:
        put(gt_topic, gt_msgtype, ground_truth_msg(types, pose, gt_msgtype), int(pose.stamp_ns))
    return count


def _write_message(writer, connections, store, topic, msgtype, msg, stamp):
    if topic not in connections:
        connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
    writer.write(connections[topic], stamp, store.serialize_cdr(msg, msgtype))


class BagWriter:
    """Write a new rosbag2 folder message by message through the rosbags typestore.

    Builders for the messages the VO node publishes (Odometry, Path, 32FC1 depth Image,
    CameraInfo, TF) plus :meth:`write` for any message object built from :attr:`types`.
    Every message is written with its stamp as bag time; with ``clock`` a
    ``rosgraph_msgs/msg/Clock`` is written on ``/clock`` whenever the stamp advances. A context
    manager; the folder must not exist, and it is removed if writing fails inside ``with``.

    Args:
        path: the bag folder to create.
        storage: ``'mcap'`` (default) or ``'sqlite3'``.
        clock: also write ``/clock``.

    """

    def __init__(self, path, storage: str = 'mcap', clock: bool = True):
        plugin = _storage_plugin(storage)
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'{self.path} exists; BagWriter creates a new bag folder')
        self.store = newest_typestore()
        self.types = self.store.types
        self._writer = Writer(self.path, version=8, storage_plugin=plugin)
        self._writer.open()
        self._connections = {}
        self._clock = clock
        self._clock_ns = None
        self.counts: Dict[str, int] = {}

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, *exc_info) -> None:
        self.close()
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)

    def close(self) -> None:
        """Finish the bag (writes metadata.yaml); idempotent."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    # -- generic ------------------------------------------------------------------------
    def write(self, topic: str, msgtype: str, msg, stamp_ns: int) -> None:
        """Serialise ``msg`` (a :attr:`types` object of ``msgtype``) to ``topic`` at a stamp."""
        self.write_serialized(topic, msgtype, None, stamp_ns, msg)

    def write_serialized(self, topic: str, msgtype: str, data: Optional[bytes], stamp_ns: int,
                         msg=None) -> None:
        """Write CDR bytes ``data`` of ``msgtype`` (as received off the wire) at a stamp.

        ``/clock`` is written as by :meth:`write`; with ``data`` None, ``msg`` is serialised.
        """
        if self._writer is None:
            raise ValueError(f'{self.path}: BagWriter is closed')
        stamp_ns = int(stamp_ns)
        if self._clock and (self._clock_ns is None or stamp_ns > self._clock_ns):
            clock_msg = self.types[CLOCK_MSGTYPE](clock=self.time(stamp_ns))
            self._put('/clock', CLOCK_MSGTYPE, self.store.serialize_cdr(clock_msg,
                                                                        CLOCK_MSGTYPE), stamp_ns)
            self._clock_ns = stamp_ns
        self._put(topic, msgtype, bytes(data) if data is not None else
                  self.store.serialize_cdr(msg, msgtype), stamp_ns)

    def _put(self, topic, msgtype, data: bytes, stamp_ns):
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                                   typestore=self.store)
        self._writer.write(self._connections[topic], stamp_ns, data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def time(self, stamp_ns: int):
        """Return a ``builtin_interfaces/msg/Time``."""
        return time_msg(self.types, stamp_ns)

    def header(self, stamp_ns: int, frame_id: str):
        """Return a ``std_msgs/msg/Header``."""
        return header_msg(self.types, stamp_ns, frame_id)

    def pose(self, transform: np.ndarray):
        """Return a ``geometry_msgs/msg/Pose`` of a 4x4 rigid transform."""
        return pose_msg(self.types, transform)

    # -- the VO node's messages -----------------------------------------------------------
    def write_odometry(self, topic: str, stamp_ns: int, frame_id: str, child_frame_id: str,
                       parent_T_child: np.ndarray, covariance: Sequence[float],
                       linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0)) -> None:
        """Write a ``nav_msgs/msg/Odometry``: :func:`.messages.odometry_content`.

        ``covariance`` (36 values, row-major 6x6) is the pose's and the twist's, as the node
        publishes it.
        """
        msg = odometry_msg(self.types, self.header(stamp_ns, frame_id), child_frame_id,
                           odometry_content(parent_T_child, covariance, linear, angular))
        self.write(topic, ODOMETRY_MSGTYPE, msg, stamp_ns)

    def write_path(self, topic: str, stamp_ns: int, frame_id: str,
                   poses: Sequence[Tuple[int, np.ndarray]]) -> None:
        """Write a ``nav_msgs/msg/Path`` of ``(stamp_ns, frame_T_pose)`` pairs."""
        stamped = [self.types[POSE_STAMPED_MSGTYPE](header=self.header(stamp, frame_id),
                                                    pose=self.pose(matrix))
                   for stamp, matrix in poses]
        msg = self.types[PATH_MSGTYPE](header=self.header(stamp_ns, frame_id), poses=stamped)
        self.write(topic, PATH_MSGTYPE, msg, stamp_ns)

    def write_image(self, topic: str, stamp_ns: int, frame_id: str, image: np.ndarray,
                    encoding: Optional[str] = None) -> None:
        """Write a raw ``sensor_msgs/msg/Image``: 32FC1 for float32 ``HxW``, else as write_bag."""
        image = np.asarray(image)
        if image.dtype == np.float32 and image.ndim == 2:
            if (encoding or DEPTH_ENCODING) != DEPTH_ENCODING:
                raise ValueError(f'a float32 image is written as 32FC1, not {encoding!r}')
            content = depth_image_content(image)
        else:
            content = image_content(CameraFrame(0, stamp_ns, image, encoding or '', frame_id,
                                                None))
        msg = image_msg(self.types, self.header(stamp_ns, frame_id), content)
        self.write(topic, IMAGE_MSGTYPE, msg, stamp_ns)

    def write_camera_info(self, topic: str, stamp_ns: int, frame_id: str,
                          camera: 'Intrinsics | CameraInfoData') -> None:
        """Write a ``sensor_msgs/msg/CameraInfo`` (pinhole, D = 0 for plain intrinsics)."""
        msg = camera_info_msg(self.types, self.header(stamp_ns, frame_id), camera)
        self.write(topic, CAMERA_INFO_MSGTYPE, msg, stamp_ns)

    def write_transform(self, topic: str, stamp_ns: int, parent: str, child: str,
                        parent_T_child: np.ndarray) -> None:
        """Write a ``tf2_msgs/msg/TFMessage`` holding one transform."""
        types = self.types
        transform = types[TRANSFORM_STAMPED_MSGTYPE](
            header=self.header(stamp_ns, parent), child_frame_id=child,
            transform=transform_msg(types, parent_T_child))
        self.write(topic, TF_MSGTYPE, types[TF_MSGTYPE](transforms=[transform]), stamp_ns)
