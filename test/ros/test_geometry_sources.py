"""vo_node reports where each frame's motion came from (issue 30): ``/diagnostics`` and Odometry.

The node's :class:`~tcsfm_ros.ros.diagnostics.SourceTally` is unit-tested first. Then a
synthetic bag rendered at a camera-like 640x192 is played over DDS into a ``vo_node`` started
with ``geometry.mode:=essential geometry.step:=road``: its ``/diagnostics`` must give the
last frame's sources and every frame's counted since start, as the replay of the same bag
(no DDS, the same pipeline) records them, the geometry among them; each Odometry covariance
must be the one the replay computes from the same frame's sources
(:func:`~tcsfm_ros.core.session.pose_covariance`), so the published uncertainty follows the
source. Waits are events set by the
subscriptions' callbacks, with timeouts.
"""

import json
import threading
from types import SimpleNamespace
import uuid

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402,I100 (after the importorskip)
from live import synthetic_bag_and_checkpoint  # noqa: E402,I100
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from tcsfm_ros.core.config import ModelConfig  # noqa: E402
from tcsfm_ros.core.session import LOST_QUALITY, pose_covariance  # noqa: E402
from tcsfm_ros.core.sources import COUNT_KEYS, sources_summary  # noqa: E402
from tcsfm_ros.replay import replay  # noqa: E402
from tcsfm_ros.ros.diagnostics import SourceTally  # noqa: E402
from tcsfm_ros.ros.play import play  # noqa: E402
from tcsfm_ros.ros.spinning import Spinner  # noqa: E402
from tcsfm_ros.ros.vo_node import VoNode  # noqa: E402

WIDTH, HEIGHT, FRAMES = 640, 192, 6
MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                    egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
IMAGE_TOPIC, INFO_TOPIC = '/camera/image_raw', '/camera/camera_info'
GEOMETRY = {'geometry.mode': 'essential', 'geometry.step': 'road', 'egomotion.iterations': 1}
SOURCE_KEYS = ('rotation_source', 'direction_source', 'step_source', 'geometry_fallback',
               'geometry_inliers', 'rotation_sources', 'direction_sources', 'step_sources',
               'geometry_fallbacks')


def _estimate(rotation, direction, step, fallback='', inliers=0, scale=1.65):
    return SimpleNamespace(rotation_source=rotation, direction_source=direction,
                           step_source=step, geometry_fallback=fallback,
                           geometry_inliers=inliers, scale=scale,
                           scale_source='camera_height')


def test_the_tally_reports_the_last_frame_and_counts_since_start():
    tally = SourceTally()
    before = tally.values()
    assert set(SOURCE_KEYS) | {'scale', 'scale_source'} == set(before)
    assert before['rotation_source'] == 'none yet' and before['scale_source'] == 'none yet'
    assert before['rotation_sources'] == '{}' and before['scale'] == 'nan'
    tally.add(_estimate('network', 'network', 'first_frame'))
    for _ in range(3):
        tally.add(_estimate('geometry', 'geometry', 'road', inliers=120))
    tally.add(_estimate('network', 'network', 'previous', 'few_inliers', inliers=12,
                        scale=1.5))
    values = tally.values()
    assert values['rotation_source'] == 'network' and values['step_source'] == 'previous'
    assert values['geometry_fallback'] == 'few_inliers' and values['geometry_inliers'] == '12'
    assert values['scale'] == '1.5000' and values['scale_source'] == 'camera_height'
    assert json.loads(values['rotation_sources']) == {'geometry': 3, 'network': 2}
    assert json.loads(values['step_sources']) == {'first_frame': 1, 'previous': 1, 'road': 3}
    assert json.loads(values['geometry_fallbacks']) == {'few_inliers': 1}
    tally.add(_estimate('geometry', 'geometry', 'road', inliers=200))
    assert tally.values()['geometry_fallback'] == 'none'  # the geometry was used


def test_tally_counts_from_two_threads_add_up():
    tally = SourceTally()
    start = threading.Barrier(4)

    def add():
        start.wait()
        for _ in range(500):
            tally.add(_estimate('geometry', 'geometry', 'road', inliers=100))

    def read():
        start.wait()
        for _ in range(500):
            json.loads(tally.values()['rotation_sources'])

    threads = [threading.Thread(target=add), threading.Thread(target=add),
               threading.Thread(target=read), threading.Thread(target=read)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert json.loads(tally.values()['rotation_sources']) == {'geometry': 1000}


@pytest.fixture(scope='module')
def inputs(tmp_path_factory):
    """Return a 640x192 synthetic bag and a checkpoint of the tiny model (fixed weights)."""
    folder = tmp_path_factory.mktemp('geometry_node')
    bag, checkpoint = synthetic_bag_and_checkpoint(
        folder, FRAMES, WIDTH, HEIGHT, MODEL, 'fixed random weights for the geometry node test')
    return bag, checkpoint, folder


class _Recorder:
    """Odometry and this node's diagnostics values, with events for what the test waits on."""

    def __init__(self, node_name):
        self.node_name = node_name
        self.odometry = []
        self.diagnostics = []
        self.matched = threading.Event()     # the listener matched the node's odom publisher
        self.all_odometry = threading.Event()
        self.all_diagnosed = threading.Event()  # a report counting every frame processed

    def on_matched(self, info):
        if info.current_count > 0:
            self.matched.set()

    def on_odometry(self, msg):
        self.odometry.append(msg)
        if len(self.odometry) >= FRAMES:
            self.all_odometry.set()

    def on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith(self.node_name + ':'):
                values = {kv.key: kv.value for kv in status.values}
                self.diagnostics.append(values)
                if values.get('processed') == str(FRAMES):
                    self.all_diagnosed.set()


def _live(bag, checkpoint):
    """Play ``bag`` into a vo_node with the geometry on; return the recorder."""
    context = rclpy.Context()
    rclpy.init(context=context)
    namespace = '/geometry' + uuid.uuid4().hex[:8]
    overrides = dict(GEOMETRY, **{'queue.mode': 'all', 'device': 'cpu',
                                  'model_path': str(checkpoint),
                                  'diagnostics.period_s': 0.2})
    node = VoNode(context=context, namespace=namespace,
                  cli_args=['--ros-args', '-r', f'image:={IMAGE_TOPIC}',
                            '-r', f'camera_info:={INFO_TOPIC}'],
                  parameter_overrides=[Parameter(n, value=v) for n, v in overrides.items()])
    recorder = _Recorder(node.get_fully_qualified_name())
    listener = rclpy.create_node('listener', context=context, namespace=namespace)
    listener.create_subscription(
        Odometry, 'odom', recorder.on_odometry, RELIABLE,
        event_callbacks=SubscriptionEventCallbacks(matched=recorder.on_matched))
    listener.create_subscription(DiagnosticArray, '/diagnostics', recorder.on_diagnostics, 50)
    spinner = Spinner(context, [node, listener]).start()
    try:
        assert node.config.geometry.mode == 'essential' and node.config.geometry.step == 'road'
        assert recorder.matched.wait(20), 'the listener never matched the odom publisher'
        stats = play(bag, rate=4.0, wait_for_subscribers_s=20.0,
                     topics=[IMAGE_TOPIC, INFO_TOPIC], log=lambda *_: None)
        assert stats.published[IMAGE_TOPIC] == FRAMES
        assert recorder.all_odometry.wait(120), f'{len(recorder.odometry)} Odometry messages'
        assert recorder.all_diagnosed.wait(20), 'no diagnostics counting every frame'
    finally:
        spinner.stop()
        node.destroy_node()
        listener.destroy_node()
        rclpy.try_shutdown(context=context)
    return recorder


def test_the_node_with_geometry_reports_its_sources_over_dds(inputs):
    bag, checkpoint, folder = inputs
    recorder = _live(bag, checkpoint)
    result = replay(bag, folder / 'replay', model=checkpoint, device='cpu', progress=False,
                    preview_every=0, video=False, overrides=GEOMETRY)
    records = result.tracked
    sources = [r.sources for r in records]
    assert len(recorder.odometry) == len(records) == FRAMES
    assert [s.rotation_source for s in sources].count('geometry') >= FRAMES - 2

    values = next(v for v in recorder.diagnostics if v.get('processed') == str(FRAMES))
    assert set(SOURCE_KEYS) <= set(values)
    last = sources[-1]  # the last frame's sources, as the replay's
    assert (values['rotation_source'], values['direction_source'], values['step_source'],
            values['geometry_fallback'], values['geometry_inliers']) == (
        last.rotation_source, last.direction_source, last.step_source,
        last.geometry_fallback or 'none', str(last.geometry_inliers))
    summary = sources_summary(sources)  # every frame's, counted since start
    for key in COUNT_KEYS.values():
        assert json.loads(values[key]) == summary[key], key
    assert json.loads(values['rotation_sources']).get('geometry', 0) >= FRAMES - 2

    # The Odometry's covariance is the replay's of the same frame: from its sources.
    for msg, record, source in zip(recorder.odometry, records, sources):
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == \
            record.stamp_ns
        expected, _ = pose_covariance(
            record.quality, LOST_QUALITY, source.rotation_source, source.direction_source,
            source.step_source, source.geometry_fallback, source.geometry_inliers,
            source.geometry_parallax_px)
        covariance = np.array(msg.pose.covariance)
        assert np.isfinite(covariance).all() and np.all(np.diag(covariance.reshape(6, 6)) > 0)
        np.testing.assert_allclose(covariance, expected, rtol=1e-4)
    # ... which differs from the network-only covariance of the same residual there.
    index = next(i for i, s in enumerate(sources) if s.rotation_source == 'geometry')
    network, _ = pose_covariance(records[index].quality, LOST_QUALITY)
    assert not np.allclose(np.array(recorder.odometry[index].pose.covariance), network,
                           rtol=1e-3)
