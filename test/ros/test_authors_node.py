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
import time
import uuid

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))

rclpy = pytest.importorskip('rclpy')

from nav_msgs.msg import Odometry  # noqa: E402,I100 (after the importorskip)
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from reference import load_json, shared_dir  # noqa: E402,I100
from rosbags.highlevel import AnyReader  # noqa: E402

from tcsfm_ros.data.bags.writer import BagWriter  # noqa: E402
from tcsfm_ros.evaluation.reference_weights import write_authors_checkpoint  # noqa: E402
from tcsfm_ros.replay import replay  # noqa: E402
from tcsfm_ros.ros.play import play  # noqa: E402
from tcsfm_ros.ros.spinning import Spinner  # noqa: E402
from tcsfm_ros.ros.vo_node import VoNode  # noqa: E402

FRAMES = 5
IMAGE = '/kitti/camera_gray_left/image_raw'
INFO = '/kitti/camera_gray_left/camera_info'
SETTINGS = {'scale.mode': 'network', 'inference.dtype': 'float64'}
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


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


def _pose(msg):
    from tcsfm_ros.core.geometry.rotations import quaternion_to_matrix
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    pose = np.eye(4)
    pose[:3, :3] = quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    pose[:3, 3] = [p.x, p.y, p.z]
    return pose


def _live(bag, checkpoint, timeout_s=300.0):
    """Play ``bag`` into a vo_node; return (Odometry messages, the node's parameter values)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    namespace = '/authors' + uuid.uuid4().hex[:8]
    overrides = [Parameter('model_path', value=str(checkpoint)),
                 Parameter('model_preset', value='authors_kitti'),
                 Parameter('queue.mode', value='all'), Parameter('device', value='cpu')]
    overrides += [Parameter(name, value=value) for name, value in SETTINGS.items()]
    node = VoNode(context=context, namespace=namespace,
                  cli_args=['--ros-args', '-r', f'image:={IMAGE}', '-r', f'camera_info:={INFO}'],
                  parameter_overrides=overrides)
    parameters = {name: node.get_parameter(name).value for name in (
        'input.resize', 'input.jpeg_quality', 'egomotion.average', 'scale.ground_normals',
        'scale.mode', 'inference.dtype')}
    listener = rclpy.create_node('listener', context=context, namespace=namespace)
    odometry = []
    listener.create_subscription(Odometry, 'odom', odometry.append, RELIABLE)
    spinner = Spinner(context, [node, listener]).start()
    try:
        deadline = time.monotonic() + 10
        while listener.count_publishers(f'{namespace}/odom') == 0 and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        stats = play(bag, rate=2.0, wait_for_subscribers_s=10.0, delay_s=0.3,
                     topics=[IMAGE, INFO], log=lambda *_: None)
        assert stats.published[IMAGE] == FRAMES
        deadline = time.monotonic() + timeout_s
        while len(odometry) < FRAMES and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
    finally:
        spinner.stop()
        node.destroy_node()
        listener.destroy_node()
        rclpy.try_shutdown(context=context)
    return odometry, parameters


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

    odometry, parameters = _live(bag, checkpoint)
    assert parameters == {'input.resize': 'lanczos', 'input.jpeg_quality': 75,
                          'egomotion.average': 'vector', 'scale.ground_normals': 'dnet',
                          'scale.mode': 'network', 'inference.dtype': 'float64'}
    assert len(odometry) == FRAMES
    live = np.stack([_pose(m) for m in odometry])
    assert np.abs(live[:, :3, 3] - poses[:, :3, 3]).max() < 1e-5
    frobenius = np.linalg.norm(live[:, :3, :3] - poses[:, :3, :3], axis=(1, 2))
    assert (2 * np.arcsin(np.clip(frobenius / np.sqrt(8), 0, 1))).max() < 1e-5  # rad
