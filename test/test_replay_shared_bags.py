"""``tcsfm replay`` on the shared real bags and on a bag made by ``tcsfm convert``.

* ``nav2_turtlebot.mcap`` (bare MCAP) and ``tf_example`` (sqlite3) hold no images: replay must
  stop at once, naming the bag and listing its topics, with exit status 2.
* KITTI 06 converted from ``kitti_odometry/`` by ``tcsfm convert kitti-odometry`` is the same
  frames as the shared ``kitti06_0-50`` bag: replaying both with one model gives the same
  trajectory, and ground truth from the converted bag's topic or from ``poses/06.txt`` gives
  the same metrics over KITTI's 59.9 m.
"""

import json
from pathlib import Path
import sys

import numpy as np
import pytest

from tcsfm_ros.cli.main import main
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import Config, ModelConfig
from tcsfm_ros.evaluation.trajectory import read_kitti

sys.path.insert(0, str(Path(__file__).resolve().parent / 'core'))
from reference import shared_dir  # noqa: E402,I100

BAGS = shared_dir() / 'data' / 'bags'
KITTI = shared_dir() / 'data' / 'kitti_odometry'
TINY = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                   egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
FAST = ['--set', 'egomotion.iterations=1', '--device', 'cpu', '--quiet', '--no-video',
        '--preview-every', '0']


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory):
    import torch
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp('model') / 'tiny.pt'
    save_checkpoint(path, Config(model=TINY), *build_networks(TINY))
    return path


@pytest.mark.parametrize('name,topics', [('nav2_turtlebot.mcap', ['/odom', '/amcl_pose']),
                                         ('tf_example', ['/tf', '/tf_static'])])
def test_bags_without_images_are_refused_naming_their_topics(name, topics, checkpoint, tmp_path,
                                                             capsys):
    out = tmp_path / 'out'
    assert main(['replay', str(BAGS / name), '--out', str(out), '--model', str(checkpoint),
                 *FAST]) == 2
    error = capsys.readouterr().err
    assert name in error and 'no Image or CompressedImage topic' in error
    assert all(topic in error for topic in topics)
    assert not (out / 'metrics.json').exists()


@pytest.mark.slow
def test_a_converted_kitti_bag_replays_like_the_shared_one(checkpoint, tmp_path, capsys):
    bag = tmp_path / 'kitti06'
    assert main(['convert', 'kitti-odometry', str(KITTI), '--sequence', '06', '--camera', '0',
                 '--out', str(bag)]) == 0
    runs = {  # each ground-truth source once (the shared bag's topic: test_replay.py)
        'converted': [str(bag), '--gt-topic', '/ground_truth/pose'],
        'shared': [str(BAGS / 'kitti06_0-50'), '--gt', str(KITTI / 'poses' / '06.txt')],
    }
    metrics = {}
    for name, arguments in runs.items():
        out = tmp_path / name
        assert main(['replay', arguments[0], '--out', str(out), '--model', str(checkpoint),
                     *arguments[1:], *FAST]) == 0, capsys.readouterr().err
        metrics[name] = json.loads((out / 'metrics.json').read_text())
        assert metrics[name]['frames'] == 51 and metrics[name]['tracked'] == 51
        assert metrics[name]['ground_truth']['frames_evaluated'] == 51
        assert metrics[name]['ground_truth']['path_length_m'] == pytest.approx(59.9, abs=0.1)
    converted = read_kitti(tmp_path / 'converted' / 'odom_T_base.kitti.txt')
    shared = read_kitti(tmp_path / 'shared' / 'odom_T_base.kitti.txt')
    assert np.abs(converted - shared).max() < 1e-6
    assert np.abs(converted[-1, :3, 3]).max() > 1e-3, 'a trajectory that does not move'
    for alignment in ('raw', 'scale', 'sim3'):
        values = [metrics[name]['ate_m'][alignment] for name in runs]
        assert np.isfinite(values).all()
        assert values == pytest.approx([values[0]] * 2, rel=1e-5, abs=1e-6), alignment
