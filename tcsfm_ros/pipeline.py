"""The frame pipeline: one path from an image to what is published (ROS-free).

``vo_node`` and ``tcsfm replay`` are two thin adapters around :class:`FramePipeline` (the shape
of kiss-icp's pipeline and its two front ends), so the live node and the replay of a bag
cannot drift apart. One record, :class:`Frame`, carries an image from decode to what is
published. Per frame:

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
   continuous, the non-finite and failure guards) decides the frame;
4. :meth:`FramePipeline.track` fills the decided frame in and returns it: status and why,
   and for a tracked frame the pose ``odom_T_base``, its covariance (from the residual and
   the sources of the motion), the twist and REP-118 depth with its intrinsics; the pose
   joins the one bounded :attr:`FramePipeline.path`.

With ``egomotion.window: centred`` a frame is finished when the next one arrives: tracking a
frame then returns the previous one (held back in the tracker's window, the one place a frame
waits), and :meth:`FramePipeline.finish` returns the last one.
"""

from collections import deque
from dataclasses import dataclass
import time
from typing import Any, Callable, Deque, Optional, Tuple

import cv2
import numpy as np

from tcsfm_ros.camera.images import decode_image, mono16_to_mono8
from tcsfm_ros.camera.undistort import camera_key, CameraCache, Undistorter  # noqa: F401
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.rotations import matrix_to_rotation_vector
from tcsfm_ros.core.session import (COVARIANCE_FIELDS, FAILED, LOST_QUALITY, NON_FINITE,
                                    PENDING, pose_covariance, REJECTED, SessionFrame, SKIPPED,
                                    TRACKED, TrackingSession)
from tcsfm_ros.core.tracker import Tracker

__all__ = ['camera_key', 'depth_for_message', 'FAILED', 'Frame', 'FramePipeline',
           'NON_FINITE', 'PENDING', 'REJECTED', 'SKIPPED', 'TRACKED', 'twist']


def twist(previous: Optional[np.ndarray], current: np.ndarray,
          dt_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return the base's ``(linear [3] m/s, angular [3] rad/s)`` twist in the base frame.

    The motion ``inv(previous) @ current`` (both ``[4,4]`` odom_T_base) over ``dt_s``; zeros
    without a previous pose or with ``dt_s <= 0`` (the first frame after a (re)start). The
    rotation vector is :func:`~tcsfm_ros.core.geometry.rotations.matrix_to_rotation_vector`'s.
    """
    if previous is None or dt_s <= 0:
        return np.zeros(3), np.zeros(3)
    # inv(previous) @ current of rigid transforms, without a general 4x4 inverse
    previous_R_world = previous[:3, :3].T
    rotation_vector = matrix_to_rotation_vector(previous_R_world @ current[:3, :3])
    translation = previous_R_world @ (current[:3, 3] - previous[:3, 3])
    return translation / dt_s, rotation_vector / dt_s


def depth_for_message(depth_m: np.ndarray, max_range_m: float) -> np.ndarray:
    """Return REP-118 depth ``[H,W]``: float32 m, NaN invalid, +Inf from ``max_range_m`` on."""
    depth = np.array(depth_m, dtype=np.float32)  # a copy: the estimate's array stays
    with np.errstate(invalid='ignore'):
        depth[~((depth > 0) & (depth < np.inf))] = np.nan  # NaN, +-Inf, zero, negative
        depth[depth >= max_range_m] = np.inf
    return depth


def stamped_pose(stamp_ns: int, odom_T_base: np.ndarray) -> Tuple[int, np.ndarray]:
    """Return ``(stamp_ns, odom_T_base)``: what :attr:`FramePipeline.path` keeps by default."""
    return stamp_ns, odom_T_base


@dataclass(kw_only=True)
class Frame(SessionFrame):
    """One image from decode to what is published: the pipeline's one frame record.

    :meth:`FramePipeline.prepare` makes it (the session's inputs, the camera, the tag);
    :meth:`FramePipeline.track` decides it (the fields of
    :class:`~tcsfm_ros.core.session.SessionFrame`: ``status``, ``reason``, ``restarted``,
    ``out_of_memory``, ``estimate``, ``odom_T_base``, ...) and, when tracked, fills in what is
    published (the fields below but ``camera`` and ``tag``: tracked frames only).

    Attributes:
        camera: the camera model current when the image was prepared (None for an image
            rejected before any camera); ``intrinsics`` are its undistorted intrinsics.
        tag: anything the caller wants back with the frame (a header, a record).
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
        track_ms: wall time (ms) of the tracking session's call that decided the frame
            (``TrackingSession.track`` in :meth:`FramePipeline.track`, ``finish`` in
            :meth:`FramePipeline.finish`; the tracker's work is most of it): any decided
            frame, None before. With a centred window that is the next frame's call, the one
            that returned this frame.

    A rejected frame's ``reason`` starts with ``'image rejected: '`` (decoding, undistortion)
    or ``'frame rejected: '`` (the tracker refused it, e.g. a repeated stamp).
    """

    camera: Optional[Undistorter] = None
    tag: Any = None
    covariance: Optional[np.ndarray] = None
    lost: bool = False
    linear: Optional[np.ndarray] = None
    angular: Optional[np.ndarray] = None
    depth: Optional[np.ndarray] = None
    depth_intrinsics: Optional[Intrinsics] = None
    max_range_m: float = float('inf')
    track_ms: Optional[float] = None


class FramePipeline:
    """Camera cache, decode, undistort, tracking session, the frame records (no ROS).

    Args:
        tracker: the :class:`Tracker` (its config's ``model.max_depth`` and ``input.crop``
            are used here too).
        depth_resolution: ``'network'`` (the tracker's depth and intrinsics) or ``'input'``
            (depth resized, nearest, to the camera's image size).
        path_max_length: poses kept in :attr:`path`.
        lost_quality: residual above which a frame counts as lost (covariance).
        path_entry: what :attr:`path` keeps of a tracked frame, from its ``(stamp_ns,
            odom_T_base [4,4])``: by default that tuple; ``vo_node`` keeps its PoseStamped
            message, so the published Path is built from the one path without converting
            every pose again.

    Attributes:
        path: the bounded path, oldest first: one ``path_entry`` per tracked frame, up to
            and with the last one :meth:`track` or :meth:`finish` returned.

    Threads: :meth:`set_camera`, :meth:`waiting_for_camera`, :meth:`decode` and
    :meth:`prepare` touch only the camera; :meth:`track`, :meth:`finish` and :meth:`restart`
    only the session and :attr:`path`. ``vo_node`` calls the first group from its callback
    thread and the second from its worker (one thread each).
    """

    def __init__(self, tracker: Tracker, depth_resolution: str = 'network',
                 path_max_length: int = 1000, lost_quality: float = LOST_QUALITY,
                 path_entry: Callable[[int, np.ndarray], Any] = stamped_pose):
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
        self.path: Deque[Any] = deque(maxlen=path_max_length)
        self._path_entry = path_entry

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
        return Frame(stamp_ns=int(stamp_ns), image=camera.undistort(image),
                     intrinsics=camera.intrinsics, camera=camera, tag=tag)

    # -- tracking -------------------------------------------------------------------------
    def push(self, stamp_ns: int, image: np.ndarray, kind: str = 'rgb8',
             tag: Any = None) -> Frame:
        """Prepare and track one decoded image (:meth:`prepare`, then :meth:`track`).

        An image the camera refuses is returned ``rejected``, its reason starting with
        ``'image rejected: '``.
        """
        try:
            frame = self.prepare(stamp_ns, image, kind, tag)
        except ValueError as error:
            return Frame(stamp_ns=int(stamp_ns), image=image, camera=self.camera,
                         tag=tag).decide(REJECTED, f'image rejected: {error}')
        return self.track(frame)

    def track(self, frame: Frame) -> Frame:
        """Track a prepared frame; return the frame it decided (never raises on a bad frame).

        That is ``frame`` itself, or with a centred window the previous frame (``frame`` is
        then held back, :data:`PENDING`, in the tracker's window). A tracked frame comes back
        filled in and its pose joins :attr:`path`; the decided frame's ``track_ms`` is the
        session call's wall time.
        """
        started = time.perf_counter()
        return self._filled(self.session.track(frame), started)

    def finish(self) -> Optional[Frame]:
        """Return the frame the centred window still holds back, decided, else None."""
        started = time.perf_counter()
        frame = self.session.finish()
        return None if frame is None else self._filled(frame, started)

    def restart(self) -> None:
        """Restart tracking (``~/reset``); the next pose continues from the last one."""
        self.session.restart()

    @property
    def restarts(self) -> int:
        """Return how many times tracking restarted."""
        return self.session.restarts

    # -- output ---------------------------------------------------------------------------
    def _filled(self, frame: Frame, started: float) -> Frame:
        # started: time.perf_counter() (s) when the session's call began
        frame.track_ms = 1e3 * (time.perf_counter() - started)
        if frame.status == REJECTED:
            frame.reason = f'frame rejected: {frame.reason}'
        elif frame.status == TRACKED:
            self._fill(frame)
        return frame

    def _fill(self, frame: Frame) -> None:
        estimate = frame.estimate
        frame.covariance, frame.lost = pose_covariance(
            estimate.quality, self.lost_quality,
            **{name: getattr(estimate, name) for name in COVARIANCE_FIELDS})
        frame.linear, frame.angular = twist(frame.previous_odom_T_base, frame.odom_T_base,
                                            frame.dt_s)
        depth, intrinsics = estimate.depth, estimate.intrinsics
        if self.depth_resolution == 'input' and frame.camera is not None:
            camera = frame.camera.intrinsics
            depth = cv2.resize(depth, (camera.width, camera.height),
                               interpolation=cv2.INTER_NEAREST)
            intrinsics = camera if not self.config.input.crop else intrinsics.scaled(
                camera.width, camera.height)
        frame.max_range_m = self.config.model.max_depth * estimate.scale * 0.999
        frame.depth = depth_for_message(depth, frame.max_range_m)
        frame.depth_intrinsics = intrinsics
        self.path.append(self._path_entry(frame.stamp_ns, frame.odom_T_base))
