"""Per-sequence ranges of the synthetic world: speed, frame rate, camera mounting and lens.

Each range is a :class:`~tcsfm_ros.data.synthetic.sequence.SyntheticConfig` field that is
either one number (every sequence has it) or a ``(low, high)`` pair (each sequence draws its own
value from it, from its seed). The draws come from a generator of their own (seeded with the
sequence's seed), one uniform number per range in a fixed order, so the town, the drive and
the traffic of a seed are drawn exactly as before, and a config whose ranges are all single
numbers at their defaults renders every seed bit for bit as before the ranges existed.

Frames: the vehicle base frame is REP-103 (x forward, y left, z up) on the road surface under
the camera, aligned with the road (yaw = the road's heading, pitch = its grade); the camera's
optical frame (x right, y down, z forward) sits ``camera_height_m`` above it along its z axis.
``pitch_deg`` tilts the optical axis up (positive) or down (negative) about the optical x axis,
``roll_deg`` turns the camera about its optical axis (right-handed about z forward): so
``base_R_camera = R_level Rx(pitch) Rz(roll)`` with ``R_level`` the level optical rotation.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

from tcsfm_ros.core.geometry.camera import Intrinsics

#: The range fields: name -> (smallest allowed, largest allowed, drawn log-uniformly).
#: ``frame_rate_hz`` and ``hfov_deg`` may also be None (the config's ``rate_hz``; KITTI 00's
#: lens).
RANGE_FIELDS = {
    'speed_factor': (0.01, 10.0, True),
    'frame_rate_hz': (0.5, 200.0, True),
    'camera_height_m': (0.1, 10.0, False),
    'pitch_deg': (-45.0, 45.0, False),
    'roll_deg': (-20.0, 20.0, False),
    'hfov_deg': (20.0, 150.0, False),
}
_OPTIONAL = ('frame_rate_hz', 'hfov_deg')
#: ``base_R_camera`` of a level camera: optical x = -y_base, y = -z_base, z = x_base.
LEVEL_BASE_R_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_SALT = 24  # the mounting generator's extra seed word


def check_range(name: str, value):
    """Return ``value`` of range field ``name`` as a number, a ``(low, high)`` tuple or None.

    Raises:
        ValueError: naming ``name``, for anything but a finite number or an ordered pair of
            them inside the field's bounds (None only where the field allows it).

    """
    smallest, largest, _ = RANGE_FIELDS[name]
    if value is None:
        if name in _OPTIONAL:
            return None
        raise ValueError(f'{name} must be a number or a [low, high] pair, got None')
    pair = isinstance(value, (list, tuple))
    values = tuple(value) if pair else (value,)
    if (pair and len(values) != 2) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in values):
        raise ValueError(f'{name} must be a number or a [low, high] pair of numbers, got '
                         f'{value!r}')
    if not all(smallest <= v <= largest for v in values):
        raise ValueError(f'{name} must lie in [{smallest}, {largest}], got {value!r}')
    if pair and values[0] > values[1]:
        raise ValueError(f'{name} must be [low, high] with low <= high, got {value!r}')
    return (float(values[0]), float(values[1])) if pair else value


def _draw(name: str, value, u: float):
    """Return the value of range ``name`` for a sequence whose uniform draw is ``u`` in [0,1)."""
    if not isinstance(value, tuple):
        return value
    low, high = value
    if RANGE_FIELDS[name][2]:
        return math.exp(math.log(low) + u * (math.log(high) - math.log(low)))
    return low + u * (high - low)


def optical_tilt(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """Return ``Rx(pitch) Rz(roll)`` ``[3,3]``: the mounting's turn of the level optical frame."""
    cp, sp, cr, sr = math.cos(pitch_rad), math.sin(pitch_rad), math.cos(roll_rad), \
        math.sin(roll_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rx @ rz


def intrinsics_for_fov(hfov_deg: float, width: int, height: int) -> Intrinsics:
    """Return the pinhole camera of ``hfov_deg`` horizontal field of view on ``width x height``.

    Square pixels (``fy = fx``), the principal point at the image centre (pixel centres at
    integer coordinates: ``cx = (W - 1) / 2``); the field of view spans the image's outer edges,
    ``fx = (W / 2) / tan(hfov / 2)``.
    """
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    return Intrinsics(fx, fx, (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))


@dataclass(frozen=True)
class Mounting:
    """What one sequence drew: its speed band, frame rate, camera mounting and lens.

    Attributes:
        speed_m_per_frame: bounds of the cruising speed, m per frame at ``rate_hz``.
        rate_hz: frame rate of the sequence.
        moving_speed_factor: factor on the traffic's speeds per frame (the frame rate's
            effect; 1 at the config's rate).
        camera_height_m: height of the optical centre above the road (m).
        pitch_rad, roll_rad: the camera's tilt (rad), see the module docstring.
        intrinsics: the camera at the rendered size.
        tilt: ``[3,3]`` ``Rx(pitch) Rz(roll)``, None for a level camera.

    """

    speed_m_per_frame: Tuple[float, float]
    rate_hz: float
    moving_speed_factor: float
    camera_height_m: float
    pitch_rad: float
    roll_rad: float
    intrinsics: Intrinsics
    tilt: Optional[np.ndarray]

    @property
    def base_T_camera(self) -> np.ndarray:
        """Return ``base_T_camera`` ``[4,4]`` (m): the optical frame in the vehicle base frame."""
        transform = np.eye(4)
        transform[:3, :3] = LEVEL_BASE_R_CAMERA if self.tilt is None \
            else LEVEL_BASE_R_CAMERA @ self.tilt
        transform[2, 3] = self.camera_height_m
        return transform


def draw_mounting(seed: int, config, default_intrinsics: Intrinsics) -> Mounting:
    """Draw the ranges of ``config`` (a ``SyntheticConfig``) for the sequence of ``seed``.

    ``default_intrinsics`` is the camera when ``config.hfov_deg`` is None. Single numbers are
    taken as they are (no arithmetic), so default settings give exactly the old sequence.
    """
    draws = np.random.default_rng([int(seed), 20240611, _SALT]).uniform(size=len(RANGE_FIELDS))
    value = {name: _draw(name, getattr(config, name), float(u))
             for name, u in zip(RANGE_FIELDS, draws)}
    rate = config.rate_hz if value['frame_rate_hz'] is None else float(value['frame_rate_hz'])
    speed = tuple(config.speed_m_per_frame)
    moving = 1.0
    if value['speed_factor'] != 1.0 or rate != config.rate_hz:
        per_frame = value['speed_factor'] * config.rate_hz / rate
        speed = tuple(v * per_frame for v in speed)
        moving = config.rate_hz / rate
    intrinsics = default_intrinsics if value['hfov_deg'] is None else \
        intrinsics_for_fov(value['hfov_deg'], config.width, config.height)
    pitch, roll = math.radians(value['pitch_deg']), math.radians(value['roll_deg'])
    tilt = None if pitch == 0.0 and roll == 0.0 else optical_tilt(pitch, roll)
    return Mounting(speed, rate, moving, float(value['camera_height_m']), pitch, roll,
                    intrinsics, tilt)
