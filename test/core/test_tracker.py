"""The streaming tracker with oracle networks: exact depth and motion in, exact trajectory out."""

import math
from pathlib import Path
import sys

import numpy as np
import pytest
import torch

from tcsfm_ros.core.checkpoint import build_networks
from tcsfm_ros.core.config import (Config, EgomotionConfig, InputConfig, ModelConfig,
                                   Parameterisation, PFTConfig, ScaleConfig)
from tcsfm_ros.core.tracker import Tracker, TrackerError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle import (HEIGHT, INTRINSICS, MAX_DEPTH, MIN_DEPTH, oracle_networks,  # noqa: E402,I100
                    render_sequence, WIDTH)


def _tracker(parameterisation, scale_mode, images, depths, poses, window='causal', **config):
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, min_depth=MIN_DEPTH,
                        max_depth=MAX_DEPTH, parameterisation=parameterisation)
    cfg = Config(model=model, egomotion=EgomotionConfig(iterations=4, window=window),
                 scale=ScaleConfig(mode=scale_mode), **config)
    return Tracker(cfg, oracle_networks(images, depths, poses, parameterisation), 'cpu')


@pytest.fixture(scope='module')
def sequence():
    return render_sequence()


@pytest.mark.parametrize('parameterisation', list(Parameterisation))
def test_oracle_reproduces_the_trajectory(sequence, parameterisation):
    images, depths, poses = sequence
    tracker = _tracker(parameterisation, 'network', images, depths, poses)
    estimates = [tracker.track(1_000_000 * (i + 1), image, INTRINSICS)
                 for i, image in enumerate(images)]
    base_T_camera = tracker.base_T_camera
    for estimate, world_T_camera in zip(estimates, poses):
        # odom is the base frame at the first frame: odom_T_camera = base_T_camera @ cam0_T_cam.
        expected = base_T_camera @ world_T_camera.numpy()
        assert np.abs(estimate.odom_T_camera[:3, 3] - expected[:3, 3]).max() < 1e-4
        assert np.abs(estimate.odom_T_camera[:3, :3] - expected[:3, :3]).max() < 1e-5
        assert estimate.scale == 1.0 and estimate.scale_source == 'network'
    # Driving forward along the optical axis moves base_link along +x (REP-103 / REP-105).
    final = estimates[-1].odom_T_base
    assert final[0, 3] > 6.5 and abs(final[2, 3]) < 1e-3
    # Turning left (negative rotation about the optical y axis, which points down) is +yaw.
    assert math.atan2(final[1, 0], final[0, 0]) > 0.1
    assert estimates[1].quality < 0.1
    assert math.isnan(estimates[0].quality)


def test_camera_height_scale_is_recovered(sequence):
    images, depths, poses = sequence
    # Depth the oracle reports in a unit of 2 m: the true scale is 2 m per unit.
    half = [d / 2 for d in depths]
    half_poses = []
    for pose in poses:
        scaled = pose.clone()
        scaled[:3, 3] /= 2
        half_poses.append(scaled)
    tracker = _tracker(Parameterisation.SE3_EXP, 'camera_height', images, half, half_poses)
    estimates = [tracker.track(i + 1, image, INTRINSICS) for i, image in enumerate(images)]
    for estimate in estimates:
        assert estimate.scale_source == 'camera_height'
        assert abs(estimate.scale / 2.0 - 1.0) < 0.02
    travelled = np.linalg.norm(estimates[-1].odom_T_base[:3, 3])
    assert abs(travelled - np.linalg.norm(poses[-1][:3, 3].numpy())) < 0.02 * travelled


def test_input_errors_and_stride(sequence):
    images, depths, poses = sequence
    tracker = _tracker(Parameterisation.SE3_EXP, 'network', images, depths, poses,
                       input=InputConfig(stride=2))
    assert tracker.track(1, images[0], INTRINSICS) is not None
    assert tracker.track(2, images[1], INTRINSICS) is None
    with pytest.raises(TrackerError, match='does not increase'):
        tracker.track(1, images[2], INTRINSICS)
    assert tracker.track(3, images[2], INTRINSICS) is not None  # the bad call was not counted
    fresh = _tracker(Parameterisation.SE3_EXP, 'network', images, depths, poses)
    with pytest.raises(TrackerError, match='intrinsics are for'):
        fresh.track(10, images[2], INTRINSICS.scaled(96, 32))
    with pytest.raises(TrackerError, match='uint8'):
        fresh.track(10, images[2].astype(np.float32), INTRINSICS)
    with pytest.raises(TrackerError, match='HxW'):
        fresh.track(10, np.zeros((0, 5, 3), np.uint8), INTRINSICS)


def test_tracker_runs_pft_per_frame_with_real_networks(sequence):
    images, _, _ = sequence
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=16,
                        egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
    cfg = Config(model=model, pft=PFTConfig(mode='per_frame', epochs=2, average_last=1))
    torch.manual_seed(0)
    tracker = Tracker(cfg, build_networks(model), 'cpu')
    first = tracker.track(1, images[0], INTRINSICS)
    second = tracker.track(2, images[1], INTRINSICS)
    assert 'pft' not in first.timings_ms and second.timings_ms['pft'] > 0
    assert second.depth.shape == (HEIGHT, WIDTH) and np.isfinite(second.depth).all()
    assert np.isfinite(second.odom_T_base).all() and np.isfinite(second.quality)


def test_centred_window_gives_the_same_trajectory_one_frame_late(sequence):
    images, depths, poses = sequence
    causal = _tracker(Parameterisation.SE3_EXP, 'network', images, depths, poses)
    centred = _tracker(Parameterisation.SE3_EXP, 'network', images, depths, poses,
                       window='centred')
    expected = [causal.track(i + 1, image, INTRINSICS) for i, image in enumerate(images)]
    late = [centred.track(i + 1, image, INTRINSICS) for i, image in enumerate(images)]
    assert late[0] is None
    late = late[1:] + [centred.finish()]
    assert centred.finish() is None
    for a, b in zip(expected, late):
        assert a.stamp_ns == b.stamp_ns
        assert np.abs(a.odom_T_base - b.odom_T_base).max() < 1e-9


def test_centred_pft_window_has_both_neighbours(sequence, monkeypatch):
    images, _, _ = sequence
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=16,
                        egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
    cfg = Config(model=model, egomotion=EgomotionConfig(iterations=1, window='centred'),
                 pft=PFTConfig(mode='per_frame', epochs=1, average_last=1))
    tracker = Tracker(cfg, build_networks(model), 'cpu')
    windows = []
    original = tracker._fine_tuner.refine
    monkeypatch.setattr(tracker._fine_tuner, 'refine',
                        lambda target, sources, k: windows.append(len(sources))
                        or original(target, sources, k))
    for index in range(3):
        tracker.track(index + 1, images[index], INTRINSICS)
    tracker.finish()
    # frame 0: next only; frame 1: previous and next; frame 2 (finished): previous only.
    assert windows == [1, 2, 1]
