"""``tcsfm play`` over real DDS: every image arrives, stamps as recorded, /clock, --rate."""

import threading
import time
import uuid

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402,I100 (after the importorskip)
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from tcsfm_ros.core.geometry.camera import Intrinsics  # noqa: E402
from tcsfm_ros.data.bags import CameraFrame, write_bag  # noqa: E402
from tcsfm_ros.ros.play import play, PlayError  # noqa: E402

FRAMES = 20
PERIOD_NS = 100_000_000
START_NS = 1_700_000_000_000_000_000
ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('play') / 'small'
    intrinsics = Intrinsics(40.0, 40.0, 23.5, 15.5, 48, 32)
    rng = np.random.default_rng(0)
    frames = [CameraFrame(i, START_NS + i * PERIOD_NS,
                          rng.integers(0, 255, (32, 48, 3), dtype=np.uint8), 'rgb8', 'cam',
                          intrinsics) for i in range(FRAMES)]
    write_bag(path, frames, image_topic=f'/t{uuid.uuid4().hex[:6]}/image',
              info_topic='/cam/camera_info')
    return path, frames


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _play_into_subscriber(bag_path, topic, rate):
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('listener', context=context)
    images, infos, clocks, arrivals = [], [], [], []

    def on_image(msg):
        images.append(msg)
        arrivals.append(time.monotonic())

    node.create_subscription(Image, topic, on_image, ALL)
    node.create_subscription(CameraInfo, '/cam/camera_info', infos.append, ALL)
    node.create_subscription(Clock, '/clock', clocks.append, QoSProfile(depth=100))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        stats = play(bag_path, rate=rate, wait_for_subscribers_s=10.0, delay_s=0.3,
                     context=context, log=lambda *_: None)
        deadline = time.monotonic() + 10
        while len(images) < FRAMES and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    return stats, images, infos, clocks, arrivals


def test_play_delivers_every_image_with_recorded_stamps_and_clock(bag):
    path, frames = bag
    topic = [t for t in _topics(path) if t.endswith('/image')][0]
    stats, images, infos, clocks, _ = _play_into_subscriber(path, topic, rate=4.0)
    assert stats.published[topic] == FRAMES
    assert len(images) == FRAMES, f'{len(images)} of {FRAMES} images arrived'
    assert [_stamp(m) for m in images] == [f.stamp_ns for f in frames]
    first = images[0]
    assert (first.encoding, first.height, first.width) == ('rgb8', 32, 48)
    assert bytes(first.data) == frames[0].image.tobytes()
    assert len(infos) == FRAMES and infos[0].k[0] == 40.0
    assert stats.clock_messages == FRAMES and clocks, 'no /clock received'
    clock_ns = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for c in clocks]
    assert set(clock_ns) <= {f.stamp_ns for f in frames} and clock_ns == sorted(clock_ns)
    assert '/clock' not in stats.published  # the bag's own /clock is replaced


def test_rate_makes_playback_proportionally_faster(bag):
    path, _ = bag
    topic = [t for t in _topics(path) if t.endswith('/image')][0]
    spans = {}
    for rate in (1.0, 4.0):
        _, images, _, _, arrivals = _play_into_subscriber(path, topic, rate)
        assert len(images) == FRAMES
        spans[rate] = arrivals[-1] - arrivals[0]
    recorded = (FRAMES - 1) * PERIOD_NS * 1e-9
    assert abs(spans[1.0] - recorded) < 0.3, spans
    assert 2.5 < spans[1.0] / spans[4.0] < 6.0, spans


def test_play_refuses_what_it_cannot_play(tmp_path):
    with pytest.raises(PlayError, match='no such bag'):
        play(tmp_path / 'missing')
    with pytest.raises(PlayError, match='rate'):
        play(tmp_path, rate=0)


def _topics(path):
    from tcsfm_ros.data.bags import BagReader
    with BagReader(path) as reader:
        return list(reader.topics())
