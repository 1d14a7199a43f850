"""Issue 23 over real DDS: a bad camera model is refused, never silently used.

One ``vo_node`` in ``all`` mode with 320x240 rgb8 frames and the shared Udacity highway camera
(``real_video/udacity_highway_clip/camera_info.yaml``, scaled to 320 px wide: K / 4, its
320x180 image centred in 240 rows). CameraInfos with NaN D, Inf D, NaN in P and the absurd
D = [50, -80, 0, 0, 100] are each sent three times: each is rejected and counted, gives one
WARN line on ``/rosout`` (throttled per kind) and the ``/diagnostics`` WARN with its
``last_problem``; the last good camera model stays, and the next frame is tracked with it
(its ``depth/camera_info`` is that camera's). The camera's real strong distortion (k1 = -0.25,
undistorted to the ``alpha = 0`` camera matrix as camera_calibration writes P) is accepted:
tracking restarts on it and its frames are published with its P. A node whose first CameraInfo
is refused holds the images and says why (not 'no camera_info received yet').
"""

from pathlib import Path
import sys
import time
import uuid

import cv2
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402,I100 (after the importorskip)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
import torch  # noqa: E402

from tcsfm_ros.core.checkpoint import build_networks  # noqa: E402
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402
from tcsfm_ros.ros.spinning import Spinner  # noqa: E402
from tcsfm_ros.ros.vo_node import VoNode  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from waiting import until as _until  # noqa: E402,I100

HEIGHT, WIDTH = 240, 320
# The Udacity camera (fx 1156.46, fy 1151.27, cx 671.32, cy 389.22 at 1280x720) at 320x240.
K = [1156.456837 / 4, 0.0, 671.319072 / 4, 0.0, 1151.266506 / 4, 389.217325 / 4 + 30.0,
     0.0, 0.0, 1.0]
UDACITY_D = [-0.24667040, -0.02544146, -0.00067026, 0.00013402, 0.01066627]
NAN, INF = float('nan'), float('inf')
MODEL = ModelConfig(image_height=32, image_width=96, encoder_width=8,
                    egomotion_channels=(8, 8, 16, 16, 32, 32, 32))
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
ROSOUT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
PERIOD_NS = 100_000_000
WARN = int.from_bytes(DiagnosticStatus.WARN, 'little')
LOG_WARN = int(Log.WARN)
TEXTURE = (np.random.default_rng(0).random((HEIGHT // 8, 2 * WIDTH // 8, 3)) * 255).astype(
    np.uint8).repeat(8, axis=0).repeat(8, axis=1)


def _p(k):
    return [k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]


def _strong_p():
    """Return the P camera_calibration would write for the Udacity D (alpha = 0: no border)."""
    matrix, _ = cv2.getOptimalNewCameraMatrix(np.array(K).reshape(3, 3), np.array(UDACITY_D),
                                              (WIDTH, HEIGHT), 0.0)
    return _p(list(matrix.reshape(-1)))


def _info(stamp_ns, d=(0.0,) * 5, p=None):
    msg = CameraInfo()
    msg.header.stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    msg.header.frame_id = 'camera_optical_frame'
    msg.width, msg.height, msg.distortion_model = WIDTH, HEIGHT, 'plumb_bob'
    msg.k, msg.p, msg.d = K, _p(K) if p is None else p, list(d)
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    return msg


def _image(stamp_ns, index):
    msg = Image()
    msg.header = _info(stamp_ns).header
    msg.height, msg.width, msg.encoding, msg.step = HEIGHT, WIDTH, 'rgb8', 3 * WIDTH
    shift = 2 * (index % WIDTH)
    msg.data = np.ascontiguousarray(TEXTURE[:, shift:shift + WIDTH]).tobytes()
    return msg


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class Harness:
    """A vo_node and a camera/recorder node in one context, spun by one Spinner."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        namespace = '/t' + uuid.uuid4().hex[:8]
        torch.manual_seed(0)
        parameters = [Parameter(k, value=v) for k, v in {
            'queue.mode': 'all', 'diagnostics.period_s': 0.2, 'egomotion.iterations': 1,
            'scale.mode': 'fixed', 'depth.resolution': 'input'}.items()]
        self.node = VoNode(networks=build_networks(MODEL), model_config=Config(model=MODEL),
                           context=self.context, namespace=namespace,
                           parameter_overrides=parameters)
        self.io = rclpy.create_node('camera', context=self.context, namespace=namespace)
        self.image_pub = self.io.create_publisher(Image, 'image', RELIABLE)
        self.info_pub = self.io.create_publisher(CameraInfo, 'camera_info', RELIABLE)
        self.odometry, self.depth_info, self.diagnostics, self.logs = {}, {}, [], []
        self.io.create_subscription(Odometry, 'odom', lambda m: self.odometry.setdefault(
            _stamp(m), np.isfinite([m.pose.pose.position.x, m.pose.pose.orientation.w]).all()),
            RELIABLE)
        self.io.create_subscription(CameraInfo, 'depth/camera_info', lambda m: self.depth_info
                                    .setdefault(_stamp(m), list(m.k)), RELIABLE)
        self.io.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        self.logger_name = self.node.get_logger().name
        self.io.create_subscription(Log, '/rosout', lambda m: self.logs.append(
            (m.level, m.msg)) if m.name == self.logger_name else None, ROSOUT)
        self.spinner = Spinner(self.context, [self.node, self.io]).start()
        try:
            _until(lambda: self.image_pub.get_subscription_count() and
                   self.info_pub.get_subscription_count() and
                   self.node.count_subscribers(self.node.resolve_topic_name('odom')), 10,
                   'discovery')
        except AssertionError:
            self.close()
            raise
        time.sleep(0.3)
        self.stamp_ns, self.index = 1000 * 1_000_000_000, 0

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith(self.node.get_fully_qualified_name() + ':'):
                level = int.from_bytes(status.level, 'little') \
                    if isinstance(status.level, bytes) else int(status.level)
                self.diagnostics.append((level, status.message,
                                         {kv.key: kv.value for kv in status.values}))

    def camera(self, msg, accepted=True):
        """Send a CameraInfo; wait until the node holds it (or counted its rejection)."""
        rejected = self.node.counters.snapshot().rejected
        self.info_pub.publish(msg)
        if accepted:
            key = (tuple(msg.k), tuple(msg.p), tuple(msg.d))
            _until(lambda: (self.node.pipeline.cameras.key or ())[:3] == key, 10,
                   'the camera model')
        else:
            _until(lambda: self.node.counters.snapshot().rejected > rejected, 10, 'the rejection')

    def frame(self):
        """Send the next image alone; return (its Odometry is finite, its depth camera K)."""
        self.stamp_ns += PERIOD_NS
        self.index += 1
        stamp = self.stamp_ns
        self.image_pub.publish(_image(stamp, self.index))
        _until(lambda: self.odometry.get(stamp) is not None, 30, f'an Odometry stamped {stamp}')
        _until(lambda: stamp in self.depth_info, 10, 'its depth/camera_info')
        return bool(self.odometry[stamp]), self.depth_info[stamp]

    def lines(self, since, text):
        _until(lambda: any(text in line for _, line in self.logs[since:]), 20,
               f'a log line with {text!r}')
        time.sleep(0.5)  # a duplicate would arrive by now
        return [(level, line) for level, line in self.logs[since:] if text in line]

    def close(self):
        self.spinner.stop()
        self.node.destroy_node()
        self.io.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture(scope='module')
def harness():
    h = Harness()
    try:
        h.camera(_info(h.stamp_ns))
        assert h.frame()[0]
        yield h
    finally:
        h.close()


BAD = [
    ('nan_d', {'d': [NAN] * 5}, 'camera_info rejected: D is not finite: [nan, nan, nan, nan, '
     'nan]'),
    ('inf_d', {'d': [INF, 0.0, 0.0, 0.0, 0.0]}, 'camera_info rejected: D is not finite: [inf, '
     '0, 0, 0, 0]'),
    ('nan_in_p', {'p': _p(K)[:6] + [NAN] + _p(K)[7:]}, 'camera_info rejected: P is not finite: '
     '[289.114, 0, 167.83, 0, 0, 287.817, nan'),
    ('absurd_d', {'d': [50.0, -80.0, 0.0, 0.0, 100.0]}, 'camera_info rejected: the plumb_bob '
     'distortion D = [50, -80, 0, 0, 100] does not invert over the 320x240 image: 87 % of the '
     'undistorted image has no source pixel in the image (at most 20 % allowed); k1 = 50 looks '
     'wrong'),
]


@pytest.mark.parametrize('fields,text', [case[1:] for case in BAD],
                         ids=[case[0] for case in BAD])
def test_a_bad_camera_info_is_refused_once_per_kind_and_the_last_good_camera_kept(
        harness, fields, text):
    h = harness
    good, restarts = h.node.pipeline.camera, h.node.pipeline.session.restarts
    assert not good.distorted and good.intrinsics.fx == pytest.approx(K[0])
    logs, diagnostics = len(h.logs), len(h.diagnostics)
    rejected = h.node.counters.snapshot().rejected
    for _ in range(3):
        h.camera(_info(h.stamp_ns, **fields), accepted=False)
    assert h.node.counters.snapshot().rejected == rejected + 3
    assert h.node.counters.snapshot().last_problem.startswith(text)
    finite, depth_k = h.frame()  # tracked with the last good camera, no restart
    assert finite and depth_k == pytest.approx(K)
    assert h.node.pipeline.camera is good and h.node.pipeline.session.restarts == restarts
    status = _until(lambda: next((d for d in h.diagnostics[diagnostics:]
                                  if d[1].startswith('rejecting input: ' + text)
                                  and int(d[2]['rejected']) == rejected + 3), None),
                    10, 'the diagnostics WARN counting the three')
    assert status[0] == WARN and status[2]['last_problem'].startswith(text)
    lines = h.lines(logs, 'camera_info rejected')
    assert len(lines) == 1, lines  # three CameraInfos, one WARN of this kind
    assert lines[0][0] == LOG_WARN and lines[0][1].startswith(text)


def test_the_udacity_strong_distortion_is_accepted_and_used(harness):
    h = harness
    logs, rejected, restarts = len(h.logs), h.node.counters.snapshot().rejected, \
        h.node.pipeline.session.restarts
    strong_p = _strong_p()
    h.camera(_info(h.stamp_ns, d=UDACITY_D, p=strong_p))
    camera = h.node.pipeline.camera
    assert camera.distorted and camera.intrinsics.fx == pytest.approx(strong_p[0])
    for _ in range(3):
        finite, depth_k = h.frame()
        assert finite and depth_k == pytest.approx(
            [strong_p[0], 0.0, strong_p[2], 0.0, strong_p[5], strong_p[6], 0.0, 0.0, 1.0])
    assert h.node.counters.snapshot().rejected == rejected
    assert h.node.pipeline.session.restarts == restarts + 1  # a new camera: tracking restarts
    assert 'camera changed from' in h.lines(logs, 'camera changed')[0][1]
    assert not [line for _, line in h.logs[logs:] if 'camera_info rejected' in line]


def test_a_bad_first_camera_info_holds_the_images_and_says_why():
    h = Harness()
    try:
        logs = len(h.logs)
        h.camera(_info(h.stamp_ns, d=[50.0, -80.0, 0.0, 0.0, 100.0]), accepted=False)
        stamps = []
        for index in range(2):
            stamps.append(h.stamp_ns + (index + 1) * PERIOD_NS)
            h.image_pub.publish(_image(stamps[-1], index))
        why = ('no usable camera_info yet (the last was rejected: the plumb_bob distortion D '
               '= [50, -80, 0, 0, 100] does not invert')
        status = _until(lambda: next((d for d in h.diagnostics
                                      if d[2]['last_problem'].startswith(why)), None), 10,
                        'a diagnostics status saying why the images wait')
        assert status[0] == WARN and status[1] in ('waiting for camera_info',
                                                   f'rejecting input: {status[2]["last_problem"]}')
        _until(lambda: h.node.counters.snapshot().received == 2, 10, 'the two images')
        assert h.node.counters.snapshot().last_problem.startswith(why)
        lines = h.lines(logs, 'image held: no usable camera_info yet (the last was rejected: ')
        assert len(lines) == 1 and lines[0][0] == LOG_WARN  # throttled: one for both images
        assert not h.odometry
        h.camera(_info(h.stamp_ns))  # a good one: the held images go through, in order
        for stamp in stamps:
            _until(lambda: stamp in h.odometry, 30, f'an Odometry stamped {stamp}')
    finally:
        h.close()
