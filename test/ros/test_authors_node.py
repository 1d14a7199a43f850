"""The authors' checkpoint through ``vo_node`` over DDS gives what ``tcsfm replay`` gives.

The fill-B ``best_model.pt`` (the conformance references' weights, in the authors' format) is
loaded by the node with ``model_preset:=authors_kitti``, and the first frames of the shared
KITTI 06 bag are played into it over real DDS, with the settings of the conformance command
(``scale.mode=network inference.dtype=float64``). The node's poses must equal the replay's of
the same frames to 1e-5 m (``test/core/test_authors_pipeline.py`` checks the replay against the
authors' own pipeline), and its parameters must show the preset's values.
"""

from pathlib import Path
import sys

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))

rclpy = pytest.importorskip('rclpy')

from live import odometry_pose, play_into_node  # noqa: E402,I100 (after the importorskip)
from reference import load_json, shared_dir  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402

from tcsfm_ros.data.bags.writer import BagWriter  # noqa: E402
from tcsfm_ros.evaluation.reference_weights import write_authors_checkpoint  # noqa: E402
from tcsfm_ros.replay import replay  # noqa: E402

FRAMES = 5
IMAGE = '/kitti/camera_gray_left/image_raw'
INFO = '/kitti/camera_gray_left/camera_info'
SETTINGS = {'scale.mode': 'network', 'inference.dtype': 'float64'}


@pytest.fixture(scope='module')
def inputs(tmp_path_factory):
    """Return (the first FRAMES frames of the KITTI 06 bag as a bag, the fill-B checkpoint)."""
    folder = tmp_path_factory.mktemp('authors_node')
    checkpoint = write_authors_checkpoint(load_json('tcsfm_checkpoint_layout.json'),
                                          folder / 'best_model.pt')
    bag = folder / 'kitti06_first'
    with AnyReader([shared_dir() / 'data' / 'bags' / 'kitti06_0-50']) as reader, \
            BagWriter(bag, clock=False) as writer:
        connections = [c for c in reader.connections if c.topic in (IMAGE, INFO)]
        images = 0
        for connection, stamp, data in reader.messages(connections=connections):
            if connection.topic == IMAGE:
                if images == FRAMES:
                    break
                images += 1
            writer.write_serialized(connection.topic, connection.msgtype, data, stamp)
    return bag, checkpoint, folder


@pytest.mark.slow
def test_authors_checkpoint_through_the_node_equals_replay(inputs):
    bag, checkpoint, folder = inputs
    result = replay(bag, folder / 'replay', model=checkpoint, preset='authors_kitti',
                    overrides=SETTINGS, device='cpu', progress=False, preview_every=0,
                    video=False, log=lambda line: None)
    tracked = result.tracked
    assert len(tracked) == FRAMES, [(r.index, r.reason) for r in result.gaps]
    poses = np.stack([r.odom_T_base for r in tracked])
    assert np.linalg.norm(poses[-1, :3, 3]) > 1e-3, 'a trajectory that does not move'

    odometry, parameters = play_into_node(
        bag, dict({'model_path': str(checkpoint), 'model_preset': 'authors_kitti'}, **SETTINGS),
        IMAGE, INFO, FRAMES, FRAMES, rate=2.0, timeout_s=300.0, read_back=(
            'input.resize', 'input.jpeg_quality', 'egomotion.average', 'scale.ground_normals',
            'scale.mode', 'inference.dtype'))
    assert parameters == {'input.resize': 'lanczos', 'input.jpeg_quality': 75,
                          'egomotion.average': 'vector', 'scale.ground_normals': 'dnet',
                          'scale.mode': 'network', 'inference.dtype': 'float64'}
    assert len(odometry) == FRAMES
    live = np.stack([odometry_pose(m) for m in odometry])
    assert np.abs(live[:, :3, 3] - poses[:, :3, 3]).max() < 1e-5
    frobenius = np.linalg.norm(live[:, :3, :3] - poses[:, :3, :3], axis=(1, 2))
    assert (2 * np.arcsin(np.clip(frobenius / np.sqrt(8), 0, 1))).max() < 1e-5  # rad
