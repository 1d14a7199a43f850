"""The widened synthetic world (issue 24): per-sequence speed, frame rate, mounting and lens."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tcsfm_ros.core.config import ConfigError
from tcsfm_ros.core.geometry.camera import backproject
from tcsfm_ros.data.raycast import cast
from tcsfm_ros.data.synthetic import (read_calib, SyntheticConfig, SyntheticSequence,
                                      write_kitti_odometry)
from tcsfm_ros.data.synthetic.kitti import read_base_T_camera
from tcsfm_ros.data.synthetic.mounting import LEVEL_BASE_R_CAMERA
from tcsfm_ros.training.config import DataSettings

WIDE = {'speed_factor': (0.15, 1.5), 'frame_rate_hz': (2.5, 10.0),
        'camera_height_m': (0.3, 2.5), 'pitch_deg': (-15.0, 5.0), 'roll_deg': (-3.0, 3.0),
        'hfov_deg': (50.0, 110.0)}


#: The default world as commit 155052f (before the ranges existed) rendered it: the plans
#: and some frames of two sequences (test/data/golden/README.md says how it was made).
GOLDEN = Path(__file__).resolve().parent / 'golden' / 'synthetic_defaults_155052f.npz'
GOLDEN_SEQUENCES = {
    'a': (0, SyntheticConfig(frames=40, width=64, height=24, moving_objects=2), [0, 20, 39]),
    'b': (901, SyntheticConfig(frames=40, width=96, height=32, moving_objects=3,
                               tall_vehicle_share=0.5), [0, 39])}


def test_defaults_reproduce_the_old_frames():
    # Bit for bit on one CPU (checked against 155052f itself); across CPUs the ray casts round
    # differently (AVX2 against AVX-512 kernels), so the frames get a float tolerance and the
    # 8-bit images one grey level on a few pixels. A changed default (height, speed, town)
    # moves whole objects: far outside these bounds.
    golden = np.load(GOLDEN)
    for tag, (seed, config, frames) in GOLDEN_SEQUENCES.items():
        sequence = SyntheticSequence(seed, config)
        for name in ('world_T_camera', 'stamps', 'speed', 'stopping', 'town_T_camera'):
            np.testing.assert_allclose(np.asarray(getattr(sequence, name), dtype=float),
                                       golden[f'{tag}_{name}'].astype(float), rtol=1e-9,
                                       atol=1e-9, err_msg=f'{tag} {name}')
        k = sequence.intrinsics
        assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == tuple(golden[f'{tag}_k'])
        for index in frames:
            frame = sequence.render(index)
            image = frame.image.astype(int) - golden[f'{tag}_{index}_image'].astype(int)
            assert abs(image).max() <= 1 and (image != 0).mean() <= 0.01, (tag, index)
            depth, old = frame.depth, golden[f'{tag}_{index}_depth']
            assert np.array_equal(np.isfinite(depth), np.isfinite(old)), (tag, index)
            np.testing.assert_allclose(depth[np.isfinite(old)], old[np.isfinite(old)],
                                       rtol=1e-5, err_msg=f'{tag} {index} depth')
            for mask in ('moving', 'sky'):
                differ = (np.asarray(getattr(frame, mask)) != golden[f'{tag}_{index}_{mask}'])
                assert differ.mean() <= 0.005, (tag, index, mask)


def test_ranges_are_drawn_per_seed_within_bounds_and_leave_the_town_alone():
    config = SyntheticConfig(frames=30, width=48, height=16, **WIDE)
    drawn = [SyntheticSequence(seed, config).mounting for seed in range(6)]
    heights = [m.camera_height_m for m in drawn]
    assert all(0.3 <= h <= 2.5 for h in heights) and len(set(heights)) == 6
    assert all(math.radians(-15) <= m.pitch_rad <= math.radians(5) for m in drawn)
    assert all(abs(m.roll_rad) <= math.radians(3) for m in drawn)
    assert all(2.5 <= m.rate_hz <= 10.0 for m in drawn)
    for m in drawn:  # the lens: fx from the field of view, principal point centred
        hfov = 2 * math.degrees(math.atan(0.5 * m.intrinsics.width / m.intrinsics.fx))
        assert 50.0 <= hfov <= 110.0 and m.intrinsics.fy == m.intrinsics.fx
        assert (m.intrinsics.cx, m.intrinsics.cy) == (23.5, 7.5)
    again = SyntheticSequence(3, config).mounting  # the seed decides
    assert np.array_equal(again.base_T_camera, drawn[3].base_T_camera)
    assert (again.rate_hz, again.speed_m_per_frame) == (drawn[3].rate_hz,
                                                        drawn[3].speed_m_per_frame)
    # Mounting and lens ranges alone change neither the town nor the drive.
    mounted = SyntheticSequence(2, SyntheticConfig(
        frames=30, width=48, height=16, camera_height_m=(0.3, 2.5), pitch_deg=(-15.0, 5.0),
        roll_deg=(-3.0, 3.0), hfov_deg=(50.0, 110.0)))
    plain = SyntheticSequence(2, SyntheticConfig(frames=30, width=48, height=16))
    assert np.array_equal(mounted.town.triangles, plain.town.triangles)
    assert np.array_equal(mounted.arc_length, plain.arc_length)


def test_poses_are_the_road_pose_times_the_mounting():
    config = SyntheticConfig(frames=40, width=48, height=16, camera_height_m=0.4,
                             pitch_deg=-12.0, roll_deg=2.5, hfov_deg=100.0)
    mounted, level = SyntheticSequence(5, config), SyntheticSequence(5, SyntheticConfig(
        frames=40, width=48, height=16))
    base_T_camera = mounted.base_T_camera
    assert np.allclose(base_T_camera[:3, :3].T @ base_T_camera[:3, :3], np.eye(3), atol=1e-15)
    assert base_T_camera[:3, 3].tolist() == [0.0, 0.0, 0.4]
    forward, right = base_T_camera[:3, 2], base_T_camera[:3, 0]
    assert math.degrees(math.asin(forward[2])) == pytest.approx(-12.0, abs=1e-12)  # down
    assert forward[1] == pytest.approx(0.0, abs=1e-15)  # no yaw
    # Roll 2.5 degrees about the optical axis (right-handed about z): x turns towards y down.
    assert math.degrees(math.asin(-right[2] / math.cos(math.radians(12)))) == \
        pytest.approx(2.5, abs=1e-9)
    assert np.array_equal(level.base_T_camera[:3, :3], LEVEL_BASE_R_CAMERA)
    town_T_base = level.town_T_camera @ np.linalg.inv(level.base_T_camera)
    assert np.allclose(mounted.town_T_camera, town_T_base @ base_T_camera, atol=1e-9)
    relative = np.linalg.inv(mounted.world_T_camera[10]) @ mounted.world_T_camera[30]
    expected = np.linalg.inv(mounted.town_T_camera[10]) @ mounted.town_T_camera[30]
    assert np.allclose(relative, expected, atol=1e-9)
    assert np.array_equal(mounted.world_T_camera[0], np.eye(4))


@pytest.mark.parametrize('mounting', [
    {'camera_height_m': 0.3, 'pitch_deg': -15.0, 'roll_deg': 3.0, 'hfov_deg': 110.0},
    {'camera_height_m': 2.5, 'pitch_deg': 5.0, 'roll_deg': -3.0, 'hfov_deg': 50.0}])
def test_depth_is_exact_against_the_ray_caster_and_the_road(mounting):
    config = SyntheticConfig(frames=30, width=64, height=24, moving_objects=2, **mounting)
    sequence = SyntheticSequence(7, config)
    index = 20
    frame = sequence.render(index)
    town_T_camera = sequence.town_T_camera[index]
    rotation, origin = town_T_camera[:3, :3], town_T_camera[:3, 3]
    town, moving = sequence.town, sequence.moving_mesh(index)
    triangles = np.concatenate([town.triangles, moving[0]])
    hits = cast(torch.from_numpy((triangles - origin) @ rotation), sequence.intrinsics,
                near=0.05, far=config.depth_cap_m)  # every triangle, float64, no culling
    exact = torch.where(hits.triangle >= 0, hits.depth, config.depth_cap_m).reshape(24, 64)
    # The render casts in float32: equal up to its rounding (largest at grazing angles).
    relative = np.abs(frame.depth - exact.numpy()) / exact.numpy()
    assert np.median(relative) < 1e-6 and relative.max() < 5e-4
    assert (relative > 1e-4).sum() <= 2
    # The bottom rows' centre sees the carriageway: its points lie on the road mesh.
    k = sequence.intrinsics.matrix(torch.float64)[None]
    points = backproject(torch.from_numpy(frame.depth).double()[None, None], k)
    points = points[0].reshape(3, 24, 64)
    rows, columns = slice(20, 24), slice(28, 36)
    seen = ~frame.sky[rows, columns].reshape(-1)  # a camera pitched up sees sky there too
    assert seen.sum() >= 16
    local = points[:, rows, columns].reshape(3, -1).numpy()[:, seen]
    in_town = rotation @ local + origin[:, None]
    s = float(sequence.arc_length[index])
    lateral = town.road.nearest_distance(in_town[0], in_town[1], s)
    in_town = in_town[:, lateral < town.road_half_width_m - 1.0]  # on the carriageway
    assert in_town.shape[1] >= 8
    ahead = np.hypot(in_town[0] - origin[0], in_town[1] - origin[1])  # ~ arc length ahead
    road = np.array([town.road_height(x, y, s + d) for (x, y), d in zip(in_town[:2].T, ahead)])
    assert np.abs(in_town[2] - road).max() < 2e-4
    below = town.road_height(origin[0], origin[1], s)
    base_up = town_T_camera[:3, :3] @ np.linalg.inv(sequence.base_T_camera[:3, :3])[:, 2]
    assert base_up[2] > 0.99
    assert (origin[2] - below) * base_up[2] == pytest.approx(mounting['camera_height_m'],
                                                             abs=0.01)


def test_frame_rate_and_speed_factor_set_the_metres_per_frame():
    highway = SyntheticSequence(4, SyntheticConfig(frames=150, width=48, height=16,
                                                   frame_rate_hz=3.0))
    assert np.allclose(np.diff(highway.stamps), 1 / 3.0)
    cruising = highway.speed[~highway.stopping]
    assert cruising.max() >= 3.0  # highway speeds per frame
    assert cruising.max() <= 1.5 * 10 / 3.0 * 0.97 + 1e-9
    robot = SyntheticSequence(4, SyntheticConfig(frames=150, width=48, height=16,
                                                 speed_factor=0.17))
    cruising = robot.speed[~robot.stopping]
    assert 0.05 <= cruising.min() and cruising.max() <= 1.5 * 0.17
    assert np.allclose(np.diff(robot.stamps), 0.1)
    assert robot.mounting.moving_speed_factor == 1.0
    assert highway.mounting.moving_speed_factor == pytest.approx(10 / 3.0)


def test_bad_ranges_are_refused_naming_the_key():
    for name, value in (('camera_height_m', (2.5, 0.3)), ('pitch_deg', (-90.0, 0.0)),
                        ('hfov_deg', 'wide'), ('frame_rate_hz', (1.0, 2.0, 3.0)),
                        ('speed_factor', 0.0), ('roll_deg', float('nan')),
                        ('camera_height_m', None)):
        with pytest.raises(ValueError, match=name):
            SyntheticConfig(**{name: value})
    with pytest.raises(ConfigError, match=r'data\.roll_deg'):
        DataSettings(source='synthetic', train_sequences=[0], val_sequences=[],
                     roll_deg=[5, 30])
    settings = DataSettings(source='synthetic', train_sequences=[0], val_sequences=[],
                            hfov_deg=[50, 110], frame_rate_hz=5)
    assert settings.hfov_deg == (50.0, 110.0) and settings.frame_rate_hz == 5


def test_the_kitti_layout_holds_the_mounting_and_the_lens(tmp_path):
    sequence = SyntheticSequence(1, SyntheticConfig(frames=2, width=48, height=16,
                                                    camera_height_m=0.5, pitch_deg=-8.0,
                                                    hfov_deg=90.0))
    folder = write_kitti_odometry(sequence, tmp_path, seq_id=3, depth=False)
    assert np.allclose(read_base_T_camera(folder), sequence.base_T_camera, atol=1e-6)
    p0 = read_calib(folder / 'calib.txt')['P0']
    assert p0[0, 0] == pytest.approx(24.0, rel=1e-6) and p0[0, 2] == pytest.approx(23.5)
    assert read_base_T_camera(tmp_path) is None
