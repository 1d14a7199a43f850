"""Baselines with known answers: zero motion and constant velocity exactly, ORB VO on a render."""

import math

import numpy as np
import pytest
import torch

from tcsfm_ros.core.geometry import se3
from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
from tcsfm_ros.evaluation.baselines import (constant_velocity, first_pair_motion,
                                            ground_plane_height, orb_vo, OrbVoSettings,
                                            zero_motion)


def _step(twist):
    return se3.exp(torch.tensor(twist, dtype=torch.float64)).numpy()


def _angle_deg(rotation):
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(rotation) - 1.0) / 2.0))))


def test_zero_motion_is_identity_every_frame():
    poses = zero_motion(5)
    assert poses.shape == (5, 4, 4)
    np.testing.assert_array_equal(poses, np.tile(np.eye(4), (5, 1, 1)))
    with pytest.raises(ValueError):
        zero_motion(0)


def test_constant_velocity_reproduces_a_constant_velocity_drive_exactly():
    step = _step([0.1, -0.02, 1.2, 0.001, 0.03, -0.002])
    truth = [np.eye(4)]
    for _ in range(9):
        truth.append(truth[-1] @ step)
    truth = np.stack(truth)
    motion = first_pair_motion(truth)
    np.testing.assert_allclose(motion, step, atol=1e-12)
    poses = constant_velocity(len(truth), motion)
    assert poses.shape == truth.shape
    np.testing.assert_array_equal(poses[0], np.eye(4))
    np.testing.assert_allclose(poses, truth, atol=1e-9)
    # Each consecutive pair repeats the one step.
    for i in range(1, len(poses)):
        np.testing.assert_allclose(np.linalg.inv(poses[i - 1]) @ poses[i], step, atol=1e-9)


def test_constant_velocity_and_first_pair_reject_bad_input():
    with pytest.raises(ValueError):
        constant_velocity(3, np.eye(3))
    with pytest.raises(ValueError):
        constant_velocity(0, np.eye(4))
    with pytest.raises(ValueError):
        first_pair_motion(np.eye(4)[None])


def test_first_pair_motion_is_previous_T_current():
    a = _step([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    b = a @ _step([0.0, 0.0, 0.5, 0.0, 0.05, 0.0])
    np.testing.assert_allclose(first_pair_motion(np.stack([a, b])),
                               _step([0.0, 0.0, 0.5, 0.0, 0.05, 0.0]), atol=1e-12)


def test_ground_plane_height_finds_the_road_among_outliers():
    rng = np.random.default_rng(3)
    road = np.stack([rng.uniform(-4, 4, 300), np.full(300, 1.65) + rng.normal(0, 0.01, 300),
                     rng.uniform(4, 20, 300)], axis=1)  # y down: the road is 1.65 m below
    clutter = np.stack([rng.uniform(-4, 4, 60), rng.uniform(0.2, 1.4, 60),
                        rng.uniform(4, 20, 60)], axis=1)
    above = np.stack([rng.uniform(-4, 4, 50), rng.uniform(-3, -0.5, 50),
                      rng.uniform(4, 20, 50)], axis=1)
    points = np.concatenate([road, clutter, above])
    height = ground_plane_height(points, np.array([0.0, -1.0, 0.0]), 10.0, 8,
                                 np.random.default_rng(0))
    assert height == pytest.approx(1.65, abs=0.02)
    # Fewer candidates than asked for: no estimate.
    assert ground_plane_height(road[:5], np.array([0.0, -1.0, 0.0]), 10.0, 8,
                               np.random.default_rng(0)) is None


@pytest.fixture(scope='module')
def rendered():
    torch.set_num_threads(2)
    sequence = SyntheticSequence(4, SyntheticConfig(frames=10, width=640, height=192))
    frames = [sequence.render(i) for i in range(len(sequence))]
    return sequence, frames


def test_orb_vo_recovers_motion_and_metric_scale_on_a_rendered_drive(rendered):
    sequence, frames = rendered
    result = orb_vo([f.image for f in frames], sequence.intrinsics)
    truth = np.stack([f.world_T_camera for f in frames])
    assert result.world_T_camera.shape == truth.shape
    np.testing.assert_array_equal(result.world_T_camera[0], np.eye(4))
    assert result.summary()['pairs'] == len(frames) - 1
    assert set(result.scale_sources) <= {'camera_height', 'camera_height_held'}
    ratios = []
    for i in range(1, len(frames)):
        true_step = np.linalg.inv(truth[i - 1]) @ truth[i]
        step = np.linalg.inv(result.world_T_camera[i - 1]) @ result.world_T_camera[i]
        # Rotation: within half a degree per frame (the truth turns < 0.01 degrees here).
        assert _angle_deg(true_step[:3, :3].T @ step[:3, :3]) < 0.5
        # Translation direction: forward, within 10 degrees.
        cosine = true_step[:3, 3] @ step[:3, 3] / (
            np.linalg.norm(true_step[:3, 3]) * np.linalg.norm(step[:3, 3]))
        assert math.degrees(math.acos(min(1.0, cosine))) < 10.0
        ratios.append(np.linalg.norm(step[:3, 3]) / np.linalg.norm(true_step[:3, 3]))
    # Metric scale from the camera height: every step within 20 %, the median within 10 %.
    assert all(0.8 < r < 1.2 for r in ratios), ratios
    assert abs(np.median(ratios) - 1.0) < 0.1, ratios
    # Total path length roughly metric.
    length = np.linalg.norm(np.diff(result.world_T_camera[:, :3, 3], axis=0), axis=1).sum()
    true_length = np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1).sum()
    assert length == pytest.approx(true_length, rel=0.15)


def test_orb_vo_standing_camera_gives_zero_motion(rendered):
    sequence, frames = rendered
    images = [frames[0].image] * 3
    result = orb_vo(images, sequence.intrinsics)
    assert result.scale_sources == ['standing', 'standing']
    np.testing.assert_array_equal(result.world_T_camera, np.tile(np.eye(4), (3, 1, 1)))


def test_orb_vo_textureless_images_fail_to_zero_motion(rendered):
    sequence, _ = rendered
    blank = np.full((sequence.intrinsics.height, sequence.intrinsics.width, 3), 128, np.uint8)
    result = orb_vo([blank, blank], sequence.intrinsics, OrbVoSettings())
    assert result.scale_sources == ['failed']
    np.testing.assert_array_equal(result.world_T_camera[1], np.eye(4))


def test_orb_vo_rejects_bad_images(rendered):
    sequence, _ = rendered
    with pytest.raises(ValueError):
        orb_vo([], sequence.intrinsics)
    with pytest.raises(ValueError):
        orb_vo([np.zeros((4, 4), np.float32)], sequence.intrinsics)
