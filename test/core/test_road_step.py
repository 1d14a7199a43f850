"""The road step (issue 30): known answers for its parts and on rendered drives.

Closed-form answers for the golden-section search, the plane-induced homography and the
normal turned along the travel; on the synthetic world (:mod:`synthetic_scenes`, 640 x 192,
exact poses) the step from the road with the exact rotation and direction is compared with the
exact step. Frames: ``camera_T_previous`` maps the previous optical frame into the current one.
"""

import math
from pathlib import Path
import sys

import numpy as np
import pytest

from tcsfm_ros.core.geometric import grey_image
from tcsfm_ros.core.hybrid import MAX_NORMAL_CORRECTION_DEG, road_corridor
from tcsfm_ros.core.road_step import (golden_section, normal_along_travel, plane_homography,
                                      road_step)

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synthetic_scenes as scenes  # noqa: E402,I100

#: The issue's bound on the step length (relative).
MAX_STEP_ERROR = 0.02
DOWN = np.array([0.0, 1.0, 0.0])  # a level camera's road normal (optical y points down)


def _rotation(axis, angle_rad) -> np.ndarray:
    """Return ``[3,3]`` the rotation by ``angle_rad`` about the unit ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                      [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * cross + (1 - math.cos(angle_rad)) * cross @ cross


def test_golden_section_finds_the_minimum_of_a_parabola():
    calls = []

    def parabola(x):
        calls.append(x)
        return 3.0 * (x - 1.2345) ** 2 + 0.5

    x, value = golden_section(parabola, 0.0, 5.0, 1e-6)
    assert abs(x - 1.2345) < 1e-6 and value == pytest.approx(0.5, abs=1e-11)
    # One evaluation per shrink by 0.618: log(5e6) / log(1.618) = 32, plus the first two.
    assert len(calls) <= 35
    # A minimum at the bracket's edge is approached to the tolerance.
    x, _ = golden_section(lambda v: (v + 1.0) ** 2, 0.0, 2.0, 1e-4)
    assert 0.0 <= x < 1e-4


def test_plane_homography_maps_a_road_point_exactly():
    k = np.array([[370.0, 0.0, 313.0], [0.0, 367.0, 94.0], [0.0, 0.0, 1.0]])
    normal = _rotation([1.0, 0.0, 0.0], math.radians(4.0)) @ DOWN  # a camera pitched 4 deg
    height = 1.65
    rotation = _rotation([0.2, 1.0, 0.1], math.radians(2.5))
    translation = np.array([0.1, -0.02, -1.3])  # camera_t_previous (m)
    homography = plane_homography(k, rotation, translation, normal, height)
    rng = np.random.default_rng(3)
    for _ in range(20):
        # A point on the road n . X = h, seen from the previous camera and the current one.
        ray = np.array([rng.uniform(-1.0, 1.0), rng.uniform(0.1, 0.5), 1.0])
        point = ray * height / float(normal @ ray)
        assert float(normal @ point) == pytest.approx(height)
        previous = k @ point
        current = k @ (rotation @ point + translation)
        mapped = homography @ previous
        assert np.allclose(mapped[:2] / mapped[2], current[:2] / current[2], atol=1e-9)
    # A point off the plane (0.5 m above the road) is not mapped there.
    point = ray * (height - 0.5) / float(normal @ ray)
    current, mapped = k @ (rotation @ point + translation), homography @ (k @ point)
    assert np.linalg.norm(mapped[:2] / mapped[2] - current[:2] / current[2]) > 1.0


def test_normal_along_travel_is_perpendicular_to_the_travel_or_kept():
    limit = math.radians(MAX_NORMAL_CORRECTION_DEG)
    rotation = _rotation([0.0, 1.0, 0.0], math.radians(1.0))  # a gentle turn
    for pitch_deg in (-2.0, 0.5, 2.9):
        # The camera travels 'pitch_deg' up the road (forward is +z, up is -y).
        travel = np.array([0.0, -math.sin(math.radians(pitch_deg)),
                           math.cos(math.radians(pitch_deg))])
        direction = -rotation @ travel  # camera_t_previous of that travel
        turned = normal_along_travel(DOWN, rotation, direction, limit)
        assert np.linalg.norm(turned) == pytest.approx(1.0)
        assert abs(float(turned @ travel)) < 1e-12
        assert math.degrees(math.acos(min(1.0, float(turned @ DOWN)))) == pytest.approx(
            abs(pitch_deg), abs=1e-9)
        assert turned[1] > 0.99 and abs(turned[0]) < 1e-12  # still down, turned in pitch only
    # A correction beyond the limit keeps the mounting's normal.
    travel = np.array([0.0, -math.sin(math.radians(3.5)), math.cos(math.radians(3.5))])
    assert np.array_equal(normal_along_travel(DOWN, rotation, -rotation @ travel, limit), DOWN)
    # No travel: the normal is kept.
    assert np.array_equal(normal_along_travel(DOWN, rotation, np.zeros(3), limit), DOWN)


def test_road_corridor_lies_below_the_horizon_within_its_bounds():
    k = np.array([[370.0, 0.0, 313.0], [0.0, 367.0, 94.0], [0.0, 0.0, 1.0]])
    width, height, camera_height = 640, 192, 1.65
    corridor = road_corridor(k, width, height, DOWN, camera_height)
    ys, xs = np.nonzero(corridor)
    assert len(ys) > 0.1 * width * height
    assert (ys > k[1, 2]).all()  # below the horizon only
    # The level camera's closed form: a row y meets the road at z = fy h / (y - cy).
    columns, rows = np.meshgrid(np.arange(width), np.arange(height))
    with np.errstate(divide='ignore', invalid='ignore'):
        ahead = np.where(rows > k[1, 2], k[1, 1] * camera_height / (rows - k[1, 2]), np.inf)
        side = np.abs(columns - k[0, 2]) / k[0, 0] * ahead
    expected = (ahead <= 30.0) & (side <= 3.0)
    assert np.array_equal(corridor, expected)
    # A camera pitched 5 deg down sees its horizon higher in the image: still below it.
    pitched = _rotation([1.0, 0.0, 0.0], math.radians(5.0)) @ DOWN
    tilted = road_corridor(k, width, height, pitched, camera_height)
    horizon = k[1, 2] - k[1, 1] * math.tan(math.radians(5.0))
    tilted_rows = np.nonzero(tilted)[0]
    assert (tilted_rows > horizon).all() and tilted_rows.min() < k[1, 2]


def _exact_road_steps(seed):
    """Return ``[(relative step error, RoadStep)]`` of every pair of drive ``seed``.

    The exact rotation and direction, the level mounting's normal turned along the travel,
    the road corridor and the full bracket ``(0, 5 m)`` (the tracker's first search).
    """
    sequence, frames = scenes.drive(seed)
    k, height = scenes.k_matrix(sequence), sequence.mounting.camera_height_m
    corridor = road_corridor(k, scenes.WIDTH, scenes.HEIGHT, DOWN, height)
    out = []
    for index in range(1, len(frames)):
        truth = scenes.camera_T_previous(sequence, index)
        step = float(np.linalg.norm(truth[:3, 3]))
        direction = truth[:3, 3] / step
        normal = normal_along_travel(DOWN, truth[:3, :3], direction,
                                     math.radians(MAX_NORMAL_CORRECTION_DEG))
        found = road_step(grey_image(frames[index - 1].image), grey_image(frames[index].image),
                          corridor, k, truth[:3, :3], direction, normal, height, (0.0, 5.0))
        out.append((found.length_m / step - 1.0, found))
    return out


def test_road_step_with_the_exact_motion_on_the_drive():
    """Within 2 % in every pair (measured -1.5 to -0.1 %: the road curves by a centimetre)."""
    for error, found in _exact_road_steps(scenes.DRIVE_SEED):
        assert found.valid and found.reason == '', found
        assert abs(error) <= MAX_STEP_ERROR, error
        assert found.cost < 0.1 * found.cost_at_zero and found.pixels > 1000


def test_road_step_on_a_flat_road_searches_the_whole_bracket():
    """A road flat to the millimetre, 0.52 m per frame, searched on (0, 5 m): within 1 %."""
    for error, found in _exact_road_steps(scenes.FLAT_ROAD_SEED):
        assert found.valid, found
        assert abs(error) <= 0.01, error


def test_road_step_of_a_frame_repeated_is_not_valid():
    sequence, frames = scenes.drive()
    k, height = scenes.k_matrix(sequence), sequence.mounting.camera_height_m
    grey = grey_image(frames[1].image)
    corridor = road_corridor(k, scenes.WIDTH, scenes.HEIGHT, DOWN, height)
    found = road_step(grey, grey, corridor, k, np.eye(3), np.array([0.0, 0.0, -1.0]), DOWN,
                      height, (0.0, 5.0))
    assert not found.valid and math.isnan(found.length_m) and found.cost_at_zero == 0.0
    patch = np.zeros_like(corridor)
    patch[170:180, 300:340] = True  # 5 x 20 pixels on the lattice of 2
    little = road_step(grey, grey, patch, k, np.eye(3), np.array([0.0, 0.0, -1.0]), DOWN,
                       height, (0.0, 5.0))
    assert (little.valid, little.reason) == (False, 'too little road')
