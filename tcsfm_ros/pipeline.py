"""The frame pipeline: one path from an image to what is published (ROS-free).

``vo_node`` and ``tcsfm replay`` are two thin adapters around :class:`FramePipeline` (the shape
of kiss-icp's pipeline and its two front ends), so the live node and the replay of a bag
cannot drift apart. Per frame:

1. the camera model: :meth:`FramePipeline.set_camera` builds an
   :class:`~tcsfm_ros.camera.undistort.Undistorter` from CameraInfo fields and caches it while
   K, P, D, R, the distortion model and the size do not change; an unusable CameraInfo
   (non-finite K, P, R or D, no usable K nor P, a distortion that does not invert over the
   image: the one validation, in :mod:`tcsfm_ros.camera.undistort`) raises ``ValueError`` and
   the last good camera stays in use;
2. decoding (:meth:`FramePipeline.decode`: :func:`tcsfm_ros.camera.images.decode_image`, the
   decoder the bag reader uses too) and :meth:`FramePipeline.prepare`: ``mono16`` keeps its
   high byte (:func:`~tcsfm_ros.camera.images.mono16_to_mono8`), then undistortion with the
   camera current at that moment; the :class:`Frame` carries that camera from then on (a
   CameraInfo arriving while the frame waits or is tracked does not change what it is
   published with);
3. :meth:`FramePipeline.track`: the :class:`~tcsfm_ros.core.session.TrackingSession`
   (restarts on a stamp going back, a gap or a camera change, the pose re-anchored so it stays
   continuous, the non-finite and failure guards);
4. one :class:`Output` record per frame: status and why, and for a tracked frame the pose
   ``odom_T_base``, its covariance (from the residual and the sources of the motion), the
   twist, REP-118 depth with its intrinsics and the bounded path.

With ``egomotion.window: centred`` a frame is finished when the next one arrives: the output of
a push then describes the previous frame (:attr:`Output.stamp_ns` is its stamp, and its camera
and tag are that frame's), and :meth:`FramePipeline.finish` returns the last one.
"""

from collections import deque, OrderedDict
from dataclasses import dataclass, field
from typing import Any, Deque, Optional, Sequence, Tuple

import cv2
import numpy as np

from tcsfm_ros.camera.images import decode_image, mono16_to_mono8
from tcsfm_ros.camera.undistort import camera_key, CameraCache, Undistorter  # noqa: F401
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.session import (COVARIANCE_FIELDS, FAILED, LOST_QUALITY, NON_FINITE,
                                    pose_covariance, REJECTED, SKIPPED, Step, TRACKED,
                                    TrackingSession)
from tcsfm_ros.core.tracker import Estimate, Tracker

__all__ = ['camera_key', 'depth_for_message', 'FAILED', 'Frame', 'FramePipeline',
           'NON_FINITE', 'Output', 'REJECTED', 'SKIPPED', 'TRACKED', 'twist']

#: How many frames (pushed, not yet output) the pipeline keeps the camera and tag of: the
#: centred window holds one back; frames skipped by ``input.stride`` are never output.
PENDING_FRAMES = 4


def twist(previous: Optional[np.ndarray], current: np.ndarray,
          dt_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return the base's ``(linear [3] m/s, angular [3] rad/s)`` twist in the base frame.

    The motion ``inv(previous) @ current`` (both ``[4,4]`` odom_T_base) over ``dt_s``; zeros
    without a previous pose or with ``dt_s <= 0`` (the first frame after a (re)start).
    """
    if previous is None or dt_s <= 0:
        return np.zeros(3), np.zeros(3)
    # inv(previous) @ current of rigid transforms, without a general 4x4 inverse
    previous_R_world = previous[:3, :3].T
    rotation_vector, _ = cv2.Rodrigues(previous_R_world @ current[:3, :3])
    translation = previous_R_world @ (current[:3, 3] - previous[:3, 3])
    return translation / dt_s, rotation_vector.reshape(-1) / dt_s


def depth_for_message(depth_m: np.ndarray, max_range_m: float) -> np.ndarray:
    """Return REP-118 depth ``[H,W]``: float32 m, NaN invalid, +Inf from ``max_range_m`` on."""
    depth = np.array(depth_m, dtype=np.float32)  # a copy: the estimate's array stays
    with np.errstate(invalid='ignore'):
        depth[~((depth > 0) & (depth < np.inf))] = np.nan  # NaN, +-Inf, zero, negative
        depth[depth >= max_range_m] = np.inf
    return depth


@dataclass
class Frame:
    """A decoded, undistorted image ready to track, with the camera it was captured with.

    Attributes:
        stamp_ns: the image's stamp.
        image: ``[H,W,3]`` RGB or ``[H,W]`` grey uint8, undistorted to ``camera.intrinsics``.
        camera: the camera model current when the image was prepared.
        tag: anything the caller wants back with the frame's output (a header, a record).

    """

    stamp_ns: int
    image: np.ndarray
    camera: Undistorter
    tag: Any = None


@dataclass
class Output:
    """What one pushed frame gave (see the module docstring).

    Attributes:
        stamp_ns: stamp of the frame described (with a centred window the previous frame's).
        input_stamp_ns: stamp of the frame that was pushed.
        status: ``tracked``, ``skipped`` (``input.stride``, or held back by the centred
            window), ``rejected``, ``non_finite`` or ``failed``
            (:mod:`tcsfm_ros.core.session`).
        reason: why it is not tracked ('' when tracked); a rejected frame's starts with
            ``'image rejected: '`` (decoding, undistortion) or ``'frame rejected: '`` (the
            tracker refused it, e.g. a repeated stamp).
        restarted: why tracking restarted before this frame, or ''.
        out_of_memory: the tracker ran out of (GPU) memory (status ``failed``).
        estimate: the tracker's estimate (tracked and non-finite only).
        frame: the :class:`Frame` described (its image, the camera it was captured with and
            its tag); None where the pipeline no longer holds it.
        odom_T_base: ``[4,4]`` float64 pose of the base in ``odom`` (m), tracked only.
        covariance: ``[36]`` row-major 6x6 pose covariance (m^2, rad^2), finite and non-zero,
            from the residual and the motion's sources
            (:func:`~tcsfm_ros.core.session.pose_covariance`); also used for the twist.
        lost: the residual is above ``lost_quality`` (or unknown).
        linear: ``[3]`` m/s, the base's velocity in the base frame (zero after a (re)start).
        angular: ``[3]`` rad/s, the base's angular velocity in the base frame.
        depth: ``[h,w]`` float32 REP-118 depth (m, NaN invalid, +Inf beyond range) at network
            or input resolution (``depth_resolution``).
        depth_intrinsics: :class:`Intrinsics` of ``depth``.
        max_range_m: the range beyond which ``depth`` is +Inf.
        path: the bounded path ``((stamp_ns, odom_T_base), ...)`` up to and with this pose.

    """

    stamp_ns: int
    input_stamp_ns: int
    status: str
    reason: str = ''
    restarted: str = ''
    out_of_memory: bool = False
    estimate: Optional[Estimate] = None
    frame: Optional[Frame] = None
    odom_T_base: Optional[np.ndarray] = None
    covariance: Optional[np.ndarray] = None
    lost: bool = False
    linear: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular: np.ndarray = field(default_factory=lambda: np.zeros(3))
    depth: Optional[np.ndarray] = None
    depth_intrinsics: Optional[Intrinsics] = None
    max_range_m: float = float('inf')
    path: Sequence[Tuple[int, np.ndarray]] = ()

    @property
    def tracked(self) -> bool:
        """Return whether this output carries a pose to publish."""
        return self.status == TRACKED

    @property
    def camera(self) -> Optional[Undistorter]:
        """Return the camera the described frame was captured with (None if unknown)."""
        return self.frame.camera if self.frame is not None else None

    @property
    def tag(self) -> Any:
        """Return what the caller attached to the described frame (None if unknown)."""
        return self.frame.tag if self.frame is not None else None


class FramePipeline:
    """Camera cache, decode, undistort, tracking session and output records (no ROS).

    Args:
        tracker: the :class:`Tracker` (its config's ``model.max_depth`` and ``input.crop``
            are used here too).
        depth_resolution: ``'network'`` (the tracker's depth and intrinsics) or ``'input'``
            (depth resized, nearest, to the camera's image size).
        path_max_length: poses kept in :attr:`Output.path`.
        lost_quality: residual above which a frame counts as lost (covariance).

    Threads: :meth:`set_camera`, :meth:`waiting_for_camera`, :meth:`decode` and
    :meth:`prepare` touch only the camera; :meth:`track`, :meth:`finish` and :meth:`restart`
    only the session. ``vo_node`` calls the first group from its callback thread and the
    second from its worker (one thread each).
    """

    def __init__(self, tracker: Tracker, depth_resolution: str = 'network',
                 path_max_length: int = 1000, lost_quality: float = LOST_QUALITY):
        """Start a session on ``tracker``; no camera yet."""
        if depth_resolution not in ('network', 'input'):
            raise ValueError(f"depth_resolution must be 'network' or 'input', got "
                             f'{depth_resolution!r}')
        self.tracker = tracker
        self.config = tracker.config
        self.session = TrackingSession(tracker)
        self.depth_resolution = depth_resolution
        self.lost_quality = lost_quality
        self.cameras = CameraCache()  # the camera model in use (callback thread)
        self._path: Deque[Tuple[int, np.ndarray]] = deque(maxlen=path_max_length)
        self._pending: 'OrderedDict[int, Frame]' = OrderedDict()

    # -- input ----------------------------------------------------------------------------
    def set_camera(self, k, p, d, distortion_model: str, width: int, height: int,
                   r=None) -> bool:
        """Use the camera of these CameraInfo fields from now on; return whether it is new.

        Row-major K (9), P (12), D, R (9; None: not given). An unchanged CameraInfo keeps the
        cached model (and its remap tables): False. An unusable one raises ``ValueError``
        naming the problem (:class:`~tcsfm_ros.camera.undistort.Undistorter`'s validation) and
        the last good camera stays; the same refused CameraInfo again is refused from a cache.
        """
        return self.cameras.use(k, p, d, distortion_model, width, height, r)

    @property
    def camera(self) -> Optional[Undistorter]:
        """Return the camera in use (None before the first usable CameraInfo)."""
        return self.cameras.camera

    def waiting_for_camera(self) -> str:
        """Return why there is no camera yet: none received, or the last was refused (why)."""
        if self.cameras.refused:
            return f'no usable camera_info yet (the last was rejected: {self.cameras.refused})'
        return 'no camera_info received yet'

    @staticmethod
    def decode(msgtype: str, msg) -> Tuple[np.ndarray, str]:
        """Decode an Image or CompressedImage (any object with their fields).

        Returns ``(image, kind)`` as :func:`tcsfm_ros.camera.images.decode_image` (the one decoder:
        the bag reader uses it too); ``ValueError`` names what is wrong.
        """
        return decode_image(msgtype, msg)

    def prepare(self, stamp_ns: int, image: np.ndarray, kind: str = 'rgb8',
                tag: Any = None) -> Frame:
        """Return the :class:`Frame` of a decoded image with the current camera.

        ``kind`` is the decoder's (``rgb8``, ``mono8``, ``mono16``: the high byte is kept).
        Raises ``ValueError`` when there is no camera yet or the image does not fit it.
        """
        camera = self.camera
        if camera is None:
            raise ValueError(self.waiting_for_camera())
        if kind == 'mono16':
            image = mono16_to_mono8(image)
        return Frame(int(stamp_ns), camera.undistort(image), camera, tag)

    # -- tracking -------------------------------------------------------------------------
    def push(self, stamp_ns: int, image: np.ndarray, kind: str = 'rgb8',
             tag: Any = None) -> Output:
        """Prepare and track one decoded image; an image the camera refuses is ``rejected``.

        The reason of a refused image starts with ``'image rejected: '``.
        """
        try:
            frame = self.prepare(stamp_ns, image, kind, tag)
        except ValueError as error:
            return Output(int(stamp_ns), int(stamp_ns), REJECTED,
                          reason=f'image rejected: {error}',
                          frame=Frame(int(stamp_ns), image, self.camera, tag))
        return self.track(frame)

    def track(self, frame: Frame) -> Output:
        """Track a prepared frame; return the output (never raises on a bad frame)."""
        stamp_ns = frame.stamp_ns
        inserted = stamp_ns not in self._pending
        if inserted:  # a repeated stamp is rejected: keep the first frame's entry
            self._pending[stamp_ns] = frame
        step = self.session.track(stamp_ns, frame.image, frame.camera.intrinsics)
        if step.restarted or step.status == FAILED:  # the tracker forgot what it held back
            for stamp in [s for s in self._pending if s != stamp_ns]:
                del self._pending[stamp]
        if step.status in (REJECTED, FAILED) and inserted:
            self._pending.pop(stamp_ns, None)
        while len(self._pending) > PENDING_FRAMES:
            self._pending.popitem(last=False)
        return self._output(step, stamp_ns, frame)

    def finish(self) -> Optional[Output]:
        """Return the output of a frame the centred window still holds back, else None."""
        step = self.session.finish()
        return None if step is None else self._output(step, step.stamp_ns, None)

    def restart(self) -> None:
        """Restart tracking (``~/reset``); the next pose continues from the last one."""
        self.session.restart()
        self._pending.clear()

    @property
    def restarts(self) -> int:
        """Return how many times tracking restarted."""
        return self.session.restarts

    # -- output ---------------------------------------------------------------------------
    def _output(self, step: Step, input_stamp_ns: int, pushed: Optional[Frame]) -> Output:
        described = pushed
        if step.status in (TRACKED, NON_FINITE):
            described = self._pending.pop(step.stamp_ns, None)
        reason = f'frame rejected: {step.reason}' if step.status == REJECTED else step.reason
        output = Output(step.stamp_ns, input_stamp_ns, step.status, reason, step.restarted,
                        step.out_of_memory, step.estimate, described)
        if step.status == TRACKED:
            self._fill(output, step)
        return output

    def _fill(self, output: Output, step: Step) -> None:
        estimate = step.estimate
        output.odom_T_base = step.odom_T_base
        output.covariance, output.lost = pose_covariance(
            estimate.quality, self.lost_quality,
            **{name: getattr(estimate, name) for name in COVARIANCE_FIELDS})
        output.linear, output.angular = twist(step.previous_odom_T_base, step.odom_T_base,
                                              step.dt_s)
        depth, intrinsics = estimate.depth, estimate.intrinsics
        if self.depth_resolution == 'input' and output.camera is not None:
            camera = output.camera.intrinsics
            depth = cv2.resize(depth, (camera.width, camera.height),
                               interpolation=cv2.INTER_NEAREST)
            intrinsics = camera if not self.config.input.crop else intrinsics.scaled(
                camera.width, camera.height)
        output.max_range_m = self.config.model.max_depth * estimate.scale * 0.999
        output.depth = depth_for_message(depth, output.max_range_m)
        output.depth_intrinsics = intrinsics
        self._path.append((step.stamp_ns, step.odom_T_base))
        output.path = tuple(self._path)
