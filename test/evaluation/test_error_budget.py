"""The error budget: re-chaining an estimate with one part of its motion exact."""

import numpy as np
import pytest

from tcsfm_ros.evaluation.trajectory import MOTION_PARTS, substitute_motion


def _yaw(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _chain(yaws, steps):
    """Poses from per-step yaw (rad) and per-step translation ``[N-1,3]`` (camera frame)."""
    poses = [np.eye(4)]
    for yaw, t in zip(yaws, steps):
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = _yaw(yaw), t
        poses.append(poses[-1] @ step)
    return np.stack(poses)


@pytest.fixture
def drive():
    rng = np.random.default_rng(0)
    yaws = np.concatenate([np.zeros(20), np.full(30, np.deg2rad(3.0)), np.zeros(20)])
    steps = np.column_stack([rng.normal(0, 0.02, 70), rng.normal(0, 0.01, 70),
                             rng.uniform(0.8, 1.2, 70)])
    return yaws, steps


def _error(a, b):
    return float(np.abs(a - b).max())


def test_each_part_removes_exactly_its_own_error(drive):
    yaws, steps = drive
    gt = _chain(yaws, steps)
    under_rotated = _chain(0.9 * yaws, steps)
    rescaled = _chain(yaws, steps * np.linspace(0.7, 1.3, 70)[:, None])
    both = _chain(0.9 * yaws, steps * np.linspace(0.7, 1.3, 70)[:, None])
    assert _error(under_rotated, gt) > 1.0 and _error(rescaled, gt) > 1.0
    assert _error(substitute_motion(gt, under_rotated, 'rotation'), gt) < 1e-9
    assert _error(substitute_motion(gt, rescaled, 'step_length'), gt) < 1e-9
    assert _error(substitute_motion(gt, both, 'rotation+step_length'), gt) < 1e-9
    # The other part leaves the error in place.
    assert _error(substitute_motion(gt, under_rotated, 'step_length'), gt) > 1.0
    assert _error(substitute_motion(gt, rescaled, 'rotation'), gt) > 1.0
    assert _error(substitute_motion(gt, both, 'rotation'), gt) > 1.0


def test_a_wrong_direction_survives_every_substitution(drive):
    yaws, steps = drive
    gt = _chain(yaws, steps)
    sideways = steps.copy()
    sideways[:, 0] += 0.1  # every step 0.1 m to the right of the truth
    estimate = _chain(yaws, sideways)
    for part in MOTION_PARTS:
        assert _error(substitute_motion(gt, estimate, part), gt) > 1.0


def test_the_result_starts_at_the_estimates_first_pose_and_keeps_zero_steps(drive):
    yaws, steps = drive
    gt = _chain(yaws, steps)
    start = np.eye(4)
    start[:3, 3] = [5.0, 0.0, -2.0]
    standing = np.tile(start, (len(gt), 1, 1))
    out = substitute_motion(gt, standing, 'step_length')
    assert np.allclose(out, standing)
    out = substitute_motion(gt, standing, 'rotation')
    assert np.allclose(out[0], start) and np.allclose(out[:, :3, 3], start[:3, 3])


def test_bad_input_is_refused(drive):
    yaws, steps = drive
    gt = _chain(yaws, steps)
    with pytest.raises(ValueError, match='part must be one of'):
        substitute_motion(gt, gt, 'yaw')
    with pytest.raises(ValueError, match='GT poses vs'):
        substitute_motion(gt, gt[:-1], 'rotation')
