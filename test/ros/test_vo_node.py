"""vo_node over real DDS: every frame in, one Odometry out, the outputs well formed."""

import time
import uuid

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402,I100 (after the importorskip)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
import torch  # noqa: E402

from tcsfm_ros.core.checkpoint import build_networks  # noqa: E402
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402
from tcsfm_ros.core.geometry import se3  # noqa: E402
from tcsfm_ros.core.geometry.camera import Intrinsics  # noqa: E402
from tcsfm_ros.core.tracker import Tracker  # noqa: E402
from tcsfm_ros.data.street import StreetScene  # noqa: E402
from tcsfm_ros.ros.spinning import Spinner  # noqa: E402
from tcsfm_ros.ros.vo_node import StartupError, VoNode  # noqa: E402

HEIGHT, WIDTH = 64, 192
INTRINSICS = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376).scaled(WIDTH, HEIGHT)
MODEL = ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=16,
                    egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def _frames(count):
    scene = StreetScene(seed=7, half_width_m=5.0)
    step = se3.exp(torch.tensor([0.0, 0.0, 0.8, 0.0, -0.01, 0.0], dtype=torch.float64))
    pose = torch.eye(4, dtype=torch.float64)
    images = []
    for _ in range(min(count, 40)):  # the camera loops over a 40-frame drive
        image, _ = scene.render(INTRINSICS, pose)
        images.append((image.permute(1, 2, 0).numpy() * 255).astype(np.uint8))
        pose = pose @ step
    return [images[i % len(images)] for i in range(count)]


def _image_msg(image, stamp_ns):
    msg = Image()
    msg.header.stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    msg.header.frame_id = 'camera_optical_frame'
    msg.height, msg.width = image.shape[:2]
    msg.encoding = 'rgb8'
    msg.step = 3 * image.shape[1]
    msg.data = image.tobytes()
    return msg


def _info_msg(stamp):
    msg = CameraInfo()
    msg.header.stamp = stamp
    msg.header.frame_id = 'camera_optical_frame'
    msg.width, msg.height = WIDTH, HEIGHT
    i = INTRINSICS
    msg.k = [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
    msg.p = [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    return msg


class Harness:
    """A vo_node, a camera publisher and output recorders in one process, spun in a thread."""

    def __init__(self, overrides):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        namespace = '/t' + uuid.uuid4().hex[:8]
        torch.manual_seed(0)
        parameters = [Parameter(k, value=v) for k, v in overrides.items()]
        self.node = VoNode(networks=build_networks(MODEL), model_config=Config(model=MODEL),
                           context=self.context, namespace=namespace,
                           parameter_overrides=parameters)
        self.io = rclpy.create_node('harness', context=self.context, namespace=namespace)
        self.image_pub = self.io.create_publisher(Image, 'image', RELIABLE)
        self.info_pub = self.io.create_publisher(CameraInfo, 'camera_info', RELIABLE)
        self.odometry, self.depth, self.paths, self.diagnostics = [], [], [], []
        self.io.create_subscription(Odometry, 'odom', self.odometry.append, RELIABLE)
        self.io.create_subscription(Image, 'depth/image', self.depth.append, RELIABLE)
        self.io.create_subscription(Path, 'path', self.paths.append, RELIABLE)
        self.io.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)
        self.reset_client = self.io.create_client(Trigger, 'vo_node/reset')
        self.spinner = Spinner(self.context, [self.node, self.io]).start()
        deadline = time.monotonic() + 10
        while self.image_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)

    def publish(self, images, first_stamp_ns, period_ns=100_000_000):
        stamps = []
        for index, image in enumerate(images):
            msg = _image_msg(image, first_stamp_ns + index * period_ns)
            self.info_pub.publish(_info_msg(msg.header.stamp))
            self.image_pub.publish(msg)
            stamps.append(first_stamp_ns + index * period_ns)
        return stamps

    def wait_for(self, count, timeout_s):
        deadline = time.monotonic() + timeout_s
        while len(self.odometry) < count and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)  # anything extra would arrive now

    def close(self):
        self.spinner.stop()
        self.node.destroy_node()
        self.io.destroy_node()
        rclpy.shutdown(context=self.context)


def _stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_every_frame_gives_one_odometry_in_all_mode():
    harness = Harness({'queue.mode': 'all', 'path.max_length': 100})
    published = []  # the node's listeners: each published frame's record, on its worker
    harness.node.outputs.listeners.append(lambda f: published.append((f.stamp_ns, f.track_ms)))
    try:
        # The first frames may go out before discovery finishes: send camera_info first.
        harness.info_pub.publish(_info_msg(Time()))
        time.sleep(0.5)
        stamps = harness.publish(_frames(500), 1_000_000_000)
        harness.wait_for(500, timeout_s=240)
        odometry = harness.odometry
        assert len(odometry) == 500, f'{len(odometry)} Odometry messages for 500 frames'
        assert [_stamp_ns(m) for m in odometry] == stamps
        assert [stamp for stamp, _ in published] == stamps
        assert all(0 < track_ms < 60_000 for _, track_ms in published)
        for msg in odometry:
            assert msg.header.frame_id == 'odom' and msg.child_frame_id == 'base_link'
            covariance = np.array(msg.pose.covariance)
            assert np.isfinite(covariance).all() and np.all(np.diag(covariance.reshape(6, 6)) > 0)
        depth = harness.depth[-1]
        assert (depth.encoding, depth.height, depth.width) == ('32FC1', HEIGHT, WIDTH)
        assert depth.header.frame_id == 'camera_optical_frame'
        values = np.frombuffer(bytes(depth.data), np.float32)
        assert np.isfinite(values).mean() > 0.5
        lengths = [len(p.poses) for p in harness.paths]
        assert lengths[:3] == [1, 2, 3] and max(lengths) == 100 and lengths[-1] == 100
        deadline = time.monotonic() + 5  # diagnostics come at 1 Hz: wait for a fresh one
        while time.monotonic() < deadline and not any(
                kv.key == 'processed' and kv.value == '500'
                for kv in (harness.diagnostics[-1].status[0].values if harness.diagnostics
                           else [])):
            time.sleep(0.1)
        assert harness.diagnostics, 'no /diagnostics within the run'
        keys = {kv.key: kv.value for kv in harness.diagnostics[-1].status[0].values}
        assert keys['device'] == 'cpu' and int(keys['processed']) == 500
        assert keys['dropped'] == '0'
    finally:
        harness.close()


def test_reset_reanchors_without_a_jump():
    harness = Harness({'queue.mode': 'all'})
    try:
        harness.info_pub.publish(_info_msg(Time()))
        time.sleep(0.5)
        frames = _frames(20)
        harness.publish(frames[:10], 1_000_000_000)
        harness.wait_for(10, timeout_s=60)
        future = harness.reset_client.call_async(Trigger.Request())
        deadline = time.monotonic() + 10
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert future.done() and future.result().success
        harness.publish(frames[10:], 3_000_000_000)
        harness.wait_for(20, timeout_s=60)
        assert len(harness.odometry) == 20
        before, after = harness.odometry[9].pose.pose, harness.odometry[10].pose.pose
        jump = np.linalg.norm([after.position.x - before.position.x,
                               after.position.y - before.position.y,
                               after.position.z - before.position.z])
        assert jump < 1e-9, f'pose jumped by {jump} m across the reset'
    finally:
        harness.close()


def test_invalid_parameter_is_refused_at_startup_naming_it():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(StartupError, match='egomotion.iterations'):
            VoNode(networks=build_networks(MODEL), model_config=Config(model=MODEL),
                   context=context, parameter_overrides=[Parameter('egomotion.iterations',
                                                                   value=0)])
        with pytest.raises(StartupError, match='queue.mode'):
            VoNode(networks=build_networks(MODEL), model_config=Config(model=MODEL),
                   context=context, parameter_overrides=[Parameter('queue.mode',
                                                                   value='sometimes')])
    finally:
        rclpy.shutdown(context=context)


class _Slow(torch.nn.Module):
    """Wrap a network so that every call takes at least ``seconds`` (a slow tracker)."""

    def __init__(self, network, seconds):
        super().__init__()
        self.network, self.seconds = network, seconds

    def forward(self, x):
        time.sleep(self.seconds)
        return self.network(x)


def test_latest_mode_stays_bounded_and_counts_drops():
    torch.manual_seed(0)
    depth, egomotion = build_networks(MODEL)
    networks = (_Slow(depth, 0.1), egomotion)
    context = rclpy.Context()
    rclpy.init(context=context)
    namespace = '/t' + uuid.uuid4().hex[:8]
    node = VoNode(networks=networks, model_config=Config(model=MODEL), context=context,
                  namespace=namespace,
                  parameter_overrides=[Parameter('queue.mode', value='latest')])
    io = rclpy.create_node('harness', context=context, namespace=namespace)
    arrivals = []
    io.create_subscription(Odometry, 'odom', lambda m: arrivals.append((time.time(), m)), 50)
    diagnostics = []
    io.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    image_pub = io.create_publisher(Image, 'image', 50)
    info_pub = io.create_publisher(CameraInfo, 'camera_info', 50)
    spinner = Spinner(context, [node, io]).start()
    try:
        deadline = time.monotonic() + 10
        while image_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        frames = _frames(40)
        # The bare tracker time on this machine, with the same slow networks.
        probe = Tracker(Config(model=MODEL), networks, 'cpu')
        durations = []
        for index in range(4):
            start = time.perf_counter()
            probe.track(index + 1, frames[index], INTRINSICS)
            durations.append(time.perf_counter() - start)
        tracker_s = float(np.median(durations[1:]))

        def send(image):
            msg = _image_msg(image, time.time_ns())
            info_pub.publish(_info_msg(msg.header.stamp))
            image_pub.publish(msg)

        for image in frames[:3]:  # warm up the node's tracker at a pace it keeps up with
            send(image)
            time.sleep(3 * tracker_s + 0.2)
        warm = len(arrivals)
        sent = 0
        for image in frames * 2:  # 80 frames at 50 Hz: far faster than the tracker
            send(image)
            sent += 1
            time.sleep(0.02)
        time.sleep(1.5)
        assert len(node.worker.queue) <= 1
        burst = arrivals[warm:]
        assert 0 < len(burst) < sent
        latencies = sorted(t - _stamp_ns(m) * 1e-9 for t, m in burst)
        # No backlog: a queue of the 80 burst frames would add one tracker time per frame
        # queued, so the latencies would grow frame after frame. The median bounds the typical
        # frame; all but two frames must stay within 5 tracker times, which allows scheduler
        # stalls (seen once on an idle machine: two frames at 1.3 and 3.8 s among 11) but not
        # a growing queue.
        median = latencies[len(latencies) // 2]
        assert median <= 2 * tracker_s + 0.05, \
            f'median {median:.3f} s, tracker {tracker_s:.3f} s, all {latencies}'
        slow = [latency for latency in latencies if latency > 5 * tracker_s + 0.2]
        assert len(slow) <= 2, \
            f'{len(slow)} frames over {5 * tracker_s + 0.2:.3f} s, all {latencies}'
        assert diagnostics
        values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
        assert int(values['dropped']) > 0
        assert int(values['dropped']) + int(values['processed']) + len(node.worker.queue) \
            >= int(values['received']) - 1
        assert diagnostics[-1].status[0].level != 0 or values['dropped'] == '0'
    finally:
        spinner.stop()
        node.destroy_node()
        io.destroy_node()
        rclpy.shutdown(context=context)


@pytest.mark.parametrize('encoding', ['mono8', 'bgr8'])
def test_realistic_distorted_camera_end_to_end(encoding):
    harness = Harness({'queue.mode': 'all'})
    try:
        width, height = 640, 480
        k = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
        info = CameraInfo()
        info.header.frame_id = 'camera_optical_frame'
        info.width, info.height = width, height
        info.distortion_model = 'plumb_bob'
        info.d = [-0.28, 0.07, 0.0002, -0.0001, 0.0]
        info.k = k
        info.p = [480.0, 0.0, 319.5, 0.0, 0.0, 480.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
        harness.info_pub.publish(info)
        time.sleep(0.5)
        generator = np.random.default_rng(0)
        base = (generator.random((height // 8, width // 8, 3)) * 255).astype(np.uint8)
        count = 10
        for index in range(count):
            rgb = np.roll(np.kron(base, np.ones((8, 8, 1), np.uint8)), index, axis=1)
            msg = Image()
            stamp_ns = 1_000_000_000 + index * 33_333_333  # 30 Hz
            msg.header.stamp = Time(sec=stamp_ns // 1_000_000_000,
                                    nanosec=stamp_ns % 1_000_000_000)
            msg.header.frame_id = 'camera_optical_frame'
            msg.height, msg.width = height, width
            if encoding == 'mono8':
                data = rgb[..., 1].copy()
                msg.step = width + 16  # padded rows
                padded = np.zeros((height, width + 16), np.uint8)
                padded[:, :width] = data
                msg.data = padded.tobytes()
            else:
                msg.step = 3 * width
                msg.data = rgb[..., ::-1].tobytes()
            msg.encoding = encoding
            info.header.stamp = msg.header.stamp
            harness.info_pub.publish(info)
            harness.image_pub.publish(msg)
        harness.wait_for(count, timeout_s=60)
        assert len(harness.odometry) == count
        last = harness.depth[-1]
        assert (last.height, last.width) == (HEIGHT, WIDTH)
        for msg in harness.odometry:
            assert np.isfinite([msg.pose.pose.position.x, msg.pose.pose.position.y,
                                msg.pose.pose.position.z]).all()
    finally:
        harness.close()


@pytest.mark.parametrize('parameterisation', ['se3_exp', 'euler_additive'])
def test_oracle_through_the_node_reproduces_the_trajectory(parameterisation):
    """Exact depth and motion in, over DDS: the published base_link follows the truth."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
    import oracle
    from tcsfm_ros.core.config import Parameterisation, ScaleConfig

    images, depths, poses = oracle.render_sequence(8)
    kind = Parameterisation(parameterisation)
    model = ModelConfig(image_height=oracle.HEIGHT, image_width=oracle.WIDTH,
                        min_depth=oracle.MIN_DEPTH, max_depth=oracle.MAX_DEPTH,
                        parameterisation=kind)
    context = rclpy.Context()
    rclpy.init(context=context)
    namespace = '/t' + uuid.uuid4().hex[:8]
    node = VoNode(networks=oracle.oracle_networks(images, depths, poses, kind),
                  model_config=Config(model=model, scale=ScaleConfig(mode='network')),
                  context=context, namespace=namespace,
                  parameter_overrides=[Parameter('queue.mode', value='all')])
    io = rclpy.create_node('harness', context=context, namespace=namespace)
    received = []
    io.create_subscription(Odometry, 'odom', received.append, RELIABLE)
    image_pub = io.create_publisher(Image, 'image', RELIABLE)
    info_pub = io.create_publisher(CameraInfo, 'camera_info', RELIABLE)
    spinner = Spinner(context, [node, io]).start()
    try:
        deadline = time.monotonic() + 10
        while image_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        info_pub.publish(_info_msg(Time()))
        time.sleep(0.5)
        for index, image in enumerate(images):
            msg = _image_msg(image, 1_000_000_000 + index * 100_000_000)
            info_pub.publish(_info_msg(msg.header.stamp))
            image_pub.publish(msg)
        deadline = time.monotonic() + 60
        while len(received) < len(images) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(received) == len(images)
        base_T_camera = node.tracker.base_T_camera
        errors = []
        for msg, world_T_camera in zip(received, poses):
            expected = base_T_camera @ world_T_camera.numpy() @ np.linalg.inv(base_T_camera)
            p = msg.pose.pose.position
            errors.append(np.linalg.norm(np.array([p.x, p.y, p.z]) - expected[:3, 3]))
        ate = float(np.sqrt(np.mean(np.square(errors))))
        assert ate < 1e-4, f'ATE {ate} m'  # no alignment of any kind
        final = received[-1].pose.pose.position
        assert final.x > 6.5, 'base_link must move along +x when the camera drives forward'
        # (camera-height scale on the same oracle: test/core/test_tracker.py, 1 +- 0.02)
    finally:
        spinner.stop()
        node.destroy_node()
        io.destroy_node()
        rclpy.shutdown(context=context)


def test_a_frame_is_published_with_the_camera_it_was_captured_with():
    """A CameraInfo change while a frame is in the worker does not reach that frame."""
    torch.manual_seed(0)
    depth, egomotion = build_networks(MODEL)
    context = rclpy.Context()
    rclpy.init(context=context)
    namespace = '/t' + uuid.uuid4().hex[:8]
    node = VoNode(networks=(_Slow(depth, 1.0), egomotion), model_config=Config(model=MODEL),
                  context=context, namespace=namespace,
                  parameter_overrides=[Parameter('queue.mode', value='all'),
                                       Parameter('depth.resolution', value='input')])
    io = rclpy.create_node('harness', context=context, namespace=namespace)
    infos = []
    io.create_subscription(CameraInfo, 'depth/camera_info', infos.append, RELIABLE)
    image_pub = io.create_publisher(Image, 'image', RELIABLE)
    info_pub = io.create_publisher(CameraInfo, 'camera_info', RELIABLE)
    spinner = Spinner(context, [node, io]).start()
    try:
        deadline = time.monotonic() + 10
        while (image_pub.get_subscription_count() == 0 or not node.count_subscribers(
                f'{namespace}/depth/camera_info')) and time.monotonic() < deadline:
            time.sleep(0.05)
        old = _info_msg(Time(sec=1))
        new = _info_msg(Time(sec=1))
        new.k[0] = new.p[0] = old.k[0] * 1.25  # fx: same size, another camera
        frames = _frames(2)
        info_pub.publish(old)
        image = _image_msg(frames[0], 1_000_000_000)
        image_pub.publish(image)
        deadline = time.monotonic() + 10  # the frame is in the worker (a 1 s depth network)
        while node.worker.busy_since is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.worker.busy_since is not None, 'the frame never reached the worker'
        info_pub.publish(new)
        image_pub.publish(_image_msg(frames[1], 1_100_000_000))
        deadline = time.monotonic() + 30
        while len(infos) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [_stamp_ns(m) for m in infos] == [1_000_000_000, 1_100_000_000]
        # depth.resolution input: depth/camera_info is the camera of the frame itself.
        assert infos[0].k[0] == pytest.approx(old.k[0]) and infos[0].width == WIDTH
        assert infos[1].k[0] == pytest.approx(new.k[0])
    finally:
        spinner.stop()
        node.destroy_node()
        io.destroy_node()
        rclpy.shutdown(context=context)
