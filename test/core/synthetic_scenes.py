"""Rendered scenes for the geometric stage's known-answer tests, each rendered once a session.

The synthetic world (:mod:`tcsfm_ros.data.synthetic`) at a camera's size, 640 x 192 (KITTI 00's
intrinsics scaled), with exact poses; the renders are cached here (``lru_cache``) so the test
modules of the geometric stage, the road step and the hybrid share them. Frames:
``camera_T_previous`` maps points from the previous optical frame into the current one.
"""

from functools import lru_cache
import math
from typing import List, Tuple

import numpy as np

from tcsfm_ros.data.synthetic import relative_pose, SyntheticConfig, SyntheticSequence
from tcsfm_ros.data.synthetic.sequence import MovingObject

WIDTH, HEIGHT = 640, 192
#: The drive whose pairs the stage meets its bound on (a straight at 1.25 m per frame).
DRIVE_SEED = 8
#: The drive whose road is a plane to the millimetre over the corridor (0.52 m per frame).
FLAT_ROAD_SEED = 11
DRIVE_FRAMES = 7
#: A vehicle ahead in the ego lane: (length, width, height) m, a lorry's.
LORRY_SIZE_M = (8.0, 2.5, 3.2)


def k_matrix(sequence: SyntheticSequence) -> np.ndarray:
    """Return ``[3,3]`` float64 intrinsics of ``sequence``'s camera."""
    i = sequence.intrinsics
    return np.array([[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]])


def camera_T_previous(sequence: SyntheticSequence, index: int) -> np.ndarray:
    """Return ``[4,4]`` the exact motion from frame ``index - 1`` to frame ``index``."""
    return relative_pose(sequence, index - 1, index)


def drive(seed: int = DRIVE_SEED, frames: int = DRIVE_FRAMES) -> Tuple[SyntheticSequence, List]:
    """Return ``(sequence, [SyntheticFrame])``: the first ``frames`` frames of a drive."""
    return _drive(int(seed), int(frames))


@lru_cache(maxsize=None)
def _drive(seed: int, frames: int):
    sequence = SyntheticSequence(seed, SyntheticConfig(frames=frames + 1, width=WIDTH,
                                                       height=HEIGHT))
    return sequence, [sequence.render(index) for index in range(frames)]


@lru_cache(maxsize=None)
def drive_behind_a_lorry(distance_m: float = 4.0, speed_factor: float = 1.2):
    """Return ``(sequence, [SyntheticFrame])``: :func:`drive` with a lorry ahead in the lane.

    The lorry's tail is ``distance_m`` ahead of the camera at frame 0 and it drives at
    ``speed_factor`` times the camera's speed (pulling away); it fills about a third of the
    frame. Without it the frames are :func:`drive`'s (the same town, the same plan: the
    vehicles are drawn after both).
    """
    sequence = SyntheticSequence(DRIVE_SEED, SyntheticConfig(
        frames=DRIVE_FRAMES + 1, width=WIDTH, height=HEIGHT, moving_objects=1))
    length = LORRY_SIZE_M[0]
    sequence.moving_objects = [MovingObject(
        sequence.moving_objects[0].obj, float(sequence.arc_length[0]) + distance_m + length / 2,
        float(sequence.speed[0]) * speed_factor, 1, 0.0, LORRY_SIZE_M)]
    return sequence, [sequence.render(index) for index in range(DRIVE_FRAMES)]


@lru_cache(maxsize=None)
def stop_with_traffic(seed: int = DRIVE_SEED, frames: int = 3):
    """Return ``(sequence, [SyntheticFrame])``: ``frames`` frames standing at the first stop.

    Two cars drive in the neighbouring lanes (their pixels change from frame to frame); the
    camera's pose is the same in all the frames returned.
    """
    sequence = SyntheticSequence(seed, SyntheticConfig(  # a short town: stop after 15-20 m
        frames=60, width=WIDTH, height=HEIGHT, moving_objects=2, first_stop_m=(15.0, 20.0)))
    standing = np.flatnonzero(sequence.speed == 0.0)
    first = int(standing[1])  # the frame after the stop's first: the camera has stopped
    rendered = [sequence.render(first + offset) for offset in range(frames)]
    assert all(sequence.speed[frame.index] == 0.0 for frame in rendered[:-1])
    return sequence, rendered


def yaw_T(angle_rad: float) -> np.ndarray:
    """Return ``[4,4]``: a turn by ``angle_rad`` about the optical y axis (down)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    transform = np.eye(4)
    transform[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return transform


@lru_cache(maxsize=None)
def turn_on_the_spot(step_deg: float = 3.0, frames: int = 4):
    """Return ``(sequence, [image], camera_T_previous)``: a camera turning about its vertical.

    The drive's first camera turns by ``step_deg`` per frame about its own vertical axis (the
    optical y axis), without moving (``render_view``); ``camera_T_previous`` is the exact
    motion of every pair.
    """
    sequence = SyntheticSequence(DRIVE_SEED, SyntheticConfig(frames=DRIVE_FRAMES + 1,
                                                             width=WIDTH, height=HEIGHT))
    start = sequence.town_T_camera[0]
    images = [sequence.render_view(start @ yaw_T(math.radians(step_deg * index)),
                                   sequence.intrinsics)[0] for index in range(frames)]
    return sequence, images, np.linalg.inv(yaw_T(math.radians(step_deg)))
