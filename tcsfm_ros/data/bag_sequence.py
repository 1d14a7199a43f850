"""A camera topic of a ROS 1 / ROS 2 bag as frames (via :mod:`bags`).

* :class:`BagSequence`: the topic as one :class:`FrameSource` (rectified images only), for
  evaluation and tests;
* :func:`read_bag_segments`: the frames ``vo_node`` / ``tcsfm replay`` would track, as the
  node prepares them (CameraInfo -> :class:`~tcsfm_ros.camera.undistort.Undistorter`, mono16's
  high byte, undistortion, ``input.stride``), split into :class:`BagSegments` where tracking
  would restart (a stamp going back or jumping by more than ``input.max_gap_s``, a camera
  change) and around every frame that cannot be used (counted with its reason, never
  bridged). Training windows come from these segments (:mod:`tcsfm_ros.training.data`).
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from tcsfm_ros.camera.images import mono16_to_mono8
from tcsfm_ros.camera.undistort import CameraCache
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.session import restart_reason
from tcsfm_ros.data.bags import BagError, BagReader, CameraFrame, FrameError
from tcsfm_ros.data.frames import DatasetFrame, FrameSource, PathLike, to_rgb8
from tcsfm_ros.data.robotcar import interpolate_poses

#: ``prepare(undistorted image, its intrinsics) -> (network image, network intrinsics,
#: was_mono)``: the tracker's network input (:func:`tcsfm_ros.core.preprocess.network_input`).
Prepare = Callable[[np.ndarray, Intrinsics], Tuple[np.ndarray, Intrinsics, bool]]


class BagSequence(FrameSource):
    """The images of one bag topic, decoded into memory when constructed.

    Args:
        path: a ROS 1 ``.bag``, a rosbag2 folder or a bare ``.mcap`` / ``.db3`` file.
        image_topic: Image / CompressedImage topic; ``None`` picks the bag's only one.
        info_topic: CameraInfo topic; ``None`` picks the image topic's sibling ``camera_info``.
        gt_topic: ground-truth pose topic (PoseStamped, PoseWithCovarianceStamped,
            TransformStamped, Odometry, or a TF topic with ``gt_parent``/``gt_child``), or
            ``None`` for no ground truth.
        gt_parent: TF chain parent frame (TF ground truth only).
        gt_child: TF chain child frame (TF ground truth only).
        gt_T_camera: 4x4 pose of the camera's optical frame in the ground truth's child frame
            (default identity: the ground truth already is the camera's pose, as in the KITTI
            bags).
        intrinsics: intrinsics to use when the bag has no CameraInfo.
        max_frames: read at most this many images.

    Every frame is decoded once and kept (gray as ``H x W``), so this suits test- and
    evaluation-sized bags; stream long bags with :class:`BagReader` directly. Ground truth is
    interpolated (linear / slerp) to the image stamps and kept in its own world frame;
    images outside its time span have no pose. Distorted cameras (non-zero D) are refused.
    """

    has_depth = False

    def __init__(self, path: PathLike, image_topic: Optional[str] = None,
                 info_topic: Optional[str] = None, gt_topic: Optional[str] = None,
                 gt_parent: Optional[str] = None, gt_child: Optional[str] = None,
                 gt_T_camera: Optional[np.ndarray] = None,
                 intrinsics: Optional[Intrinsics] = None, max_frames: Optional[int] = None):
        self.path = Path(path)
        self._images: List[np.ndarray] = []
        self._intrinsics: List[Intrinsics] = []
        self.stamps_ns: List[int] = []
        self.names: List[str] = []
        with BagReader(self.path) as reader:
            for frame in reader.frames(image_topic, info_topic):
                if max_frames is not None and len(self._images) >= max_frames:
                    break
                info = frame.camera_info
                if info is not None and np.any(np.asarray(info.d) != 0.0):
                    raise ValueError(f'{self.path}: frame {frame.index} has distortion '
                                     f'{info.distortion_model} D={list(info.d)}; BagSequence '
                                     'needs rectified images')
                k = frame.intrinsics or intrinsics
                if k is None:
                    raise ValueError(f'{self.path}: frame {frame.index} has no CameraInfo; pass '
                                     'info_topic= or intrinsics=')
                image = frame.image
                if image.dtype == np.uint16:
                    image = mono16_to_mono8(image)
                self._images.append(image)
                self._intrinsics.append(k)
                self.stamps_ns.append(int(frame.stamp_ns))
                self.names.append(f'{self.path.name}/{frame.index:06d}')
            if not self._images:
                raise ValueError(f'{self.path}: no images on the image topic')
            self.poses: Optional[List[Optional[np.ndarray]]] = None
            if gt_topic is not None or (gt_parent is not None and gt_child is not None):
                samples = reader.poses(gt_topic, gt_parent, gt_child)
                if not samples:
                    raise ValueError(f'{self.path}: no ground-truth poses on {gt_topic}')
                extrinsic = (np.eye(4) if gt_T_camera is None
                             else np.asarray(gt_T_camera, dtype=np.float64))
                stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
                order = np.argsort(stamps, kind='stable')
                stamps, keep = np.unique(stamps[order], return_index=True)
                matrices = np.stack([samples[i].parent_T_child for i in order[keep]])
                self.poses = [None if p is None else p @ extrinsic
                              for p in interpolate_poses(stamps, matrices, self.stamps_ns)]
        self.has_poses = self.poses is not None

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self._images)

    def __repr__(self) -> str:
        """Name the bag."""
        return f'BagSequence({str(self.path)!r})'

    def frame(self, index: int) -> DatasetFrame:
        """Return frame ``index`` (RGB; gray replicated)."""
        index = self._check_index(index)
        image, was_mono = to_rgb8(self._images[index], source=self.names[index])
        pose = None if self.poses is None else self.poses[index]
        return DatasetFrame(image=image, intrinsics=self._intrinsics[index],
                            stamp_ns=self.stamps_ns[index],
                            world_T_camera=None if pose is None else pose.copy(), depth=None,
                            name=self.names[index], was_mono=was_mono)


class SegmentSource(FrameSource):
    """One segment of :class:`BagSegments`: consecutive tracked frames, already network inputs."""

    has_poses = False
    has_depth = False

    def __init__(self, frames: List[DatasetFrame], name: str):
        self.frames, self.name = list(frames), name

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.frames)

    def frame(self, index: int) -> DatasetFrame:
        """Return frame ``index`` (network-sized RGB uint8, network intrinsics)."""
        return self.frames[self._check_index(index)]

    def __repr__(self) -> str:
        """Name the segment."""
        return f'SegmentSource({self.name!r}, frames={len(self)})'


@dataclass
class BagSegments:
    """What :func:`read_bag_segments` found in one bag.

    Attributes:
        path: the bag.
        topic: the image topic read.
        segments: runs of frames the tracker would see one after the other (``input.stride``
            applied), each a list of :class:`DatasetFrame` at the network's size (RGB uint8, the
            network's intrinsics, the bag's stamp, name ``<bag>/<message index>``).
        messages: image messages read.
        skipped: frames left out by ``input.stride`` (as the tracker skips them).
        rejected: ``(message index, reason)`` of every frame that could not be used.
        splits: why each segment after the first started (a restart's or a rejection's reason).

    """

    path: Path
    topic: str
    segments: List[List[DatasetFrame]] = field(default_factory=list)
    messages: int = 0
    skipped: int = 0
    rejected: List[Tuple[int, str]] = field(default_factory=list)
    splits: List[str] = field(default_factory=list)

    @property
    def frames(self) -> int:
        """Return the number of frames kept."""
        return sum(len(s) for s in self.segments)

    def rejected_by_reason(self) -> Dict[str, int]:
        """Return how many frames were rejected per reason (message indices dropped)."""
        counts: Dict[str, int] = {}
        for _, reason in self.rejected:
            counts[reason] = counts.get(reason, 0) + 1
        return counts

    def summary(self) -> str:
        """Return one line: messages, kept, skipped, rejected (why), segment lengths."""
        rejected = '; '.join(f'{n} x {r}' for r, n in self.rejected_by_reason().items())
        return (f'{self.path} {self.topic}: {self.messages} image messages, {self.frames} '
                f'frames kept, {self.skipped} skipped by input.stride, {len(self.rejected)} '
                f'rejected{" (" + rejected + ")" if rejected else ""}; {len(self.segments)} '
                f'segment(s) of {[len(s) for s in self.segments]} frames')


class _SegmentBuilder:
    """The node's camera cache and the session's restart rules, applied to bag frames."""

    def __init__(self, found: BagSegments, stride: int, max_gap_s: float, prepare: Prepare):
        self.found, self.stride, self.prepare = found, stride, prepare
        self.max_gap_ns = int(max_gap_s * 1e9) if max_gap_s > 0 else None
        self.cameras = CameraCache()
        self.last_stamp: Optional[int] = None
        self.last_intrinsics: Optional[Intrinsics] = None
        self.seen = 0
        self.current: List[DatasetFrame] = []
        self.reason = ''

    def split(self, reason: str) -> None:
        """End the current segment (if it has frames); the next frame starts a new one."""
        if self.current:
            self.found.segments.append(self.current)
            self.current = []
        self.reason = reason

    def reject(self, index: int, reason: str) -> None:
        """Count a frame that cannot be used; the windows do not bridge it."""
        self.found.rejected.append((int(index), reason))
        self.split(f'frame {index} rejected: {reason}')

    def _set_camera(self, info) -> str:
        """Use the frame's CameraInfo as FramePipeline.set_camera does; return a reason or ''."""
        if info is not None:
            try:
                self.cameras.use(info.k, info.p, info.d, info.distortion_model, info.width,
                                 info.height, info.r)
            except ValueError as error:  # the last good camera stays, as in the node
                if self.cameras.camera is None:
                    return f'camera_info rejected: {error}'
        return '' if self.cameras.camera is not None else 'no camera_info at or before this frame'

    def _restart_reason(self, stamp: int, intrinsics: Intrinsics) -> str:
        """Return why the tracking session would restart at this frame (its rule), or ''."""
        return restart_reason(self.last_stamp, stamp, self.max_gap_ns, self.last_intrinsics,
                              intrinsics)

    def add(self, item: CameraFrame) -> None:
        """Prepare one decoded frame as the node does; keep, skip or reject it."""
        reason = self._set_camera(item.camera_info)
        if reason:
            return self.reject(item.index, reason)
        image = mono16_to_mono8(item.image) if item.encoding == 'mono16' else item.image
        try:
            image = self.cameras.camera.undistort(image)
        except ValueError as error:
            return self.reject(item.index, f'image rejected: {error}')
        stamp, intrinsics = int(item.stamp_ns), self.cameras.camera.intrinsics
        if stamp == self.last_stamp:
            return self.reject(item.index, f'repeated stamp {stamp} ns')
        restart = self._restart_reason(stamp, intrinsics)
        if restart:
            self.split(restart)
            self.seen = 0
        self.last_stamp, self.last_intrinsics = stamp, intrinsics
        self.seen += 1
        if (self.seen - 1) % self.stride:
            self.found.skipped += 1
            return None
        try:
            network_image, network_k, was_mono = self.prepare(image, intrinsics)
        except ValueError as error:  # the tracker refuses it (PreprocessError)
            return self.reject(item.index, f'frame rejected: {error}')
        if not self.current and self.found.segments:
            self.found.splits.append(self.reason)
        self.current.append(DatasetFrame(image=network_image, intrinsics=network_k, stamp_ns=stamp,
                                         name=f'{self.found.path.name}/{item.index:06d}',
                                         was_mono=bool(was_mono)))
        return None


def read_bag_segments(path: PathLike, prepare: Prepare, image_topic: Optional[str] = None,
                      info_topic: Optional[str] = None, stride: int = 1,
                      max_gap_s: float = 5.0, max_frames: int = 0) -> BagSegments:
    """Read the frames the node would track from one bag topic, split into segments.

    Args:
        path: a ROS 1 ``.bag``, a rosbag2 folder or a bare ``.mcap`` / ``.db3`` file.
        prepare: the network input of an undistorted image (see :data:`Prepare`).
        image_topic: Image / CompressedImage topic; None picks the bag's only one.
        info_topic: its CameraInfo topic; None picks the sibling ``camera_info`` or the only one.
        stride: ``input.stride`` (every stride-th frame after each (re)start, as the tracker).
        max_gap_s: ``input.max_gap_s`` (0: a gap never splits).
        max_frames: stop after this many kept frames (0: all).

    Raises:
        BagError: one line naming the bag: it cannot be opened, the topic is unknown or
            ambiguous, there is no CameraInfo topic, the bag is truncated or broken, or no
            frame is usable (with the rejection reasons).

    """
    path = Path(path)
    with BagReader(path) as reader:
        topic = reader.pick_image_topic(image_topic)
        if reader.pick_info_topic(topic, info_topic) is None:
            raise BagError(path, f'no CameraInfo topic for {topic!r} (topics: '
                           f'{reader.topics()}); training needs the camera calibration')
        found = BagSegments(path, topic)
        builder = _SegmentBuilder(found, stride, max_gap_s, prepare)
        for item in reader.frames_with_errors(topic, info_topic):
            if max_frames and found.frames + len(builder.current) >= max_frames:
                break
            found.messages += 1
            if isinstance(item, FrameError):
                if item.fatal:
                    raise BagError(path, item.reason, topic, item.index)
                builder.reject(item.index, item.reason)
            else:
                builder.add(item)
        builder.split('end of the bag')
    if not found.segments:
        rejected = '; '.join(f'{n} x {r}' for r, n in found.rejected_by_reason().items())
        raise BagError(path, f'no usable frame on {topic!r} ({found.messages} image messages'
                       f'{": " + rejected if rejected else ""})')
    return found
