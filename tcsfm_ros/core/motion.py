"""Motion priors of a ground vehicle: ``motion.model: free | planar | nonholonomic``.

Applied to each frame's metric motion after egomotion, PFT and the pose refinement, before
the integration (:class:`tcsfm_ros.core.tracker.Tracker`). The prior works in the **base
frame** (REP-103: x forward, y left, z up): the camera's motion ``previous_T_camera`` becomes
the base's ``previous_T_base = base_T_camera previous_T_camera camera_T_base`` through
``camera.base_T_camera_*``, so a pitched, rolled or offset camera sees the same prior.

- ``free``: the estimate as it is (the default).
- ``planar``: the base does not roll, pitch or climb beyond a tolerance: per frame, roll and
  pitch (fixed axes, ``R = Rz(yaw) Ry(pitch) Rx(roll)``) are clamped to
  ``+-motion.max_tilt_deg`` and the vertical part of the translation to
  ``+-motion.max_climb`` times the step length, which is kept (the horizontal part takes up
  the rest).
- ``nonholonomic``: ``planar``, and the base moves along a circular arc: over one frame the
  ground-plane translation points half the yaw change off the old heading, ``(cos(yaw/2),
  sin(yaw/2))`` (forward) or its opposite (reverse; only with ``motion.allow_reverse``, the
  sign then from the estimate with a hysteresis of ``motion.reverse_frames`` frames). The
  horizontal length stays the estimate's, so the step length (scale) is unchanged.

A step the prior turns by more than ``motion.contradiction_deg`` (a large sideways or
backward component) is a *contradiction*: counted and reported, not hidden. Steps shorter than
``motion.min_step_m`` neither vote on the direction nor count (their direction is noise).

Everything is numpy float64; lengths in m, angles in rad unless a name says ``_deg``.
"""

from dataclasses import dataclass
import enum
import math
from typing import Dict, Tuple

import numpy as np

from tcsfm_ros.core.config_model import enum_field, require
from tcsfm_ros.core.geometry import se3


class MotionModel(str, enum.Enum):
    """Which motion prior is applied to each frame's motion (see the module docstring)."""

    FREE = 'free'
    PLANAR = 'planar'
    NONHOLONOMIC = 'nonholonomic'


@dataclass(frozen=True)
class MotionConfig:
    """The motion prior (``motion.*``; :mod:`tcsfm_ros.core.motion`).

    Attributes:
        model: ``free`` (default), ``planar`` or ``nonholonomic``; see :class:`MotionModel`.
        max_tilt_deg: per-frame roll and pitch of the base kept by ``planar`` and
            ``nonholonomic`` (deg; beyond it they are clamped; 0 = strictly planar).
        max_climb: vertical motion kept, as a fraction of the step length (0.05 = a 5 %
            change of grade in one frame; 0 = strictly planar).
        allow_reverse: ``nonholonomic`` may move backwards along the arc; the direction then
            follows the estimate once it has pointed the other way ``reverse_frames`` times in
            a row. False: always forward.
        reverse_frames: the hysteresis of ``allow_reverse`` (frames, >= 1).
        min_step_m: steps shorter than this (m) do not vote on the direction and are never
            counted as contradictions.
        contradiction_deg: a step whose translation the prior turns by more than this (deg)
            counts as a contradiction (``Estimate.motion_contradiction``).

    """

    model: MotionModel = MotionModel.FREE
    max_tilt_deg: float = 0.5
    max_climb: float = 0.05
    allow_reverse: bool = False
    reverse_frames: int = 3
    min_step_m: float = 0.05
    contradiction_deg: float = 30.0

    def __post_init__(self):
        """Validate every field."""
        s = 'motion'
        object.__setattr__(self, 'model', enum_field(s, 'model', MotionModel, self.model))
        for name, upper in (('max_tilt_deg', 90.0), ('max_climb', 1.0), ('min_step_m', math.inf),
                            ('contradiction_deg', 180.0)):
            value = getattr(self, name)
            require(isinstance(value, (int, float)) and not isinstance(value, bool)
                    and 0.0 <= value <= upper and math.isfinite(value), s, name,
                    f'must be a finite number in [0, {upper:g}]', value)
        require(isinstance(self.allow_reverse, bool), s, 'allow_reverse',
                'must be true or false', self.allow_reverse)
        require(isinstance(self.reverse_frames, int) and not isinstance(self.reverse_frames, bool)
                and self.reverse_frames >= 1, s, 'reverse_frames', 'must be an integer >= 1',
                self.reverse_frames)


def base_motion(previous_T_camera: np.ndarray, base_T_camera: np.ndarray) -> np.ndarray:
    """Return ``previous_T_base`` ``[4,4]``: the base's motion over a frame, in the old base.

    ``previous_T_camera`` ``[4,4]`` is the camera's motion (current optical frame in the
    previous one, m); ``base_T_camera`` ``[4,4]`` the mounting (m).
    """
    return base_T_camera @ previous_T_camera @ np.linalg.inv(base_T_camera)


def camera_motion(previous_T_base: np.ndarray, base_T_camera: np.ndarray) -> np.ndarray:
    """Return ``previous_T_camera`` ``[4,4]`` of a base motion (the inverse of base_motion)."""
    return np.linalg.inv(base_T_camera) @ previous_T_base @ base_T_camera


def arc_direction(yaw: float) -> np.ndarray:
    """Return the unit ground-plane direction ``[2]`` (x, y) of a forward arc turning ``yaw``.

    A base that keeps its steering over one frame moves on a circle; the chord from the old to
    the new position leaves the old heading at half the heading change (straight: ``(1, 0)``).
    Reverse motion along the same circle is the opposite direction.
    """
    return np.array([math.cos(0.5 * yaw), math.sin(0.5 * yaw)])


def planar_motion(previous_T_base: np.ndarray, max_tilt_rad: float,
                  max_climb: float) -> np.ndarray:
    """Return ``previous_T_base`` ``[4,4]`` with roll, pitch and climb clamped, length kept.

    Roll and pitch (rad) beyond ``+-max_tilt_rad`` are clamped to it; the vertical translation
    (base z, m) to ``+-max_climb`` times the step length; the horizontal part is rescaled so
    the length is unchanged (along the arc direction of the yaw if it was zero).
    """
    roll, pitch, yaw = se3.rpy_from_rotation(previous_T_base[:3, :3])
    out = np.eye(4)
    if abs(roll) > max_tilt_rad or abs(pitch) > max_tilt_rad:
        roll = max(-max_tilt_rad, min(max_tilt_rad, roll))
        pitch = max(-max_tilt_rad, min(max_tilt_rad, pitch))
        out[:3, :3] = se3.rotation_from_rpy(roll, pitch, yaw).numpy()
    else:
        out[:3, :3] = previous_T_base[:3, :3]
    t = np.asarray(previous_T_base[:3, 3], dtype=np.float64)
    length = float(np.linalg.norm(t))
    climb = max(-max_climb * length, min(max_climb * length, float(t[2])))
    if climb == t[2]:
        out[:3, 3] = t
        return out
    horizontal = float(np.linalg.norm(t[:2]))
    direction = t[:2] / horizontal if horizontal > 1e-12 * length else arc_direction(yaw)
    out[:2, 3] = direction * math.sqrt(max(length ** 2 - climb ** 2, 0.0))
    out[2, 3] = climb
    return out


def nonholonomic_motion(previous_T_base: np.ndarray, max_tilt_rad: float, max_climb: float,
                        direction: int = 1) -> np.ndarray:
    """Return the :func:`planar_motion` of ``previous_T_base`` with its chord on the arc.

    The ground-plane translation becomes ``direction * |t_xy| * arc_direction(yaw)``
    (``direction`` +1 forward, -1 reverse); its length, the climb and the rotation are the
    planar motion's.
    """
    if direction not in (1, -1):
        raise ValueError(f'direction must be +1 (forward) or -1 (reverse), got {direction!r}')
    out = planar_motion(previous_T_base, max_tilt_rad, max_climb)
    _, _, yaw = se3.rpy_from_rotation(out[:3, :3])
    out[:2, 3] = direction * float(np.linalg.norm(out[:2, 3])) * arc_direction(yaw)
    return out


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Return the angle (deg) between vectors ``a`` and ``b`` (0 if either is zero)."""
    norms = float(np.linalg.norm(a) * np.linalg.norm(b))
    if norms <= 0.0:
        return 0.0
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(a, b)) / norms))))


def rotation_angle_deg(a_R_b: np.ndarray) -> float:
    """Return the rotation angle (deg) of ``a_R_b`` ``[3,3]``."""
    return math.degrees(math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(a_R_b)) - 1.0)))))


#: The Estimate fields of a frame without a prior (free, or the first frame).
NO_PRIOR = {'motion_translation_change_deg': float('nan'),
            'motion_rotation_change_deg': float('nan'), 'motion_contradiction': False,
            'motion_reverse': False}


class MotionPrior:
    """The configured prior with its state (direction and hysteresis, contradictions)."""

    def __init__(self, config: MotionConfig, base_T_camera: np.ndarray):
        """Apply ``config`` to motions of a camera mounted at ``base_T_camera`` ``[4,4]`` (m)."""
        self.config = config
        self.base_T_camera = np.asarray(base_T_camera, dtype=np.float64)
        self._max_tilt = math.radians(config.max_tilt_deg)
        self.reset()

    def reset(self):
        """Drive forward again and forget the hysteresis and the contradiction count."""
        self.direction = 1
        self._against = 0
        self.contradictions = 0

    def _vote(self, estimated_xy: np.ndarray, yaw: float, length: float) -> int:
        """Update and return the direction (+1/-1) from the estimate's ground-plane chord."""
        if not self.config.allow_reverse or length < self.config.min_step_m:
            return self.direction
        along = float(np.dot(estimated_xy, arc_direction(yaw)))
        sign = 1 if along >= 0.0 else -1
        if sign == self.direction:
            self._against = 0
        else:
            self._against += 1
            if self._against >= self.config.reverse_frames:
                self.direction, self._against = sign, 0
        return self.direction

    def apply(self, previous_T_camera: np.ndarray) -> Tuple[np.ndarray, Dict[str, object]]:
        """Return ``(previous_T_camera`` ``[4,4]`` after the prior, Estimate fields``)``.

        The fields: ``motion_translation_change_deg`` (angle the prior turned the translation
        by), ``motion_rotation_change_deg`` (angle of the rotation change),
        ``motion_contradiction`` (the first above ``contradiction_deg`` on a step of at least
        ``min_step_m``), ``motion_reverse`` (nonholonomic moving backwards) and
        ``motion_contradictions`` (count since :meth:`reset`). ``free``, and a motion with a
        non-finite entry, return it unchanged with NaN angles.
        """
        cfg = self.config
        if cfg.model is MotionModel.FREE or not np.isfinite(previous_T_camera).all():
            # A non-finite motion is left for the session's guard, and does not vote.
            return previous_T_camera, dict(NO_PRIOR, motion_contradictions=self.contradictions)
        estimated = base_motion(np.asarray(previous_T_camera, dtype=np.float64),
                                self.base_T_camera)
        t = estimated[:3, 3]
        length = float(np.linalg.norm(t))
        if cfg.model is MotionModel.PLANAR:
            prior = planar_motion(estimated, self._max_tilt, cfg.max_climb)
        else:
            planar = planar_motion(estimated, self._max_tilt, cfg.max_climb)
            _, _, yaw = se3.rpy_from_rotation(planar[:3, :3])
            direction = self._vote(t[:2], yaw, length)
            prior = nonholonomic_motion(estimated, self._max_tilt, cfg.max_climb, direction)
        turned = angle_between_deg(t, prior[:3, 3])
        contradiction = length >= cfg.min_step_m and turned > cfg.contradiction_deg
        self.contradictions += int(contradiction)
        fields = {'motion_translation_change_deg': turned,
                  'motion_rotation_change_deg': rotation_angle_deg(
                      estimated[:3, :3].T @ prior[:3, :3]),
                  'motion_contradiction': bool(contradiction),
                  'motion_reverse': bool(cfg.model is MotionModel.NONHOLONOMIC
                                         and self.direction < 0),
                  'motion_contradictions': self.contradictions}
        return camera_motion(prior, self.base_T_camera), fields
