"""The frozen held-out synthetic set: its hash, its route properties, turn counting, rendering."""

import math
from pathlib import Path

import numpy as np
import pytest

from tcsfm_ros.evaluation.heldout import (heading_turns, HeldoutSet, load_heldout,
                                          render_heldout, summarise)

# The hash recorded in models/MODEL_CARD.md. A change here means the held-out set (or the
# synthetic world it is rendered from) changed: every reported held-out figure is then stale.
FROZEN_HASH = '938664372da71567652b839e814e3b648e20ec6bc2ece946b728d36b66bedf97'


def test_the_held_out_set_is_frozen():
    heldout = load_heldout()
    assert heldout.config_hash() == FROZEN_HASH
    assert len(heldout.seeds) >= 3
    assert not set(heldout.seeds) & set(range(8)) and 100 not in heldout.seeds


@pytest.mark.parametrize('seed', load_heldout().seeds)
def test_every_route_is_long_turns_and_has_traffic(seed):
    summary = summarise(load_heldout().sequence(seed))
    assert summary.length_m >= 600.0
    assert len(summary.turns_deg) >= 4
    assert summary.moving_objects >= 1


def _drive(headings_deg):
    """Return poses ``[N,4,4]`` driving 1 m per frame with the given per-frame headings."""
    poses, position = [], np.zeros(3)
    for heading in np.radians(headings_deg):
        pose = np.eye(4)
        c, s = math.cos(heading), math.sin(heading)
        pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]  # yaw about camera y
        pose[:3, 3] = position
        poses.append(pose)
        position = position + pose[:3, 2]
    return np.stack(poses)


def test_turn_counting_known_answer():
    straight = [0.0] * 20
    left = list(np.linspace(0, 90, 31))  # 3 degrees per metre: radius 19 m
    gentle = list(90 + np.linspace(0, 10, 41)[1:])  # 0.25 deg/m: radius 229 m, not a turn
    back = list(100 - np.linspace(0, 45, 16)[1:])
    turns = heading_turns(_drive(straight + left + [90.0] * 10 + gentle + [100.0] * 5 + back))
    assert len(turns) == 2
    assert turns[0] == pytest.approx(90.0, abs=3.5)
    assert turns[1] == pytest.approx(45.0, abs=3.5)
    assert heading_turns(_drive(straight)) == []


def test_bad_files_name_the_key(tmp_path):
    path = tmp_path / 'h.yaml'
    path.write_text('seeds: [1]\nframes: 3\nwidth: 8\nheight: 8\n')
    with pytest.raises(ValueError, match='moving_objects'):
        load_heldout(path)
    path.write_text('seeds: one\nframes: 3\nwidth: 8\nheight: 8\nmoving_objects: 0\n')
    with pytest.raises(ValueError, match='seeds'):
        load_heldout(path)


def test_render_once_then_reuse(tmp_path):
    heldout = HeldoutSet((7,), 3, 48, 16, 1)
    folders = render_heldout(heldout, tmp_path)
    images = sorted((folders[7] / 'image_2').glob('*.png'))
    assert len(images) == 3 and len(list((folders[7] / 'depth_2').glob('*.png'))) == 3
    stamp = images[0].stat().st_mtime_ns
    render_heldout(heldout, tmp_path)
    assert images[0].stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match='not in the held-out set'):
        heldout.sequence(8)


# The widened world's held-out set (config/heldout_wide.yaml, issue 24), frozen before any
# training on the widened world; recorded in models/MODEL_CARD.md.
WIDE_FILE = Path(__file__).resolve().parents[2] / 'config' / 'heldout_wide.yaml'
WIDE_FROZEN_HASH = '2d81bceba66a5cc39dc691bb89656cf435969f4a3f456b86830229bbefd74ef8'


def test_the_wide_held_out_set_is_frozen_and_spans_the_new_ranges():
    heldout = load_heldout(WIDE_FILE)
    assert heldout.config_hash() == WIDE_FROZEN_HASH
    assert not set(heldout.seeds) & set(range(32)) and 100 not in heldout.seeds
    assert not set(heldout.seeds) & set(load_heldout().seeds)
    routes = {seed: heldout.sequence(seed) for seed in heldout.seeds}
    per_frame = {seed: summarise(seq).length_m / len(seq) for seed, seq in routes.items()}
    # A few routes at highway speed (KITTI 01 drives ~2.5 m per frame).
    assert sum(speed >= 2.5 for speed in per_frame.values()) >= 2
    assert max(seq.speed.max() for seq in routes.values()) >= 3.0
    # A slow, low robot camera.
    assert any(seq.mounting.camera_height_m <= 0.5 and per_frame[seed] < 0.2
               for seed, seq in routes.items())
    # A pitched wide lens.
    assert any(seq.mounting.pitch_rad <= math.radians(-10) and seq.intrinsics.fx
               <= 0.5 * seq.intrinsics.width / math.tan(math.radians(50))
               for seq in routes.values())
    # Every route is long enough for the devkit's 100 m segments.
    assert min(summarise(seq).length_m for seq in routes.values()) >= 110.0


def test_route_settings_are_checked_naming_the_route(tmp_path):
    path = tmp_path / 'h.yaml'
    base = 'seeds: [5]\nframes: 3\nwidth: 8\nheight: 8\nmoving_objects: 0\n'
    path.write_text(base + 'routes: {5: {pitch_deg: [5, -15]}}\n')
    with pytest.raises(ValueError, match=r'routes\.5: pitch_deg'):
        load_heldout(path)
    path.write_text(base + 'routes: {6: {pitch_deg: 1.0}}\n')
    with pytest.raises(ValueError, match='routes.6: not one of the seeds'):
        load_heldout(path)
    path.write_text(base + 'routes: {5: {lens: 1.0}}\n')
    with pytest.raises(ValueError, match='unknown world settings'):
        load_heldout(path)
    path.write_text(base + 'routes: {5: {camera_height_m: 0.4, town: {turn_deg: [5.0, 9.0]}}}\n')
    heldout = load_heldout(path)
    assert heldout.synthetic_config(5).camera_height_m == 0.4
    assert heldout.synthetic_config(5).town.turn_deg == (5.0, 9.0)
    assert heldout.synthetic_config().camera_height_m == 1.65


def test_a_rendered_route_is_tracked_with_its_own_mounting(tmp_path):
    from tcsfm_ros.core.config import Config
    from tcsfm_ros.core.geometry.se3 import rotation_from_rpy
    from tcsfm_ros.data.kitti import KittiOdometrySequence
    from tcsfm_ros.evaluation.protocol.inputs import mounting_overrides
    path = tmp_path / 'h.yaml'
    path.write_text('seeds: [5]\nframes: 3\nwidth: 48\nheight: 16\nmoving_objects: 0\n'
                    'routes: {5: {camera_height_m: 0.5, pitch_deg: -12.0, roll_deg: 2.0}}\n')
    heldout = load_heldout(path)
    render_heldout(heldout, tmp_path / 'out')
    overrides = mounting_overrides(KittiOdometrySequence(tmp_path / 'out', 5, camera=2))
    assert overrides['scale.camera_height_m'] == pytest.approx(0.5)
    assert overrides['camera.base_T_camera_xyz'] == pytest.approx([0.0, 0.0, 0.5])
    rotation = rotation_from_rpy(*overrides['camera.base_T_camera_rpy']).numpy()
    assert np.allclose(rotation, heldout.sequence(5).base_T_camera[:3, :3], atol=1e-6)
    camera = Config().with_overrides(overrides).camera
    assert camera.base_T_camera_rpy == pytest.approx(overrides['camera.base_T_camera_rpy'])
    # A level default route gives the level default mounting; KITTI folders give none.
    level = HeldoutSet((7,), 2, 48, 16, 0)
    render_heldout(level, tmp_path / 'level')
    overrides = mounting_overrides(KittiOdometrySequence(tmp_path / 'level', 7, camera=2))
    assert overrides['camera.base_T_camera_rpy'] == pytest.approx(
        list(Config().camera.base_T_camera_rpy), abs=1e-12)
    assert overrides['scale.camera_height_m'] == Config().scale.camera_height_m
    assert mounting_overrides(object()) == {}
