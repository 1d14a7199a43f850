"""``vo_node``: the tracker behind a thin ROS 2 shell.

The image callback only converts and enqueues; a worker thread runs
:class:`tcsfm_ros.core.tracker.Tracker` and publishes, stamped with the input image's stamp:
``odom`` (nav_msgs/Odometry, ``odom`` -> ``base_link``), ``depth/image`` (32FC1 m, REP-118) and
``depth/camera_info``, ``path``, optionally ``depth/points``, TF when tf2_ros is importable, and
``/diagnostics``. Service ``~/reset`` restarts tracking without a jump in the published pose.
"""

from collections import deque
import os
import re
import signal
import sys
import threading
import time
from typing import Optional

import cv2
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry, Path
import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_srvs.srv import Trigger
import torch

from tcsfm_ros.core.checkpoint import CheckpointError, load_checkpoint
from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.core.device import select_device as core_select_device
from tcsfm_ros.core.session import FAILED, NON_FINITE, REJECTED, SKIPPED, TrackingSession
from tcsfm_ros.core.tracker import Tracker
from tcsfm_ros.ros import conversions
from tcsfm_ros.ros.params import build_config, build_node_parameters, default_parameters
from tcsfm_ros.shipped_model import find_shipped_model, no_model_message

try:  # tf2_ros is not in the PyPI wheels; a full ROS install has it
    from tf2_ros import TransformBroadcaster
except ImportError:  # pragma: no cover - depends on the installation
    TransformBroadcaster = None


#: Images an ``all``-mode node holds while no CameraInfo has arrived (``latest``: queue.size).
WAITING_FOR_CAMERA_INFO = 100


class StartupError(RuntimeError):
    """The node cannot start; the message says which parameter or file is at fault."""


def select_device(name: str) -> torch.device:
    """Resolve ``auto|cpu|cuda|cuda:N``; a CUDA request without CUDA is a startup error."""
    try:
        return core_select_device(name)
    except ValueError as error:
        raise StartupError(f'device: {error}') from None


class _Counters:
    def __init__(self):
        self.received = 0
        self.processed = 0
        self.dropped = 0
        self.rejected = 0
        self.failed = 0          # the tracker raised (out of memory included) or non-finite
        self.out_of_memory = 0
        self.latencies_ms = deque(maxlen=200)
        self.last_problem = ''


PROBLEM_LOG_PERIOD_S = 5.0  # one log line per kind of problem per this many seconds


class _ProblemLog:
    """Throttle log lines per kind of problem (the message with its numbers masked).

    rclpy throttles per call site, so two different problems arriving within the period would
    share one line; this keeps one line per kind and counts what it suppressed.
    """

    def __init__(self, period_s: float = PROBLEM_LOG_PERIOD_S):
        self.period_s = period_s
        self._last = {}  # kind -> (monotonic time logged, suppressed since)

    def admit(self, message: str):
        """Return None to stay silent, else how many like it were suppressed before it."""
        kind = re.sub(r'\d+(\.\d+)?', '#', message)[:160]
        now = time.monotonic()
        logged, suppressed = self._last.get(kind, (None, 0))
        if logged is not None and now - logged < self.period_s:
            self._last[kind] = (logged, suppressed + 1)
            return None
        if len(self._last) > 256:  # bounded however many kinds a stream invents
            self._last.clear()
        self._last[kind] = (now, 0)
        return suppressed


class VoNode(Node):
    """Monocular visual odometry node (see the module docstring for its interface)."""

    def __init__(self, networks=None, model_config: Optional[Config] = None, **node_kwargs):
        """Declare parameters, load the model, start the worker.

        ``networks`` and ``model_config`` inject networks instead of loading ``model_path``
        (tests and embedding use this); otherwise the checkpoint provides both.
        """
        super().__init__('vo_node', **node_kwargs)
        defaults = default_parameters()
        for name, value in defaults.items():
            try:
                self.declare_parameter(name, value)
            except (InvalidParameterTypeException, InvalidParameterValueException) as error:
                raise StartupError(f'{name}: {error} (the default is {value!r})') from None
        values = {name: self.get_parameter(name).value for name in defaults}
        try:
            self.params = build_node_parameters(values)
            if networks is None:
                networks, model_config = self._load_model()
            self.config = build_config(values, model_config or Config())
        except (ConfigError, CheckpointError) as error:
            raise StartupError(str(error)) from None
        self.device = select_device(self.params.device)
        self.tracker = Tracker(self.config, networks, self.device)
        self._session = TrackingSession(self.tracker)

        if self.params.queue_mode == 'all':
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                             reliability=ReliabilityPolicy.RELIABLE)
        else:
            qos = qos_profile_sensor_data
        self._camera_model = None
        self._camera_info_key = None
        # Images received before any CameraInfo (callbacks share the node's mutually
        # exclusive default group, so this needs no lock).
        self._waiting = deque(maxlen=WAITING_FOR_CAMERA_INFO if self.params.queue_mode == 'all'
                              else self.params.queue_size)
        self.create_subscription(CameraInfo, 'camera_info', self._on_camera_info, qos)
        if self.params.image_transport == 'compressed':
            self.create_subscription(CompressedImage, 'image/compressed', self._on_image, qos)
        else:
            self.create_subscription(Image, 'image', self._on_image, qos)
        out_qos = QoSProfile(depth=10) if self.params.queue_mode == 'latest' else QoSProfile(
            history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        self._odom_pub = self.create_publisher(Odometry, 'odom', out_qos)
        self._depth_pub = self.create_publisher(Image, 'depth/image', out_qos)
        self._depth_info_pub = self.create_publisher(CameraInfo, 'depth/camera_info', out_qos)
        self._path_pub = self.create_publisher(Path, 'path', out_qos)
        self._points_pub = self.create_publisher(PointCloud2, 'depth/points', out_qos) \
            if self.params.publish_points else None
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._tf = TransformBroadcaster(self) \
            if TransformBroadcaster is not None and self.params.publish_tf else None
        self.create_service(Trigger, '~/reset', self._on_reset)

        self._path = deque(maxlen=self.params.path_max_length)
        self._state = 'waiting for camera_info'
        self._counters = _Counters()
        bound = self.params.queue_size if self.params.queue_mode == 'latest' else None
        self._queue = deque(maxlen=bound)
        self._condition = threading.Condition()
        self._reset_requested = False
        self._stopping = False
        self._busy_since = None
        self._worker = threading.Thread(target=self._work, name='vo_worker', daemon=True)
        self._worker.start()
        self._problems = _ProblemLog()
        self._last_restart = ''
        self._diag_window = (time.monotonic(), 0, 0, 0, 0, 0)
        self.create_timer(self.params.diagnostics_period_s, self._publish_diagnostics)
        self.get_logger().info(f'tracking on {self.device} '
                               f'({self.config.egomotion.iterations} egomotion passes, '
                               f'pft {self.config.pft.mode.value}, scale '
                               f'{self.config.scale.mode.value}, queue {self.params.queue_mode})')

    # -- start-up -----------------------------------------------------------------------
    def _load_model(self):
        path = self.params.model_path
        if not path:
            found = find_shipped_model()
            if found is None:
                raise StartupError(f'model_path: not set, and {no_model_message()}')
            path = str(found)
            # The default must not pass for a model of the robot's camera: say what it is.
            self.get_logger().warning(
                f'model_path not set: using the shipped model {path}, trained on synthetic '
                'images only (for the demo and tests); it gives no usable odometry or depth on '
                'a real camera. Set model_path to a model trained on your camera (tcsfm train) '
                "or the authors' best_model.pt with model_preset:=authors_kitti")
        checkpoint = load_checkpoint(path, self.params.model_preset or None)
        self.get_logger().info(f'model {path} ({checkpoint.metadata.get("source_format")})')
        return checkpoint.networks('cpu'), checkpoint.config

    # -- callbacks: convert and enqueue ---------------------------------------------------
    def _on_camera_info(self, msg: CameraInfo):
        key = (tuple(msg.k), tuple(msg.p), tuple(msg.d), msg.distortion_model, msg.width,
               msg.height)
        if key == self._camera_info_key:  # unchanged: keep the cached model (and its maps)
            return
        try:
            self._camera_model = conversions.camera_model(msg)
            self._camera_info_key = key
        except ValueError as error:
            self._counters.rejected += 1
            self._report(f'camera_info rejected: {error}')
            return
        while self._waiting:  # images that arrived before the first CameraInfo, in order
            self._accept_image(*self._waiting.popleft())

    def _on_image(self, msg):
        self._counters.received += 1
        self._accept_image(msg, time.monotonic())

    def _accept_image(self, msg, received):
        camera = self._camera_model
        if camera is None:  # hold it (bounded) until the first CameraInfo arrives
            if len(self._waiting) == self._waiting.maxlen:
                self._counters.dropped += 1
            self._waiting.append((msg, received))
            self._counters.last_problem = 'no camera_info received yet'
            self.get_logger().warning(f'image held: no camera_info received yet on '
                                      f'{self.resolve_topic_name("camera_info")} (keeping the '
                                      f'last {self._waiting.maxlen} images until it arrives)',
                                      throttle_duration_sec=5.0)
            return
        try:
            image = camera.undistort(conversions.image_to_array(msg))
        except ValueError as error:
            self._counters.rejected += 1
            self._report(f'image rejected: {error}')
            return
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self._condition:
            if self._queue.maxlen is not None and len(self._queue) == self._queue.maxlen:
                self._counters.dropped += 1
            self._queue.append((stamp_ns, msg.header, image, camera.intrinsics, received))
            self._condition.notify()

    def _on_reset(self, request, response):
        with self._condition:
            self._reset_requested = True
            self._condition.notify()
        response.success = True
        response.message = 'tracking restarts at the next frame; the pose continues from ' \
                           'the last published one'
        return response

    # -- worker: track and publish ------------------------------------------------------
    def _work(self):
        while True:
            with self._condition:
                while not self._queue and not self._stopping and not self._reset_requested:
                    self._condition.wait(0.5)
                if self._stopping:
                    return
                if self._reset_requested:
                    self._reset_requested = False
                    self._restart('reset requested')
                if not self._queue:
                    continue
                stamp_ns, header, image, intrinsics, received = self._queue.popleft()
            self._busy_since = time.monotonic()
            try:
                self._process(stamp_ns, header, image, intrinsics, received)
            except Exception as error:  # noqa: B902 - a bad frame must not kill the node
                self._counters.failed += 1
                self._state = 'error: frame failed'
                self._report(f'frame at {stamp_ns} ns failed: {type(error).__name__}: {error}',
                             'error')
            finally:
                self._busy_since = None

    def _restart(self, reason: str):
        """Restart the tracker; the next pose continues from the last published one."""
        self._session.restart()
        self._last_restart = reason
        self.get_logger().info(f'tracking restarted: {reason}')

    def _report(self, message: str, level: str = 'warning'):
        """Record ``message`` as the last problem and log it, one line per kind per 5 s."""
        self._counters.last_problem = message
        suppressed = self._problems.admit(message)
        if suppressed is None:
            return
        if suppressed:
            message += f' ({suppressed} more like it in the last {PROBLEM_LOG_PERIOD_S:g} s)'
        getattr(self.get_logger(), level)(message)

    def _process(self, stamp_ns, header, image, intrinsics, received):
        step = self._session.track(stamp_ns, image, intrinsics)
        if step.restarted:
            self._last_restart = step.restarted
            self._report(f'{step.restarted}: restarting tracking')
        if step.status == REJECTED:
            self._counters.rejected += 1
            self._report(f'frame rejected: {step.reason}')
            return
        if step.status == SKIPPED:  # input.stride skipped it
            return
        if step.status in (NON_FINITE, FAILED):
            self._counters.failed += 1
            self._counters.out_of_memory += int(step.out_of_memory)
            self._state = 'error: out of memory' if step.out_of_memory else \
                f'error: {"non-finite output" if step.status == NON_FINITE else "tracker failed"}'
            self._report(f'frame at {stamp_ns} ns: {step.reason}', 'error')
            return
        if self._stopping:  # shutting down: the publishers may be gone
            return
        if step.estimate.stamp_ns != stamp_ns:  # a centred window finished the previous frame
            header = type(header)(frame_id=header.frame_id)
            header.stamp.sec, header.stamp.nanosec = divmod(step.estimate.stamp_ns,
                                                            1_000_000_000)
        self._publish(header, step.estimate, step.odom_T_base, step.previous_odom_T_base,
                      step.dt_s)
        self._counters.processed += 1
        self._counters.latencies_ms.append(1e3 * (time.monotonic() - received))

    def _publish(self, header, estimate, odom_T_base, previous, dt_s):
        odom_header = type(header)()
        odom_header.stamp = header.stamp
        odom_header.frame_id = self.params.odom_frame
        odometry, lost = conversions.odometry_message(
            odom_header, self.params.base_frame, odom_T_base, previous, dt_s, estimate.quality,
            self.params.lost_quality)
        self._state = 'lost' if lost and estimate.index > 0 else 'tracking'
        self._odom_pub.publish(odometry)
        self._scale = (estimate.scale, estimate.scale_source)
        if self._tf is not None:
            self._tf.sendTransform(conversions.transform_stamped(
                odom_header, self.params.base_frame, odom_T_base))
        self._path.append(conversions.pose_stamped(odom_header, odom_T_base))
        path = Path()
        path.header = odom_header
        path.poses = list(self._path)
        self._path_pub.publish(path)

        depth, intrinsics = estimate.depth, estimate.intrinsics
        if self.params.depth_resolution == 'input':
            camera = self._camera_model.intrinsics
            depth = cv2.resize(depth, (camera.width, camera.height),
                               interpolation=cv2.INTER_NEAREST)
            intrinsics = camera if not self.config.input.crop else intrinsics.scaled(
                camera.width, camera.height)
        max_range = self.config.model.max_depth * estimate.scale * 0.999
        depth_header = type(header)()
        depth_header.stamp = header.stamp
        depth_header.frame_id = header.frame_id
        self._depth_pub.publish(conversions.depth_message(depth_header, depth, max_range))
        self._depth_info_pub.publish(conversions.camera_info_message(depth_header, intrinsics))
        if self._points_pub is not None:
            self._points_pub.publish(conversions.point_cloud_message(
                depth_header, np.where(depth < max_range, depth, np.nan), intrinsics,
                self.params.points_decimation))

    # -- diagnostics ----------------------------------------------------------------------
    def _publish_diagnostics(self):
        now = time.monotonic()
        start, received0, processed0, rejected0, failed0, restarts0 = self._diag_window
        period = max(now - start, 1e-6)
        counters = self._counters
        fps_in = (counters.received - received0) / period
        fps_out = (counters.processed - processed0) / period
        restarts = self._session.restarts
        self._diag_window = (now, counters.received, counters.processed, counters.rejected,
                             counters.failed, restarts)
        latency = float(np.median(counters.latencies_ms)) if counters.latencies_ms else 0.0
        busy = self._busy_since
        stalled_s = now - busy if busy is not None else 0.0
        status = DiagnosticStatus()
        # The full name: two nodes (two cameras, two namespaces) must not look like one.
        status.name = f'{self.get_fully_qualified_name()}: visual odometry'
        status.hardware_id = str(self.device)
        # Problems since the last report count even if good frames followed them.
        if not self._worker.is_alive() and not self._stopping:
            status.level, status.message = DiagnosticStatus.ERROR, 'worker thread died'
        elif stalled_s > self.params.diagnostics_stall_s:
            status.level = DiagnosticStatus.ERROR
            status.message = f'worker stalled: one frame for {stalled_s:.1f} s'
        elif self._state.startswith('error') or counters.failed > failed0:
            status.level = DiagnosticStatus.ERROR
            status.message = f'{self._state}: {counters.last_problem}' \
                if self._state.startswith('error') else f'frames failed: {counters.last_problem}'
        elif counters.rejected > rejected0:
            status.level = DiagnosticStatus.WARN
            status.message = f'rejecting input: {counters.last_problem}'
        elif restarts > restarts0:  # a bag loop, a gap, a camera change or ~/reset
            status.level = DiagnosticStatus.WARN
            status.message = f'tracking restarted: {self._last_restart}'
        elif self._state != 'tracking' or counters.dropped:
            status.level = DiagnosticStatus.WARN
            status.message = self._state if self._state != 'tracking' else 'dropping frames'
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'tracking'
        scale, source = getattr(self, '_scale', (float('nan'), 'none yet'))
        values = {'device': str(self.device), 'fps_in': f'{fps_in:.2f}',
                  'fps_out': f'{fps_out:.2f}', 'received': str(counters.received),
                  'processed': str(counters.processed), 'dropped': str(counters.dropped),
                  'rejected': str(counters.rejected), 'failed': str(counters.failed),
                  'out_of_memory': str(counters.out_of_memory),
                  'restarts': str(restarts), 'worker_busy_s': f'{stalled_s:.1f}',
                  'latency_ms_median': f'{latency:.1f}',
                  'scale': f'{scale:.4f}', 'scale_source': source, 'state': self._state,
                  'queue_mode': self.params.queue_mode, 'last_problem': counters.last_problem}
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self._diag_pub.publish(array)

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop the worker: it finishes the frame in hand, then exits.

        Waits up to ``timeout_s`` the first time (later calls do not wait again); returns
        whether the worker has exited (False: a frame is still in hand and will be abandoned).
        """
        if not hasattr(self, '_worker'):  # the constructor failed before starting it
            return True
        with self._condition:
            already = self._stopping
            self._stopping = True
            self._condition.notify_all()
        if not already:
            self._worker.join(timeout_s)
        return not self._worker.is_alive()

    def destroy_node(self):
        """Stop the worker before the node goes."""
        self.stop()
        return super().destroy_node()


def main(args=None):
    """Run the node until SIGINT/SIGTERM (``ros2 run tcsfm_ros vo_node``).

    Both signals only set a flag (rclpy's own handler would chain to SIGTERM's default action
    and kill the process); the spin loop sees it within 0.1 s, the worker finishes the frame in
    hand or, after 5 s, abandons it, the node is destroyed and the process exits with 0. An
    abandoned frame leaves the worker inside torch: the process then ends with ``os._exit``
    (output flushed), because finalising the interpreter under it aborts (SIGABRT).
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:  # a parameters file that is missing or not valid YAML
        print(f'vo_node: cannot start: invalid ROS arguments or parameters file: {error}',
              file=sys.stderr)
        return 1
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        node = VoNode()
    except StartupError as error:
        print(f'vo_node: cannot start: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    # The callbacks only convert and enqueue, and share the node's one mutually exclusive
    # group: one thread runs them as fast as two would. Running them in this thread also
    # means none is in flight at executor.shutdown(), which in this rclpy does not wait for
    # them (a callback finishing later fails on the destroyed guard condition and is printed).
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        finished = node.stop()
        if not finished:
            node.get_logger().warning('shutting down with a frame still in hand after 5 s: '
                                      'abandoning it (nothing more is published)')
        node.destroy_node()
        rclpy.try_shutdown()
    if not finished:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


if __name__ == '__main__':
    sys.exit(main())
