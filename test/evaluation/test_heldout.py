"""The frozen held-out synthetic set: its hash, its route properties, turn counting, rendering."""

import math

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
