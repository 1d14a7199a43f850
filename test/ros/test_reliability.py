"""Issue 8 over real ROS 2: bad input, injected faults, untrusted files and a long run.

Bad input is one table over one node: each case is sent several times and must give exactly
one log line of its kind on ``/rosout`` (throttled), the node's ``last_problem``, a
``/diagnostics`` status of the right level and message, and the good frame sent after it must
still give an Odometry. Faults are injected through wrapped networks (an exception, NaN/Inf
outputs, ``torch.cuda.OutOfMemoryError``, a network that sleeps past ``diagnostics.stall_s``).
Process tests start ``vo_node`` as robots do (a bad parameters file, a malicious checkpoint,
SIGTERM while a frame is in hand). The soak test streams 5,000 small frames through one node,
and its replay twin plays the same input as a bag, both on the default backend (``auto``).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
import uuid

import cv2
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402,I100 (after the importorskip)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from nav_msgs.msg import Odometry, Path as PathMsg  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image  # noqa: E402
import torch  # noqa: E402

from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint  # noqa: E402
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402
from tcsfm_ros.core.geometry.camera import Intrinsics  # noqa: E402
from tcsfm_ros.data.bags import BagWriter  # noqa: E402
from tcsfm_ros.replay import replay  # noqa: E402
from tcsfm_ros.ros.diagnostics import PROBLEM_LOG_PERIOD_S  # noqa: E402
from tcsfm_ros.ros.spinning import Spinner  # noqa: E402
from tcsfm_ros.ros.vo_node import VoNode  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from processes import run_side_by_side  # noqa: E402,I100
from waiting import until as _until  # noqa: E402

HEIGHT, WIDTH = 32, 96
INTRINSICS = Intrinsics(50.0, 50.0, 47.5, 15.5, WIDTH, HEIGHT)
MODEL = ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=8,
                    egomotion_channels=(8, 8, 16, 16, 32, 32, 32))
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
ROSOUT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
PERIOD_NS = 100_000_000
FIRST_STAMP_NS = 1000 * 1_000_000_000
VO_NODE = str(Path(sys.executable).with_name('vo_node'))
BASE = {'queue.mode': 'all', 'diagnostics.period_s': 0.2, 'egomotion.iterations': 1,
        'scale.mode': 'fixed', 'path.max_length': 50}
OK, WARN, ERROR = (int.from_bytes(level, 'little') for level in (
    DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR))
LOG_WARN, LOG_ERROR = int(Log.WARN), int(Log.ERROR)
RUNNING = ('tracking', 'lost')  # diagnostics messages with no problem to report
TEXTURE = (np.random.default_rng(0).random((HEIGHT // 4, 2 * WIDTH // 4, 3)) * 255).astype(
    np.uint8).repeat(4, axis=0).repeat(4, axis=1)


def _image(index: int, height: int = HEIGHT, width: int = WIDTH) -> np.ndarray:
    """Frame ``index`` of a texture sliding sideways one pixel per frame (loops every 96)."""
    shift = index % WIDTH
    image = np.ascontiguousarray(TEXTURE[:, shift:shift + WIDTH])
    if (height, width) != (HEIGHT, WIDTH):
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)
    return image


def _time(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _image_msg(stamp_ns, image=None, encoding='rgb8', step=None, data=None, height=None,
               width=None):
    image = _image(0) if image is None else image
    msg = Image()
    msg.header.stamp = _time(stamp_ns)
    msg.header.frame_id = 'camera_optical_frame'
    msg.height = image.shape[0] if height is None else height
    msg.width = image.shape[1] if width is None else width
    msg.encoding = encoding
    msg.step = 3 * image.shape[1] if step is None else step
    msg.data = image.tobytes() if data is None else data
    return msg


def _info_msg(stamp_ns, intrinsics=INTRINSICS, k=None, p=None):
    i = intrinsics
    msg = CameraInfo()
    msg.header.stamp = _time(stamp_ns)
    msg.header.frame_id = 'camera_optical_frame'
    msg.width, msg.height = i.width, i.height
    msg.k = [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0] if k is None else k
    msg.p = [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0] if p is None else p
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    return msg


def _jpeg(image) -> bytes:
    ok, encoded = cv2.imencode('.jpg', np.ascontiguousarray(image[..., ::-1]))
    assert ok
    return encoded.tobytes()


def _compressed_msg(stamp_ns, data, image_format='jpeg'):
    msg = CompressedImage()
    msg.header.stamp = _time(stamp_ns)
    msg.header.frame_id = 'camera_optical_frame'
    msg.format = image_format
    msg.data = data
    return msg


class Harness:
    """One vo_node and a camera/recorder node in one context, spun in a thread.

    Records Odometry (stamp and finiteness only, so a long run stays small), Path lengths,
    diagnostics ``(level, message, values)``, and the node's own ``/rosout`` lines.
    """

    def __init__(self, overrides=None, networks=None, keep=True):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        namespace = '/t' + uuid.uuid4().hex[:8]
        torch.manual_seed(0)
        parameters = [Parameter(k, value=v) for k, v in {**BASE, **(overrides or {})}.items()]
        self.node = VoNode(networks=networks or build_networks(MODEL),
                           model_config=Config(model=MODEL), context=self.context,
                           namespace=namespace, parameter_overrides=parameters)
        self.io = rclpy.create_node('camera', context=self.context, namespace=namespace)
        self.image_pub = self.io.create_publisher(Image, 'image', RELIABLE)
        self.compressed_pub = self.io.create_publisher(CompressedImage, 'image/compressed',
                                                       RELIABLE)
        self.info_pub = self.io.create_publisher(CameraInfo, 'camera_info', RELIABLE)
        self.keep = keep
        self.odometry = []          # (stamp_ns, all pose/twist values finite, arrival time)
        self.odometry_count = 0
        self.max_path_length = 0
        self.last_path_length = 0
        self.diagnostics = []       # (level, message, values)
        self.logs = []              # (level, text, monotonic time received) of this vo_node
        self.io.create_subscription(Odometry, 'odom', self._on_odometry, RELIABLE)
        self.io.create_subscription(PathMsg, 'path', self._on_path, RELIABLE)
        self.io.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        self.logger_name = self.node.get_logger().name
        self.io.create_subscription(Log, '/rosout', self._on_log, ROSOUT)
        self.spinner = Spinner(self.context, [self.node, self.io]).start()
        image_pub = self.compressed_pub if self.node.params.image_transport == 'compressed' \
            else self.image_pub
        try:
            _until(lambda: image_pub.get_subscription_count() and
                   self.info_pub.get_subscription_count() and
                   self.node.count_subscribers(self.node.resolve_topic_name('odom')) and
                   self.node.count_subscribers(self.node.resolve_topic_name('path')), 10,
                   'discovery')
        except AssertionError:
            self.close()
            raise
        time.sleep(0.3)
        self.stamp_ns = FIRST_STAMP_NS - PERIOD_NS  # the last stamp sent
        self.index = 0
        self._sent = {}  # stamp -> Odometry count when it was last sent (stamps can repeat)

    def _on_odometry(self, msg):
        pose, twist = msg.pose.pose, msg.twist.twist
        values = [pose.position.x, pose.position.y, pose.position.z, pose.orientation.x,
                  pose.orientation.y, pose.orientation.z, pose.orientation.w,
                  twist.linear.x, twist.linear.y, twist.linear.z, *msg.pose.covariance]
        self.odometry_count += 1
        if self.keep or not bool(np.isfinite(values).all()):
            self.odometry.append((_stamp_ns(msg), bool(np.isfinite(values).all()),
                                  time.monotonic()))
        self.on_odometry(_stamp_ns(msg))

    def on_odometry(self, stamp_ns):
        """Override to see every Odometry stamp."""

    def _on_path(self, msg):
        self.last_path_length = len(msg.poses)
        self.max_path_length = max(self.max_path_length, len(msg.poses))

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith(self.node.get_fully_qualified_name() + ':'):
                level = int.from_bytes(status.level, 'little') \
                    if isinstance(status.level, bytes) else int(status.level)
                values = {kv.key: kv.value for kv in status.values}
                self.diagnostics.append((level, status.message, values))
                del self.diagnostics[:-500]

    def _on_log(self, msg):
        if msg.name == self.logger_name:
            self.logs.append((msg.level, msg.msg, time.monotonic()))

    # -- sending ------------------------------------------------------------------------
    def next_stamp(self) -> int:
        self.stamp_ns += PERIOD_NS
        return self.stamp_ns

    def send_good(self) -> int:
        """Send CameraInfo and the next good frame; return its stamp."""
        stamp = self.next_stamp()
        self._sent[stamp] = len(self.odometry)
        self.info_pub.publish(_info_msg(stamp))
        self.image_pub.publish(_image_msg(stamp, _image(self.index)))
        self.index += 1
        return stamp

    def odometry_for(self, stamp_ns, timeout_s=30):
        """Wait for the Odometry of the frame last sent with ``stamp_ns``; return its record."""
        since = self._sent.get(stamp_ns, 0)
        return _until(lambda: [o for o in self.odometry[since:] if o[0] == stamp_ns], timeout_s,
                      f'an Odometry stamped {stamp_ns}')[0]

    def diagnostic(self, since, predicate, timeout_s=10, what='a diagnostics status'):
        return _until(lambda: next((d for d in self.diagnostics[since:] if predicate(d)), None),
                      timeout_s, what)

    def close(self):
        self.spinner.stop()
        self.node.destroy_node()
        self.io.destroy_node()
        rclpy.shutdown(context=self.context)


# --- bad input: one table over one node ---------------------------------------------------

def _unsupported_encoding(h):
    for _ in range(3):
        h.image_pub.publish(_image_msg(h.next_stamp(), encoding='32FC1'))


def _lying_encoding(h):
    for _ in range(3):  # says mono16 (2 bytes a pixel), holds mono8 bytes
        h.image_pub.publish(_image_msg(h.next_stamp(), encoding='mono16', step=2 * WIDTH,
                                       data=_image(0)[..., 0].tobytes()))


def _step_too_small(h):
    for _ in range(3):
        h.image_pub.publish(_image_msg(h.next_stamp(), step=3 * WIDTH - 3))


def _truncated_data(h):
    for _ in range(3):
        h.image_pub.publish(_image_msg(h.next_stamp(), data=_image(0).tobytes()[:3000]))


def _zero_sized(h):
    for _ in range(3):
        h.image_pub.publish(_image_msg(h.next_stamp(), height=0, width=0, step=0, data=b''))


def _image_size_changed(h):
    for _ in range(3):  # the image grows; the CameraInfo (sent with the good frames) does not
        h.image_pub.publish(_image_msg(h.next_stamp(), _image(0, 40, 120)))


def _camera_and_image_size_changed(h):
    camera = INTRINSICS.scaled(120, 40)
    for index in range(3):  # both change: a new camera, tracking restarts on it
        stamp = h.next_stamp()
        h.info_pub.publish(_info_msg(stamp, camera))
        h.image_pub.publish(_image_msg(stamp, _image(index, 40, 120)))


def _camera_info_zero_k(h):
    for _ in range(3):  # K and P all zero: unusable; the node keeps its last good model
        h.info_pub.publish(_info_msg(h.stamp_ns, k=[0.0] * 9, p=[0.0] * 12))


def _stamps_go_back(h):
    for _ in range(2):  # a 3-frame bag played in a loop twice: two restarts
        h.stamp_ns = FIRST_STAMP_NS - PERIOD_NS
        for _ in range(3):
            h.send_good()


def _stamp_jumps_forward(h):
    for _ in range(3):  # 60 s holes, far beyond input.max_gap_s = 5 s
        h.stamp_ns += 60 * 1_000_000_000
        h.send_good()


def _duplicate_stamp(h):
    for _ in range(3):
        h.image_pub.publish(_image_msg(h.stamp_ns, _image(h.index)))


# (case, send, log text, diagnostics level, diagnostics text, counter that must grow)
BAD_INPUT = [
    ('unsupported_encoding', _unsupported_encoding, "unsupported image encoding '32FC1'", WARN,
     'rejecting input: image rejected: unsupported', 'rejected'),
    ('lying_encoding', _lying_encoding, 'mono16 image data has 3072 bytes, fewer than', WARN,
     'rejecting input: image rejected: mono16', 'rejected'),
    ('step_smaller_than_row', _step_too_small, 'rgb8 image step 285 is smaller than width x',
     WARN, 'rejecting input: image rejected: rgb8 image step', 'rejected'),
    ('truncated_data', _truncated_data, 'rgb8 image data has 3000 bytes, fewer than', WARN,
     'rejecting input: image rejected: rgb8 image data', 'rejected'),
    ('zero_sized_image', _zero_sized, 'rgb8 image has zero size (0x0)', WARN,
     'rejecting input: image rejected: rgb8 image has zero size', 'rejected'),
    ('image_size_changed', _image_size_changed, 'image is 120x40 but camera_info is 96x32', WARN,
     'rejecting input: image rejected: image is 120x40', 'rejected'),
    ('camera_and_image_size_changed', _camera_and_image_size_changed, 'camera changed from',
     WARN, 'tracking restarted: camera changed', 'restarts'),
    ('camera_info_zero_k', _camera_info_zero_k, 'camera_info rejected: camera info has neither '
     'a usable K', WARN, 'rejecting input: camera_info rejected', 'rejected'),
    ('stamps_go_back', _stamps_go_back, 'stamp went back from', WARN,
     'tracking restarted: stamp went back', 'restarts'),
    ('stamp_jumps_forward', _stamp_jumps_forward, 'stamp jumped forward by 60.100 s', WARN,
     'tracking restarted: stamp jumped forward', 'restarts'),
    ('duplicate_stamp', _duplicate_stamp, 'repeated stamp', WARN,
     'rejecting input: frame rejected: repeated stamp', 'rejected'),
]


@pytest.fixture(scope='module')
def bad_input_node():
    harness = Harness()
    try:
        yield harness
    finally:
        harness.close()


def _counter(harness, name):
    if name == 'restarts':
        return harness.node.pipeline.session.restarts
    return getattr(harness.node.counters.snapshot(), name)


def _lines(harness, since, text):
    """Return the node's log lines (level, text, received) since ``since`` with ``text``."""
    return [entry for entry in harness.logs[since:] if text in entry[1]]


#: How long after the first line of a kind was seen any duplicate would have arrived.
DUPLICATE_GRACE_S = 0.5


def _first_line(harness, since, text) -> float:
    """Wait for a line with ``text`` (/rosout is asynchronous); return when it was seen."""
    _until(lambda: _lines(harness, since, text), 20, f'a log line with {text!r}')
    return time.monotonic()


def _lines_once_settled(harness, since, text, seen: float):
    """Return the lines with ``text`` once :data:`DUPLICATE_GRACE_S` passed since ``seen``."""
    time.sleep(max(0.0, seen + DUPLICATE_GRACE_S - time.monotonic()))
    return _lines(harness, since, text)


def _logged_lines(harness, since, text):
    """Wait for a line with ``text``, then for any duplicate."""
    return _lines_once_settled(harness, since, text, _first_line(harness, since, text))


@pytest.mark.parametrize('send,log_text,level,diag_text,counter',
                         [case[1:] for case in BAD_INPUT], ids=[case[0] for case in BAD_INPUT])
def test_bad_input_one_line_a_status_and_good_frames_go_on(bad_input_node, send, log_text,
                                                           level, diag_text, counter):
    h = bad_input_node
    h.odometry_for(h.send_good())  # tracking before the bad input
    logs, diagnostics, before = len(h.logs), len(h.diagnostics), _counter(h, counter)
    send(h)
    _until(lambda: log_text in h.node.counters.snapshot().last_problem, 20,
           f'last_problem {log_text!r}')
    assert _counter(h, counter) > before
    good = h.send_good()
    assert h.odometry_for(good)[1], 'the Odometry after the bad input is not finite'
    status = h.diagnostic(diagnostics, lambda d: diag_text in d[1], what=repr(diag_text))
    assert status[0] == level, status
    assert log_text in status[2]['last_problem']
    seen = _first_line(h, logs, log_text)
    assert all(finite for _, finite, _ in h.odometry), 'a non-finite Odometry was published'
    assert h.node.worker.thread.is_alive()
    # Good frames alone bring the status back to OK (meanwhile any duplicate line arrives).
    for _ in range(3):
        h.odometry_for(h.send_good())
    since = len(h.diagnostics)
    h.diagnostic(since, lambda d: d[1] in RUNNING, what='no problem reported again')
    lines = _lines_once_settled(h, logs, log_text, seen)
    assert len(lines) == 1, f'{len(lines)} log lines for {log_text!r}: {lines}'
    assert lines[0][0] == LOG_WARN


def test_frames_wait_for_camera_info_then_all_go_through():
    h = Harness()
    try:
        stamps = []
        for index in range(5):  # no CameraInfo yet
            stamps.append(h.next_stamp())
            h.image_pub.publish(_image_msg(stamps[-1], _image(index)))
        status = h.diagnostic(0, lambda d: d[1] == 'waiting for camera_info',
                              what='waiting for camera_info')
        assert status[0] == WARN and status[2]['processed'] == '0'
        lines = _logged_lines(h, 0, 'no camera_info received yet')
        assert not h.odometry
        assert len(lines) == 1, lines  # five images, one (throttled) line
        assert 'camera_info' in lines[0][1]
        h.info_pub.publish(_info_msg(stamps[0]))
        for stamp in stamps:
            assert h.odometry_for(stamp)[1]
        assert [o[0] for o in h.odometry] == stamps
    finally:
        h.close()


def test_compressed_images_that_do_not_decode():
    h = Harness({'image_transport': 'compressed'})
    try:
        def good():
            stamp = h.next_stamp()
            h.info_pub.publish(_info_msg(stamp))
            h._sent[stamp] = len(h.odometry)
            h.compressed_pub.publish(_compressed_msg(stamp, _jpeg(_image(h.index))))
            h.index += 1
            return stamp

        garbage = b'\xff\xd8\xff\xe0 not really a jpeg' * 20
        cut = _jpeg(_image(0))[:200]
        # (messages (data, format), text): garbage and a cut JPEG are one kind of problem
        cases = [([(garbage, 'jpeg'), (cut, 'jpeg')] * 3, 'could not be decoded'),
                 ([(b'', 'jpeg')] * 3, 'has no data'),
                 ([(_jpeg(_image(0)), 'compressedDepth png')] * 3,
                  'compressedDepth is not decoded')]
        for messages, text in cases:
            h.odometry_for(good())
            logs, diagnostics = len(h.logs), len(h.diagnostics)
            rejected = h.node.counters.snapshot().rejected
            for data, image_format in messages:
                h.compressed_pub.publish(_compressed_msg(h.next_stamp(), data, image_format))
            _until(lambda: h.node.counters.snapshot().rejected >= rejected + len(messages), 20,
                   f'{len(messages)} x {text!r}')
            assert text in h.node.counters.snapshot().last_problem
            assert h.odometry_for(good())[1]
            status = h.diagnostic(diagnostics, lambda d: text in d[1], what=repr(text))
            assert status[0] == WARN and status[1].startswith('rejecting input: ')
            assert len(_logged_lines(h, logs, text)) == 1, h.logs[logs:]
        assert h.node.worker.thread.is_alive()
    finally:
        h.close()


# --- faults -------------------------------------------------------------------------------

class _Faulty(torch.nn.Module):
    """Wrap a network; while ``mode`` is set, every call fails that way."""

    def __init__(self, network):
        super().__init__()
        self.network = network
        self.mode = None
        self.sleep_s = 0.0

    def forward(self, x):
        mode = self.mode
        if mode == 'raise':
            raise RuntimeError('injected fault inside the network')
        if mode == 'oom':
            raise torch.cuda.OutOfMemoryError('CUDA out of memory. Tried to allocate 2.00 GiB')
        if mode == 'sleep':
            time.sleep(self.sleep_s)
        y = self.network(x)
        if mode == 'nan':
            return torch.full_like(y, float('nan'))
        if mode == 'inf':
            return torch.full_like(y, float('inf'))
        return y


@pytest.fixture(scope='module')
def faulty_node():
    torch.manual_seed(0)
    depth, egomotion = build_networks(MODEL)
    networks = (_Faulty(depth), _Faulty(egomotion))
    harness = Harness({'diagnostics.stall_s': 1.0}, networks=networks)
    harness.faulty = networks
    harness.logged_at = {}  # log text -> when this node's line of that kind arrived
    try:
        yield harness
    finally:
        harness.close()


# (case, network index, mode, log text, diagnostics text, counter)
# NaN and Inf log one kind of line: the other cases run between them (the throttle wait).
FAULTS = [
    ('nan_depth', 0, 'nan', 'non-finite output: not published, tracker reset',
     'error: non-finite output', 'failed'),
    ('exception', 0, 'raise', 'tracker failed (RuntimeError: injected fault',
     'error: tracker failed', 'failed'),
    ('gpu_out_of_memory', 0, 'oom', 'tracker failed (out of GPU memory: CUDA out of memory',
     'error: out of memory', 'out_of_memory'),
    ('inf_pose', 1, 'inf', 'non-finite output: not published, tracker reset',
     'error: non-finite output', 'failed'),
]


@pytest.mark.parametrize('network,mode,log_text,diag_text,counter',
                         [case[1:] for case in FAULTS], ids=[case[0] for case in FAULTS])
def test_faults_are_reported_never_published_and_tracking_goes_on(faulty_node, network, mode,
                                                                  log_text, diag_text,
                                                                  counter):
    h = faulty_node
    # A fault of a kind the node logged less than PROBLEM_LOG_PERIOD_S ago would be throttled,
    # and this one must log a line of its own: wait out that kind's period (only its own, from
    # when the node logged it, no later than it arrived here).
    logged_by = h.logged_at.get(log_text)
    if logged_by is not None:
        time.sleep(max(0.0, logged_by + PROBLEM_LOG_PERIOD_S + 0.2 - time.monotonic()))
    for _ in range(2):  # tracking (so the egomotion network runs on the faulty frame)
        h.odometry_for(h.send_good())
    logs, diagnostics = len(h.logs), len(h.diagnostics)
    before, restarts = _counter(h, counter), h.node.pipeline.session.restarts
    published = len(h.odometry)
    h.faulty[network].mode = mode
    try:
        bad = h.send_good()
        _until(lambda: _counter(h, counter) > before, 30, f'{counter} to grow')
    finally:
        h.faulty[network].mode = None
    assert h.node.pipeline.session.restarts > restarts, 'the tracker was not reset'
    good = h.send_good()
    assert h.odometry_for(good)[1]
    assert bad not in [o[0] for o in h.odometry[published:]], 'the failed frame was published'
    assert all(finite for _, finite, _ in h.odometry), 'a non-finite Odometry was published'
    # ERROR with the problem, as the state ('error: ...') or, once a good frame followed
    # within the same report period, as 'frames failed: ...'.
    status = h.diagnostic(diagnostics, lambda d: d[0] == ERROR and log_text in d[1],
                          what=repr(log_text))
    assert status[1].startswith((diag_text, 'frames failed: ')), status
    if mode == 'oom':
        assert int(status[2]['out_of_memory']) >= 1
    seen = _first_line(h, logs, log_text)
    assert h.node.worker.thread.is_alive()
    for _ in range(2):  # meanwhile any duplicate line arrives
        h.odometry_for(h.send_good())
    since = len(h.diagnostics)
    h.diagnostic(since, lambda d: d[1] in RUNNING, what='no problem reported again')
    lines = _lines_once_settled(h, logs, log_text, seen)
    assert len(lines) == 1 and lines[0][0] == LOG_ERROR, h.logs[logs:]
    h.logged_at[log_text] = lines[0][2]


def test_a_stalled_worker_is_reported(faulty_node):
    h = faulty_node
    h.odometry_for(h.send_good())
    diagnostics = len(h.diagnostics)
    h.faulty[0].mode, h.faulty[0].sleep_s = 'sleep', 3.0
    try:
        slow = h.send_good()
        status = h.diagnostic(diagnostics, lambda d: 'worker stalled' in d[1],
                              what='worker stalled')
        assert status[0] == ERROR and float(status[2]['worker_busy_s']) >= 1.0
        h.faulty[0].mode = None
        assert h.odometry_for(slow)[1]  # the slow frame still finishes
    finally:
        h.faulty[0].mode = None
    h.odometry_for(h.send_good())
    since = len(h.diagnostics)
    status = h.diagnostic(since, lambda d: d[1] in RUNNING, what='no stall reported')
    assert float(status[2]['worker_busy_s']) < 1.0


# --- the node as a process ------------------------------------------------------------------

@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp('model') / 'tiny.pt'
    save_checkpoint(path, Config(model=MODEL), *build_networks(MODEL),
                    metadata={'what': 'random weights for reliability tests'})
    return str(path)


#: case -> (parameters file, what the refusal must name)
MALFORMED_PARAMS = {
    'unclosed_yaml': ('/**:\n  ros__parameters:\n    queue: {mode: [all\n', 'parameters file'),
    'not_a_mapping': ('/**:\n  ros__parameters:\n    - just\n    - a list\n', 'parameters file'),
    'wrong_type': ('/**:\n  ros__parameters:\n    egomotion:\n      iterations: many\n',
                   'egomotion.iterations'),
    'bad_value': ('/**:\n  ros__parameters:\n    queue:\n      mode: sometimes\n', 'queue.mode'),
}


class _WritesMarker:
    """Unpickling this would create ``marker`` (a stand-in for running any code)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, 'w'))


@pytest.fixture(scope='module')
def refused_starts(checkpoint, tmp_path_factory):
    """Start every ``vo_node`` the tests below expect to refuse to start, side by side.

    Independent processes that stop at start-up: together they take about the time of the
    slowest pair on two cores instead of the sum. Returns ``({case: (returncode, stdout,
    stderr)}, the malicious checkpoint's marker path, that checkpoint's path)``.
    """
    folder = tmp_path_factory.mktemp('refused')
    commands = {}
    for case, (content, _) in MALFORMED_PARAMS.items():
        params = folder / f'{case}.yaml'
        params.write_text(content)
        commands[case] = ['--params-file', str(params), '-p', f'model_path:={checkpoint}']
    commands['missing_params_file'] = ['--params-file', str(folder / 'missing.yaml')]
    marker, evil = folder / 'marker', folder / 'evil.pt'
    torch.save({'format': 'tcsfm_ros.checkpoint', 'payload': _WritesMarker(marker)}, evil)
    commands['malicious_checkpoint'] = ['-p', f'model_path:={evil}']
    ends = run_side_by_side({case: [VO_NODE, '--ros-args', *arguments]
                             for case, arguments in commands.items()})
    return ends, marker, evil


@pytest.mark.parametrize('case', list(MALFORMED_PARAMS))
def test_malformed_params_file_is_a_clear_startup_error(refused_starts, case):
    returncode, stdout, stderr = refused_starts[0][case]
    expected = MALFORMED_PARAMS[case][1]
    assert returncode == 1, stdout + stderr
    assert 'vo_node: cannot start' in stderr and expected in stderr, stderr
    assert 'Traceback' not in stderr, stderr


def test_missing_params_file_is_a_clear_startup_error(refused_starts):
    returncode, _, stderr = refused_starts[0]['missing_params_file']
    assert returncode == 1
    assert 'vo_node: cannot start' in stderr and 'Traceback' not in stderr


def test_node_refuses_a_malicious_checkpoint_without_running_it(refused_starts):
    ends, marker, path = refused_starts
    returncode, _, stderr = ends['malicious_checkpoint']
    assert returncode == 1
    assert str(path) in stderr and 'refused for safety' in stderr, stderr
    assert not marker.exists(), 'loading the checkpoint ran its payload'


def test_without_model_path_the_node_says_it_runs_the_synthetic_model():
    # The shipped model is the default; a robot must not take it for a model of its camera.
    process = subprocess.Popen([VO_NODE], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    output = []
    reader = threading.Thread(target=lambda: output.extend(process.stdout), daemon=True)
    reader.start()
    try:
        _until(lambda: any('tracking on' in line for line in output) or
               process.poll() is not None, 60, 'the node to start tracking')
        assert process.poll() is None, ''.join(output)
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
        reader.join(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    text = ''.join(output)
    assert process.returncode == 0, text
    assert 'Traceback' not in text and 'never retrieved' not in text, text
    warning = [line for line in output if 'model_path not set' in line]
    assert len(warning) == 1 and '[WARN]' in warning[0], text
    assert 'tcsfm_synthetic.pt' in warning[0] and 'synthetic images only' in warning[0]
    assert 'model_preset:=authors_kitti' in warning[0]


def test_sigterm_while_a_frame_is_in_hand_shuts_down_cleanly(checkpoint):
    # Per-frame fine-tuning makes one frame take far longer than 5 s: SIGTERM lands inside it.
    process = subprocess.Popen(
        [VO_NODE, '--ros-args', '-p', f'model_path:={checkpoint}', '-p', 'queue.mode:=all',
         '-p', 'pft.mode:=per_frame', '-p', 'pft.epochs:=2000', '-p', 'scale.mode:=fixed',
         '-p', 'diagnostics.period_s:=0.2'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    io = rclpy.create_node('camera', context=context)
    busy = []
    io.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda msg: busy.extend(float(kv.value) for s in msg.status for kv in s.values
                                if kv.key == 'worker_busy_s'), 10)
    odometry = []
    io.create_subscription(Odometry, 'odom', odometry.append, RELIABLE)
    image_pub = io.create_publisher(Image, 'image', RELIABLE)
    info_pub = io.create_publisher(CameraInfo, 'camera_info', RELIABLE)
    spinner = Spinner(context, [io]).start()
    try:
        _until(lambda: image_pub.get_subscription_count() or process.poll() is not None, 60,
               'the node to subscribe')
        assert process.poll() is None, process.stdout.read()
        time.sleep(0.5)
        # The process's model is 32x96 too; the node resizes whatever it gets.
        info_pub.publish(_info_msg(FIRST_STAMP_NS))
        for index in range(4):
            stamp = FIRST_STAMP_NS + index * PERIOD_NS
            info_pub.publish(_info_msg(stamp))
            image_pub.publish(_image_msg(stamp, _image(index)))
        # The second frame (the first with a source) fine-tunes: wait until it is in hand.
        _until(lambda: busy and busy[-1] >= 0.5, 60, 'a frame in hand for 0.5 s')
        started = time.monotonic()
        process.send_signal(signal.SIGTERM)
        output, _ = process.communicate(timeout=30)
        assert process.returncode == 0, output
        assert time.monotonic() - started < 15, f'took {time.monotonic() - started:.1f} s'
        assert 'Traceback' not in output and 'terminate called' not in output, output
        assert 'never retrieved' not in output, output  # no callback left to fail at shutdown
        # The frame in hand (2,000 fine-tuning epochs) outlived the 5 s wait: abandoned.
        assert 'abandoning it' in output, output
        assert len(odometry) < 4, 'every frame finished before SIGTERM: not mid-frame'
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
        spinner.stop()
        io.destroy_node()
        rclpy.shutdown(context=context)


# --- long run ---------------------------------------------------------------------------------

# 5,000 in CI; TCSFM_SOAK_FRAMES changes it for a quick local look (memory is then compared
# between frame N/5 and N, latency between frames N/10..N/5 and the last N/10).
SOAK_FRAMES = int(os.environ.get('TCSFM_SOAK_FRAMES', '5000'))
BAD_EVERY = 500  # every 500th frame is followed by a truncated image and a duplicate stamp


def _rss_mb() -> float:
    with open('/proc/self/status', encoding='ascii') as handle:
        for line in handle:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise AssertionError('no VmRSS in /proc/self/status')


def _soak_messages(count):
    """Yield ``(stamp_ns, kind, image)``: ``count`` good frames and the bad ones between."""
    stamp = FIRST_STAMP_NS
    for index in range(count):
        yield stamp, 'good', _image(index)
        if index % BAD_EVERY == BAD_EVERY - 1:
            yield stamp + PERIOD_NS // 2, 'truncated', None
            yield stamp, 'duplicate', _image(index)
        stamp += PERIOD_NS


# The soak runs the package's real default, ``inference.backend: auto`` (openvino where it is
# installed, as on a robot; torch elsewhere): with the tiny model that tracks about twice as
# fast as the suite's torch pin (test/conftest.py).
@pytest.mark.slow
@pytest.mark.auto_backend
def test_soak_5000_frames_memory_path_and_latency_stay_bounded(tmp_path):
    path_max = 50
    h = Harness({'path.max_length': path_max}, keep=False)
    sent_at, latencies, rss = {}, [], {}
    arrived = threading.Semaphore(0)

    def on_odometry(stamp_ns):
        latencies.append(time.monotonic() - sent_at.pop(stamp_ns))
        arrived.release()
        if h.odometry_count in (SOAK_FRAMES // 5, SOAK_FRAMES):
            rss[h.odometry_count] = _rss_mb()
        if h.odometry_count % 500 == 0:
            print(f'soak: {h.odometry_count} frames, {time.monotonic() - started:.0f} s',
                  file=sys.stderr)

    h.on_odometry = on_odometry
    window = 4  # frames in flight: latency measures the node, not a backlog
    in_flight = 0
    started = time.monotonic()
    try:
        h.info_pub.publish(_info_msg(FIRST_STAMP_NS))
        for stamp, kind, image in _soak_messages(SOAK_FRAMES):
            if kind == 'truncated':
                h.image_pub.publish(_image_msg(stamp, data=b'\x00' * 100))
                continue
            if kind == 'duplicate':
                h.image_pub.publish(_image_msg(stamp, image))
                continue
            while in_flight >= window:
                assert arrived.acquire(timeout=30), f'no Odometry for 30 s at {stamp}'
                in_flight -= 1
            sent_at[stamp] = time.monotonic()
            h.info_pub.publish(_info_msg(stamp))
            h.image_pub.publish(_image_msg(stamp, image))
            in_flight += 1
        _until(lambda: h.odometry_count >= SOAK_FRAMES, 60, f'{SOAK_FRAMES} Odometry')
        elapsed = time.monotonic() - started
        time.sleep(0.5)
        counters = h.node.counters.snapshot()
        assert h.odometry_count == SOAK_FRAMES and counters.processed == SOAK_FRAMES
        assert counters.rejected == 2 * (SOAK_FRAMES // BAD_EVERY)  # and nothing else
        assert counters.dropped == 0 and counters.failed == 0
        assert not h.odometry, 'a non-finite Odometry was published'
        first = SOAK_FRAMES // 5
        growth = rss[SOAK_FRAMES] - rss[first]
        early = float(np.median(latencies[SOAK_FRAMES // 10:first]))
        late = float(np.median(latencies[-(SOAK_FRAMES // 10):]))
        report = (f'{SOAK_FRAMES} frames in {elapsed:.0f} s; RSS {rss[first]:.1f} MB at frame '
                  f'{first}, {rss[SOAK_FRAMES]:.1f} MB at frame {SOAK_FRAMES} ({growth:+.1f} '
                  f'MB); median latency {1e3 * early:.1f} ms (frames {SOAK_FRAMES // 10}-'
                  f'{first}), {1e3 * late:.1f} ms (last {SOAK_FRAMES // 10})')
        print(report)
        (Path(os.environ.get('TCSFM_SOAK_REPORT', tmp_path / 'soak.txt'))).write_text(
            report + '\n')
        assert growth <= 50.0, report
        assert h.max_path_length == path_max and h.last_path_length == path_max
        assert late <= 2.0 * early + 0.005, report
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.auto_backend
def test_replay_of_the_soak_input_accounts_for_every_message(tmp_path):
    """The same input as a bag: every message is one pose or one gap with its reason."""
    bag = tmp_path / 'soak'
    count = 0
    with BagWriter(bag) as writer:
        for stamp, kind, image in _soak_messages(SOAK_FRAMES):
            writer.write_camera_info('/camera/camera_info', stamp, 'camera_optical_frame',
                                     INTRINSICS)
            if kind == 'truncated':
                msg = writer.types['sensor_msgs/msg/Image'](
                    header=writer.header(stamp, 'camera_optical_frame'), height=HEIGHT,
                    width=WIDTH, encoding='rgb8', is_bigendian=0, step=3 * WIDTH,
                    data=np.zeros(100, np.uint8))
                writer.write('/camera/image_raw', 'sensor_msgs/msg/Image', msg, stamp)
            else:
                writer.write_image('/camera/image_raw', stamp, 'camera_optical_frame', image,
                                   'rgb8')
            count += 1
    torch.manual_seed(0)
    result = replay(bag, tmp_path / 'out', networks=build_networks(MODEL),
                    config=Config(model=MODEL),
                    overrides={'egomotion.iterations': 1, 'scale.mode': 'fixed'},
                    device='cpu', progress=False, path_max_length=50, preview_every=0,
                    video=False)
    records = result.frames
    assert len(records) == count == SOAK_FRAMES + 2 * (SOAK_FRAMES // BAD_EVERY)
    assert [r.index for r in records] == list(range(count))
    assert len(result.tracked) == SOAK_FRAMES
    gaps = result.gaps
    assert len(gaps) == 2 * (SOAK_FRAMES // BAD_EVERY)
    assert all(g.status == 'gap' and g.reason for g in gaps)
    assert sum('fewer than step x height' in g.reason for g in gaps) == len(gaps) // 2
    assert sum('repeated stamp' in g.reason for g in gaps) == len(gaps) // 2
    rows = (tmp_path / 'out' / 'frames.csv').read_text().splitlines()[1:]
    assert len(rows) == count
