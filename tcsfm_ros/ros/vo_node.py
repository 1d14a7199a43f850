"""``vo_node``: :class:`tcsfm_ros.pipeline.FramePipeline` behind a thin ROS 2 shell.

The callbacks only convert: CameraInfo fields go to the pipeline's camera cache, an image is
decoded and undistorted with the camera current at that moment and queued with it. A worker
thread tracks the queued frames and publishes, stamped with the input image's stamp: ``odom``
(nav_msgs/Odometry, ``odom`` -> ``base_link``), ``depth/image`` (32FC1 m, REP-118) and
``depth/camera_info`` (of the camera the frame was captured with), ``path``, optionally
``depth/points``, TF when tf2_ros is importable, and ``/diagnostics``. Service ``~/reset``
restarts tracking without a jump in the published pose. Parameter overrides the node does not
declare are ignored with one WARN each naming the nearest declared name.
"""

from collections import deque
import sys
import time
from typing import Optional

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from tcsfm_ros.camera.images import COMPRESSED_MSGTYPE, IMAGE_MSGTYPE
from tcsfm_ros.core.backends import BackendError, describe_forwards
from tcsfm_ros.core.checkpoint import CheckpointError
from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.core.device import select_device
from tcsfm_ros.core.platforms import apply_platform
from tcsfm_ros.core.threads import apply_torch_threads, ThreadSettings
from tcsfm_ros.core.tracker import Tracker, TrackerError
from tcsfm_ros.pipeline import FAILED, FramePipeline, NON_FINITE, Output, REJECTED, SKIPPED
from tcsfm_ros.ros import conversions
from tcsfm_ros.ros.diagnostics import (Counters, diagnostic_level, diagnostic_values,
                                       PROBLEM_LOG_PERIOD_S, ProblemLog, SourceTally)
from tcsfm_ros.ros.params import (build_config, build_node_parameters, default_parameters,
                                  NODE_PARAMETER_NAMES, undeclared_warnings)
from tcsfm_ros.ros.spinning import FrameWorker, resolve_executor, run_until_signal
from tcsfm_ros.ros.startup import StartupLog

try:  # tf2_ros is not in the PyPI wheels; a full ROS install has it
    from tf2_ros import TransformBroadcaster
except ImportError:  # pragma: no cover - depends on the installation
    TransformBroadcaster = None

#: Images an ``all``-mode node holds while no CameraInfo has arrived (``latest``: queue.size).
WAITING_FOR_CAMERA_INFO = 100
CAMERA_INFO_MSGTYPE = 'sensor_msgs/msg/CameraInfo'
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


class StartupError(RuntimeError):
    """The node cannot start; the message says which parameter or file is at fault."""


class VoNode(Node):
    """Monocular visual odometry node (see the module docstring for its interface)."""

    def __init__(self, networks=None, model_config: Optional[Config] = None, **node_kwargs):
        """Declare parameters, load the model, start the worker.

        ``networks`` and ``model_config`` inject networks instead of loading ``model_path``
        (tests and embedding use this); otherwise the checkpoint provides both.
        """
        super().__init__('vo_node', **node_kwargs)
        self._startup = StartupLog(self.get_logger())  # each start-up phase with its time
        defaults = default_parameters()
        try:  # the node's own parameters first: they say which model to load
            values = self._declare({n: defaults[n] for n in NODE_PARAMETER_NAMES})
            self.params = build_node_parameters(values)
            if networks is None:
                networks, model_config = self._startup.load_model(self.params)
            # The core sections default to the model's own config (the authors' preset).
            core = default_parameters(apply_platform(model_config or Config(),
                                                     self.params.platform))
            values = self._declare({n: v for n, v in core.items() if n not in values})
            self._warn_undeclared(defaults)
            self.config = build_config(values, model_config or Config())
        except (ConfigError, CheckpointError) as error:
            raise StartupError(str(error)) from None
        try:  # auto|cpu|cuda|cuda:N; a CUDA request without CUDA is a startup error
            self.device = select_device(self.params.device)
        except ValueError as error:
            raise StartupError(f'device: {error}') from None
        try:  # the kind vo_node's main spins it with (spinning.make_executor)
            self.executor_kind = resolve_executor(self.params.executor)
        except ValueError as error:
            raise StartupError(f'executor: {error}') from None
        inference = self.config.inference  # the pools once, before the first forward
        self._threads = apply_torch_threads(ThreadSettings.resolve(inference.threads,
                                                                   inference.inter_op_threads))
        try:  # an absent backend extra; a dtype the device or the runtime cannot do
            self.tracker = self._startup.phase('backends', Tracker, self.config, networks,
                                               self.device)
        except (BackendError, TrackerError) as error:
            raise StartupError(str(error)) from None
        self.pipeline = FramePipeline(self.tracker, self.params.depth_resolution,
                                      self.params.path_max_length, self.params.lost_quality)
        self._create_interfaces()
        self._path = deque(maxlen=self.params.path_max_length)  # PoseStamped of output.path
        self._state = 'waiting for camera_info'
        self._counters = Counters()
        self._problems = ProblemLog()
        self._last_restart = ''
        self._sources = SourceTally()  # the last frame's scale and sources, and the counts
        self._frames = FrameWorker(self._process, self._on_failure, self._restart,
                                   self.params.queue_size
                                   if self.params.queue_mode == 'latest' else None).start()
        self._diag_window = (time.monotonic(), 0, 0, 0, 0, 0)
        self.create_timer(self.params.diagnostics_period_s, self._publish_diagnostics)
        self.get_logger().info(f'inference: {describe_forwards(self.tracker.forwards)}; '
                               f'torch pools {self._threads["intra_op"]} intra-op, '
                               f'{self._threads["inter_op"]} inter-op, OMP_WAIT_POLICY '
                               f'{self._threads["omp_wait_policy"]}; executor '
                               f'{self.executor_kind}')
        self.get_logger().info(f'tracking on {self.device} '
                               f'({self.config.egomotion.iterations} egomotion passes, '
                               f'pft {self.config.pft.mode.value}, scale '
                               f'{self.config.scale.mode.value}, queue {self.params.queue_mode})')

    # What tests and the benchmark read: the session's restarts, the queue, the thread.
    _session = property(lambda self: self.pipeline.session)
    _queue = property(lambda self: self._frames.queue)
    _worker = property(lambda self: self._frames.thread)

    # -- start-up -----------------------------------------------------------------------
    def _declare(self, defaults):
        for name, value in defaults.items():
            try:
                self.declare_parameter(name, value)
            except (InvalidParameterTypeException, InvalidParameterValueException) as error:
                raise StartupError(f'{name}: {error} (the default is {value!r})') from None
        return {name: self.get_parameter(name).value for name in defaults}

    def _warn_undeclared(self, defaults):
        # rclpy keeps every override (-p, params files, parameter_overrides) in this
        # attribute (rclpy.node.Node); one never declared would be ignored silently.
        overrides = getattr(self, '_parameter_overrides', {})
        undeclared = [name for name in overrides if not self.has_parameter(name)]
        for line in undeclared_warnings(undeclared, defaults, self.get_name()):
            self.get_logger().warning(line)

    def _create_interfaces(self):
        qos = RELIABLE_ALL if self.params.queue_mode == 'all' else qos_profile_sensor_data
        # Images received before any CameraInfo (callbacks share the node's mutually
        # exclusive default group, so this needs no lock).
        self._waiting = deque(maxlen=WAITING_FOR_CAMERA_INFO if self.params.queue_mode == 'all'
                              else self.params.queue_size)
        # Raw subscriptions: the callbacks parse the CDR themselves (conversions.from_cdr),
        # which for an image is a zero-copy view instead of rclpy's Python message.
        self.create_subscription(CameraInfo, 'camera_info', self._on_camera_info, qos, raw=True)
        if self.params.image_transport == 'compressed':
            self._msgtype, self._msg_class = COMPRESSED_MSGTYPE, CompressedImage
            self.create_subscription(CompressedImage, 'image/compressed', self._on_image, qos,
                                     raw=True)
        else:
            self._msgtype, self._msg_class = IMAGE_MSGTYPE, Image
            self.create_subscription(Image, 'image', self._on_image, qos, raw=True)
        for msgtype, msg_class in ((CAMERA_INFO_MSGTYPE, CameraInfo),
                                   (self._msgtype, self._msg_class)):  # build the parsers now
            conversions.from_cdr(serialize_message(msg_class()), msgtype, msg_class)
        self._odom_msg = Odometry()  # filled and published by the worker for every frame
        out_qos = QoSProfile(depth=10) if self.params.queue_mode == 'latest' else RELIABLE_ALL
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

    # -- callbacks: convert and enqueue ---------------------------------------------------
    def _on_camera_info(self, serialized: bytes):
        try:
            msg = conversions.from_cdr(serialized, CAMERA_INFO_MSGTYPE, CameraInfo)
            if not self.pipeline.set_camera(msg.k, msg.p, msg.d, msg.distortion_model,
                                            msg.width, msg.height, msg.r):
                return  # unchanged: the cached model (and its maps) stays
        except ValueError as error:
            self._counters.rejected += 1
            self._report(f'camera_info rejected: {error}')
            return
        while self._waiting:  # images that arrived before the first CameraInfo, in order
            self._accept_image(*self._waiting.popleft())

    def _on_image(self, serialized: bytes):
        received = time.monotonic()
        self._counters.received += 1
        try:
            msg = conversions.from_cdr(serialized, self._msgtype, self._msg_class)
        except ValueError as error:
            self._counters.rejected += 1
            self._report(f'image rejected: {error}')
            return
        self._accept_image(msg, received)

    def _accept_image(self, msg, received):
        if self.pipeline.camera is None:  # hold it (bounded) until the first CameraInfo
            if len(self._waiting) == self._waiting.maxlen:
                self._counters.dropped += 1
            self._waiting.append((msg, received))
            self._counters.last_problem = waiting = self.pipeline.waiting_for_camera()
            self.get_logger().warning(f'image held: {waiting} on '
                                      f'{self.resolve_topic_name("camera_info")} (keeping the '
                                      f'last {self._waiting.maxlen} images until it arrives)',
                                      throttle_duration_sec=5.0)
            return
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        try:  # the frame keeps the camera current now, whatever arrives later
            frame = self.pipeline.prepare(stamp_ns, *self.pipeline.decode(self._msgtype, msg),
                                          tag=msg.header.frame_id)
        except ValueError as error:
            self._counters.rejected += 1
            self._report(f'image rejected: {error}')
            return
        self._counters.dropped += int(self._frames.put((frame, received)))

    def _on_reset(self, request, response):
        self._frames.request_reset()
        response.success, response.message = True, 'tracking restarts at the next frame; ' \
            'the pose continues from the last published one'
        return response

    # -- worker: track and publish ------------------------------------------------------
    def _restart(self):
        self.pipeline.restart()
        self._last_restart = 'reset requested'
        self.get_logger().info('tracking restarted: reset requested')

    def _on_failure(self, item, error):
        self._counters.failed += 1
        self._state = 'error: frame failed'
        self._report(f'frame at {item[0].stamp_ns} ns failed: {type(error).__name__}: {error}',
                     'error')

    def _report(self, message: str, level: str = 'warning'):
        """Record ``message`` as the last problem and log it, one line per kind per 5 s."""
        self._counters.last_problem = message
        suppressed = self._problems.admit(message)
        if suppressed is None:
            return
        if suppressed:
            message += f' ({suppressed} more like it in the last {PROBLEM_LOG_PERIOD_S:g} s)'
        getattr(self.get_logger(), level)(message)

    def _process(self, item):
        frame, received = item
        output = self.pipeline.track(frame)
        if output.restarted:
            self._last_restart = output.restarted
            self._report(f'{output.restarted}: restarting tracking')
        if output.status == REJECTED:
            self._counters.rejected += 1
            self._report(output.reason)
            return
        if output.status == SKIPPED:  # input.stride skipped it (or the centred window holds it)
            return
        if output.status in (NON_FINITE, FAILED):
            self._counters.failed += 1
            self._counters.out_of_memory += int(output.out_of_memory)
            what = 'non-finite output' if output.status == NON_FINITE else 'tracker failed'
            self._state = 'error: out of memory' if output.out_of_memory else f'error: {what}'
            self._report(f'frame at {frame.stamp_ns} ns: {output.reason}', 'error')
            return
        if self._frames.stopping:  # shutting down: the publishers may be gone
            return
        self._publish(output, output.tag if output.tag is not None else frame.tag)
        self._startup.published(output)
        self._counters.processed += 1
        self._counters.latencies_ms.append(1e3 * (time.monotonic() - received))

    def _publish(self, output: Output, frame_id: str):
        stamp = Time(sec=output.stamp_ns // 1_000_000_000, nanosec=output.stamp_ns % 1_000_000_000)
        odom_header = Header(stamp=stamp, frame_id=self.params.odom_frame)
        pose = output.odom_T_base
        self._odom_pub.publish(conversions.odometry_message(
            odom_header, self.params.base_frame, pose, output.covariance, output.linear,
            output.angular, into=self._odom_msg))
        estimate = output.estimate
        self._state = 'lost' if output.lost and estimate.index > 0 else 'tracking'
        self._sources.add(estimate)
        self._counters.motion_contradictions += int(estimate.motion_contradiction)
        if self._tf is not None:
            self._tf.sendTransform(conversions.transform_stamped(
                odom_header, self.params.base_frame, pose))
        self._path.append(conversions.pose_stamped(odom_header, pose))
        self._path_pub.publish(Path(header=odom_header, poses=list(self._path)))
        depth_header = Header(stamp=stamp, frame_id=frame_id)
        self._depth_pub.publish(conversions.depth_message(depth_header, output.depth))
        self._depth_info_pub.publish(conversions.camera_info_message(
            depth_header, output.depth_intrinsics))
        if self._points_pub is not None:
            self._points_pub.publish(conversions.point_cloud_message(
                depth_header, output.depth, output.depth_intrinsics,
                self.params.points_decimation))

    # -- diagnostics ----------------------------------------------------------------------
    def _publish_diagnostics(self):
        now, busy = time.monotonic(), self._frames.busy_since
        counters, restarts = self._counters, self.pipeline.restarts
        window, self._diag_window = self._diag_window, (
            now, counters.received, counters.processed, counters.rejected, counters.failed,
            restarts)
        stalled_s = now - busy if busy is not None else 0.0
        level, message = diagnostic_level(
            counters, window, restarts, self._state, self._last_restart, stalled_s,
            self.params.diagnostics_stall_s, not self._worker.is_alive()
            and not self._frames.stopping)
        values = {'device': str(self.device),
                  **diagnostic_values(counters, window, now, restarts, stalled_s),
                  **self._sources.values(), 'state': self._state,
                  'queue_mode': self.params.queue_mode, 'last_problem': counters.last_problem,
                  'inference': describe_forwards(self.tracker.forwards),
                  'omp_wait_policy': self._threads['omp_wait_policy'],
                  'executor': self.executor_kind}
        # The full name: two nodes (two cameras, two namespaces) must not look like one.
        self._diag_pub.publish(conversions.diagnostic_array(
            self.get_clock().now().to_msg(), f'{self.get_fully_qualified_name()}: visual '
            'odometry', str(self.device), level, message, values))

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop the worker after the frame in hand, waiting ``timeout_s`` the first time.

        Returns whether it exited (False: a frame is still in hand and will be abandoned).
        """
        return self._frames.stop(timeout_s) if hasattr(self, '_frames') else True

    def destroy_node(self):
        """Stop the worker before the node goes."""
        self.stop()
        return super().destroy_node()


def main(args=None):
    """Run the node until SIGINT/SIGTERM (``ros2 run tcsfm_ros vo_node``); see spinning.py."""
    return run_until_signal('vo_node', VoNode, (StartupError,), args)


if __name__ == '__main__':
    sys.exit(main())
