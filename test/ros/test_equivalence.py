"""``tcsfm replay`` and the live ``vo_node`` give the same trajectory on the same bag.

One small synthetic bag (64x192, 20 frames) goes through :func:`tcsfm_ros.replay.replay` (no
DDS) and, over real DDS, through ``tcsfm play`` (the play module, in-process) into a ``vo_node``
in ``all`` queue mode with the same checkpoint, device and torch threads. The node must publish
the same frames (same stamps, in order) with poses within 1e-5 m and 1e-5 rad of the replay's.
With ``egomotion.window: centred`` (output one frame late) the same holds, the last frame
included: the node publishes it when it stops, as replay does at the end of the bag.
"""

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from live import (odometry_pose, play_into_node,  # noqa: E402,I100 (after the importorskip)
                  synthetic_bag_and_checkpoint)

from tcsfm_ros.core.config import ModelConfig  # noqa: E402
from tcsfm_ros.data.bags import BagReader  # noqa: E402
from tcsfm_ros.replay import replay  # noqa: E402

HEIGHT, WIDTH, FRAMES = 64, 192, 20
MODEL = ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=16,
                    egomotion_channels=(16, 16, 32, 32, 64, 64, 64))


@pytest.fixture(scope='module')
def inputs(tmp_path_factory):
    """Return a synthetic bag and a checkpoint (fixed random weights of the tiny model)."""
    folder = tmp_path_factory.mktemp('equivalence')
    bag, checkpoint = synthetic_bag_and_checkpoint(folder, FRAMES, WIDTH, HEIGHT, MODEL,
                                                   'fixed random weights for the equivalence test')
    return bag, checkpoint, folder


def _stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _live(bag, checkpoint, expected, timeout_s=120.0, parameters=None):
    """Play ``bag`` into a vo_node over DDS, then stop it; return the Odometry it published."""
    with BagReader(bag) as reader:
        topics = reader.topics()
    image_topic = [t for t, m in topics.items() if m == 'sensor_msgs/msg/Image'][0]
    info_topic = [t for t, m in topics.items() if m == 'sensor_msgs/msg/CameraInfo'][0]
    odometry, _ = play_into_node(bag, dict(parameters or {}, model_path=str(checkpoint)),
                                 image_topic, info_topic, FRAMES, expected,
                                 timeout_s=timeout_s)
    return odometry


def _same_trajectory(result, odometry):
    """Assert the node published the frames replay tracked, with the same poses."""
    tracked = result.tracked
    poses = np.stack([r.odom_T_base for r in tracked])
    assert np.linalg.norm(poses[-1, :3, 3]) > 1e-3, 'a trajectory that does not move'
    assert [_stamp_ns(m) for m in odometry] == [r.stamp_ns for r in tracked], \
        'the node published other frames than replay tracked'
    live = np.stack([odometry_pose(m) for m in odometry])
    assert np.abs(live[:, :3, 3] - poses[:, :3, 3]).max() < 1e-5
    rotation = np.einsum('nji,njk->nik', live[:, :3, :3], poses[:, :3, :3])
    angles = np.arccos(np.clip((np.trace(rotation, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert angles.max() < 1e-5
    assert all(m.header.frame_id == 'odom' and m.child_frame_id == 'base_link'
               for m in odometry)


@pytest.mark.slow
def test_replay_and_the_live_node_give_the_same_trajectory(inputs):
    bag, checkpoint, folder = inputs
    result = replay(bag, folder / 'replay', model=checkpoint, device='cpu', progress=False,
                    preview_every=0, video=False)
    assert len(result.frames) == FRAMES and len(result.tracked) == FRAMES, \
        [(r.index, r.reason) for r in result.gaps]
    _same_trajectory(result, _live(bag, checkpoint, expected=FRAMES))


@pytest.mark.slow
def test_with_a_centred_window_the_node_publishes_the_last_frame_as_replay(inputs):
    bag, checkpoint, folder = inputs
    centred = {'egomotion.window': 'centred'}
    result = replay(bag, folder / 'centred', model=checkpoint, device='cpu', progress=False,
                    preview_every=0, video=False, overrides=centred)
    assert len(result.tracked) == FRAMES, [(r.index, r.reason) for r in result.gaps]
    # While the bag plays the node can publish every frame but the last, which the window
    # holds back until the node stops.
    odometry = _live(bag, checkpoint, expected=FRAMES - 1, parameters=centred)
    assert len(odometry) == FRAMES
    assert _stamp_ns(odometry[-1]) == result.tracked[-1].stamp_ns
    _same_trajectory(result, odometry)
