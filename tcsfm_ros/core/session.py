"""A tracking session: the tracker plus the few rules the node and ``tcsfm replay`` share.

:class:`Tracker` integrates one trajectory and refuses stamps that do not increase. A stream
(a robot, a bag played in a loop, a replay) also needs:

* a restart when the stamp goes back (a bag loop) or jumps forward by more than
  ``input.max_gap_s``, or when the camera's intrinsics change: the tracker is reset and
  tracking starts again at this frame; a repeated stamp (the same frame sent twice) is
  rejected without a restart;
* a guard against failures inside the tracker (an exception, GPU out of memory): the frame is
  not published, tracking restarts, the frame says why;
* an anchor, so the published pose stays continuous across a restart: poses after a restart
  are ``anchor @ tracker pose`` with the anchor the last published ``odom_T_base``;
* a guard against non-finite output: such a frame is not published and tracking restarts;
* the previous published pose and the time since it (for the twist).

:class:`TrackingSession` holds exactly that, and writes its verdict on each frame into the
frame's own record (:class:`SessionFrame`). :class:`tcsfm_ros.pipeline.FramePipeline` owns
one, and ``vo_node`` and :mod:`tcsfm_ros.replay` both run every frame through that pipeline, so
they give the same trajectory on the same frames.
"""

from dataclasses import dataclass, field
import math
from typing import Optional

import numpy as np
import torch

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.tracker import Estimate, Tracker, TrackerError

#: :attr:`SessionFrame.status` values.
PENDING = 'pending'          # not decided yet: not tracked, or held back by the centred window
TRACKED = 'tracked'
SKIPPED = 'skipped'          # input.stride skips the frame (or the centred window's first)
REJECTED = 'rejected'        # the tracker refused the input (TrackerError, repeated stamp)
NON_FINITE = 'non_finite'    # output not finite: not published, tracking restarted
FAILED = 'failed'            # the tracker raised (out of memory, a bug): tracking restarted


def restart_reason(last_ns: Optional[int], stamp_ns: int, max_gap_ns: Optional[int],
                   last_intrinsics: Optional[Intrinsics], intrinsics: Intrinsics) -> str:
    """Return why tracking restarts at a frame, or '' (the one rule; bag training uses it).

    A stamp before ``last_ns`` (a bag loop), a jump forward over ``max_gap_ns`` (None: never),
    or other intrinsics than ``last_intrinsics``; nothing before the first frame (``last_ns``
    None).
    """
    if last_ns is None:
        return ''
    if stamp_ns < last_ns:
        return f'stamp went back from {last_ns} to {stamp_ns} ns (bag loop?)'
    if max_gap_ns is not None and stamp_ns - last_ns > max_gap_ns:
        return (f'stamp jumped forward by {(stamp_ns - last_ns) * 1e-9:.3f} s (more than '
                f'input.max_gap_s = {max_gap_ns * 1e-9:g} s)')
    if last_intrinsics is not None and intrinsics != last_intrinsics:
        return f'camera changed from {last_intrinsics} to {intrinsics}'
    return ''


@dataclass(kw_only=True)
class SessionFrame:
    """One frame of a stream: what :class:`TrackingSession` takes, and what it decides.

    The caller makes it (``stamp_ns``, ``image``, ``intrinsics``);
    :meth:`TrackingSession.track` fills the rest in. :class:`tcsfm_ros.pipeline.Frame`
    extends it with the camera, the covariance, the twist and the depth to publish.

    Attributes:
        stamp_ns: the frame's stamp.
        image: ``[H,W,3]`` RGB or ``[H,W]`` grey uint8, undistorted to ``intrinsics``.
        intrinsics: of ``image`` (undistorted pinhole; None for an image no camera fits).
        status: :data:`PENDING` until decided, then :data:`TRACKED`, :data:`SKIPPED`,
            :data:`REJECTED`, :data:`NON_FINITE` or :data:`FAILED`.
        reason: why it is not tracked ('' when tracked).
        restarted: why tracking restarted before this frame ('stamp went back ...'), or ''.
        out_of_memory: the tracker ran out of (GPU) memory on this frame (status FAILED).
        estimate: the tracker's estimate (tracked and non-finite only; its ``tag`` is
            None: the frame holds the estimate, not the other way round).
        odom_T_base: ``[4,4]`` float64 published pose ``anchor @ estimate.odom_T_base`` (m,
            the base in ``odom``; tracked only).
        previous_odom_T_base: the pose published before it since the last restart (None for
            the first frame after a (re)start).
        dt_s: seconds since that previous pose (0 without one).

    """

    stamp_ns: int
    image: np.ndarray = field(repr=False)
    intrinsics: Optional[Intrinsics] = None
    status: str = PENDING
    reason: str = ''
    restarted: str = ''
    out_of_memory: bool = False
    estimate: Optional[Estimate] = field(default=None, repr=False)
    odom_T_base: Optional[np.ndarray] = None
    previous_odom_T_base: Optional[np.ndarray] = field(default=None, repr=False)
    dt_s: float = 0.0

    @property
    def tracked(self) -> bool:
        """Return whether this frame has a pose to publish."""
        return self.status == TRACKED

    def decide(self, status: str, reason: str = '', restarted: str = '',
               out_of_memory: bool = False) -> 'SessionFrame':
        """Set the session's verdict on this frame; return the frame."""
        self.status, self.reason = status, reason
        self.restarted, self.out_of_memory = restarted, out_of_memory
        return self


class TrackingSession:
    """Run frames through a :class:`Tracker` with restart, anchoring and a non-finite guard.

    The frames a centred window holds back wait in the tracker's window (the frame rides
    along as the tracker's tag), nowhere else.
    """

    def __init__(self, tracker: Tracker):
        """Start a session on ``tracker`` (the odometry frame is the base at the first frame)."""
        self.tracker = tracker
        self.anchor = np.eye(4)            # odom_T_(tracker's odom) after restarts
        self.last_odom_T_base = np.eye(4)  # last published pose
        self.last_stamp_ns: Optional[int] = None   # stamp of the last published pose
        self.last_input_ns: Optional[int] = None   # last stamp the tracker accepted
        self.last_intrinsics: Optional[Intrinsics] = None  # of the last accepted frame
        self.restarts = 0
        gap_s = tracker.config.input.max_gap_s
        self.max_gap_ns = int(gap_s * 1e9) if gap_s > 0 else None

    def restart(self):
        """Restart the tracker; the next pose continues from the last published one.

        A frame the centred window held back is forgotten (it stays :data:`PENDING`).
        """
        self.anchor = self.last_odom_T_base.copy()
        self.tracker.reset()
        self.last_stamp_ns = None
        self.last_input_ns = None
        self.last_intrinsics = None
        self.restarts += 1

    def _restart_reason(self, stamp_ns: int, intrinsics: Intrinsics) -> str:
        return restart_reason(self.last_input_ns, stamp_ns, self.max_gap_ns,
                              self.last_intrinsics, intrinsics)

    def track(self, frame: SessionFrame) -> SessionFrame:
        """Process one frame (see the module docstring); never raises on a bad frame.

        Returns the frame the tracker's estimate describes, decided: ``frame`` itself, or with
        a centred window the previous frame (``frame`` then stays :data:`PENDING`, held back
        until the next call or :meth:`finish`). A frame with no estimate now (skipped,
        rejected, failed) is ``frame``.
        """
        stamp_ns = frame.stamp_ns
        if self.last_input_ns is not None and stamp_ns == self.last_input_ns:
            return frame.decide(REJECTED, f'repeated stamp {stamp_ns} ns (the same frame '
                                'twice?): dropped, tracking continues')
        restarted = self._restart_reason(stamp_ns, frame.intrinsics)
        if restarted:
            self.restart()
        try:
            estimate = self.tracker.track(stamp_ns, frame.image, frame.intrinsics, tag=frame)
        except TrackerError as error:
            return frame.decide(REJECTED, str(error), restarted)
        except Exception as error:  # noqa: B902 - a failing frame must not end the stream
            out_of_memory = isinstance(error, torch.cuda.OutOfMemoryError)
            if out_of_memory and torch.cuda.is_available():
                torch.cuda.empty_cache()
            self.restart()
            what = 'out of GPU memory' if out_of_memory else f'{type(error).__name__}'
            return frame.decide(FAILED, f'tracker failed ({what}: {error}): frame skipped, '
                                'tracking restarted', restarted, out_of_memory)
        self.last_input_ns = stamp_ns
        self.last_intrinsics = frame.intrinsics
        if estimate is None:
            return frame.decide(SKIPPED, 'no estimate for this frame now (input.stride skips '
                                'it, or the centred window holds it back)', restarted)
        return self._publishable(estimate, restarted)

    def finish(self) -> Optional[SessionFrame]:
        """Return the frame the tracker still holds back (centred window), decided, or None."""
        finish = getattr(self.tracker, 'finish', None)
        estimate = finish() if finish is not None else None
        return None if estimate is None else self._publishable(estimate, '')

    def _publishable(self, estimate: Estimate, restarted: str) -> SessionFrame:
        # The frame holds its estimate; the estimate lets go of the frame, so no reference
        # cycle keeps a frame's image and depth alive until the cyclic GC runs.
        frame, estimate.tag = estimate.tag, None
        frame.estimate = estimate
        if not (np.isfinite(estimate.odom_T_base).all() and np.isfinite(estimate.depth).any()):
            self.restart()
            return frame.decide(NON_FINITE, 'non-finite output: not published, tracker reset',
                                restarted)
        stamp_ns = frame.stamp_ns
        frame.previous_odom_T_base = self.last_odom_T_base if self.last_stamp_ns is not None \
            else None
        frame.dt_s = (stamp_ns - self.last_stamp_ns) * 1e-9 if self.last_stamp_ns else 0.0
        frame.odom_T_base = self.anchor @ estimate.odom_T_base
        self.last_odom_T_base = frame.odom_T_base
        self.last_stamp_ns = stamp_ns
        return frame.decide(TRACKED, restarted=restarted)


# Covariance of a well-tracked frame (m^2 and rad^2 per frame) and its growth with the residual.
LOST_QUALITY = 0.3
BASE_POSITION_VARIANCE = 1e-4
BASE_ROTATION_VARIANCE = 1e-5
LOST_VARIANCE = 1e3
# The factors of the motion's sources (pose_covariance): the network's motion is 1.
#: A geometric rotation from this many essential-matrix inliers counts like the network's.
REFERENCE_INLIERS = 100
#: ... and a geometric direction from them with this median parallax (input px).
REFERENCE_PARALLAX_PX = 2.0
#: Every geometric factor is clamped to this range (finite, non-zero).
MIN_SOURCE_FACTOR, MAX_SOURCE_FACTOR = 0.05, 10.0
#: The network's rotation or direction where the geometric stage fell back to it.
FALLBACK_FACTOR = 4.0
#: A standing camera (the tracks did not move): zero motion, small but finite variance.
STANDING_FACTOR = 0.01
#: The previous frame's step length (no step found and no metric scale yet).
PREVIOUS_STEP_FACTOR = 10.0
#: The Estimate fields :func:`pose_covariance` reads besides the quality (its keywords).
COVARIANCE_FIELDS = ('rotation_source', 'direction_source', 'step_source', 'geometry_fallback',
                     'geometry_inliers', 'geometry_parallax_px')


def _clamp(value: float) -> float:
    if not math.isfinite(value):
        return MAX_SOURCE_FACTOR
    return min(max(value, MIN_SOURCE_FACTOR), MAX_SOURCE_FACTOR)


def _network_factor(geometry_fallback: str) -> float:
    # The first frame after a (re)start has no geometry to fall back from.
    fell_back = bool(geometry_fallback) and geometry_fallback != 'first_frame'
    return FALLBACK_FACTOR if fell_back else 1.0


def pose_covariance(quality: float, lost_quality: float = LOST_QUALITY,
                    rotation_source: str = 'network', direction_source: str = 'network',
                    step_source: str = 'network', geometry_fallback: str = '',
                    geometry_inliers: int = 0, geometry_parallax_px: float = float('nan')):
    """Return the 6x6 pose covariance (row-major, 36 values) and whether tracking is lost.

    The diagonal, per frame: position (x, y, z) in m^2, rotation (about x, y, z) in rad^2::

        var_position = BASE_POSITION_VARIANCE * g * (f_direction + f_step) / 2
        var_rotation = BASE_ROTATION_VARIANCE * g * f_rotation
        g = 1 + (quality / (0.1 lost_quality))^2      (the photometric residual)

    and ``LOST_VARIANCE`` everywhere when the residual is above ``lost_quality`` or unknown
    (NaN: the first frame). The source factors (the Estimate's fields of the same names;
    ``N = max(geometry_inliers, 1)``, ``p = geometry_parallax_px``; ``clamp`` to
    [MIN_SOURCE_FACTOR, MAX_SOURCE_FACTOR], a non-finite value to the maximum):

    * ``f_rotation``: ``geometry`` or ``geometry_rotation_only``: ``clamp(REFERENCE_INLIERS /
      N)`` (500 inliers 0.2, 30 inliers 3.3); ``standing``: STANDING_FACTOR; the network's
      (``network``, ``refined_network``): 1, or FALLBACK_FACTOR when ``geometry_fallback``
      says the geometric stage fell back to it (any reason but ``first_frame``);
    * ``f_direction``: ``geometry``: ``clamp(REFERENCE_INLIERS / N * (REFERENCE_PARALLAX_PX /
      p)^2)`` (direction error ~ noise / (sqrt(N) parallax)); ``standing`` and the network's
      as for the rotation;
    * ``f_step``: ``previous``: PREVIOUS_STEP_FACTOR; ``standing``: STANDING_FACTOR; any
      other (``network``, ``road``, ``triangulated``, ``first_frame``): 1.

    With ``geometry.mode: off`` every factor is 1: the covariance of the residual alone.
    Finite and non-zero always. The frame pipeline reports it for the node and replay.
    """
    lost = not math.isfinite(quality) or quality > lost_quality
    if lost:
        diagonal = [LOST_VARIANCE] * 6
    else:
        growth = 1.0 + (quality / (0.1 * lost_quality)) ** 2
        inliers = max(int(geometry_inliers), 1)
        if rotation_source in ('geometry', 'geometry_rotation_only'):
            f_rotation = _clamp(REFERENCE_INLIERS / inliers)
        elif rotation_source == 'standing':
            f_rotation = STANDING_FACTOR
        else:
            f_rotation = _network_factor(geometry_fallback)
        if direction_source == 'geometry':
            parallax = geometry_parallax_px
            f_direction = _clamp(REFERENCE_INLIERS / inliers
                                 * (REFERENCE_PARALLAX_PX / parallax) ** 2
                                 if math.isfinite(parallax) and parallax > 0 else math.inf)
        elif direction_source == 'standing':
            f_direction = STANDING_FACTOR
        else:
            f_direction = _network_factor(geometry_fallback)
        f_step = {'previous': PREVIOUS_STEP_FACTOR, 'standing': STANDING_FACTOR}.get(
            step_source, 1.0)
        diagonal = ([BASE_POSITION_VARIANCE * growth * (f_direction + f_step) / 2] * 3
                    + [BASE_ROTATION_VARIANCE * growth * f_rotation] * 3)
    covariance = np.zeros(36)
    covariance[::7] = diagonal  # the diagonal of the row-major 6x6
    return covariance, lost
