"""``vo_node``: :class:`tcsfm_ros.pipeline.FramePipeline` behind a thin ROS 2 shell.

The callbacks only convert: CameraInfo fields go to the pipeline's camera cache, an image is
decoded and undistorted with the camera current at that moment and queued with it. A worker
thread tracks the queued frames and publishes, stamped with the input image's stamp: ``odom``
(nav_msgs/Odometry, ``odom`` -> ``base_link``), ``depth/image`` (32FC1 m, REP-118) and
``depth/camera_info`` (of the camera the frame was captured with), ``path``, optionally
``depth/points``, TF when tf2_ros is importable, and ``/diagnostics``. Service ``~/reset``
restarts tracking without a jump in the published pose. Overrides of undeclared parameters
are ignored with one WARN each naming the nearest declared name. On :meth:`VoNode.stop` it
tracks what is queued, then publishes the frame a centred window holds back
(``pipeline.finish()``): ``tcsfm replay``'s entry points in ``tcsfm replay``'s order.
"""

from collections import deque
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_srvs.srv import Trigger

from tcsfm_ros.camera.images import COMPRESSED_MSGTYPE, IMAGE_MSGTYPE
from tcsfm_ros.core.backends import BackendError, describe_forwards
from tcsfm_ros.core.checkpoint import CheckpointError
from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.core.device import select_device
from tcsfm_ros.core.platforms import apply_platform
from tcsfm_ros.core.threads import apply_torch_threads, ThreadSettings
from tcsfm_ros.core.tracker import Tracker, TrackerError
from tcsfm_ros.data.bags.messages import stamp_ns
from tcsfm_ros.data.bags.records import CAMERA_INFO_MSGTYPE
from tcsfm_ros.pipeline import FAILED, Frame, FramePipeline, NON_FINITE, REJECTED, TRACKED
from tcsfm_ros.ros import conversions
from tcsfm_ros.ros.diagnostics import Counters, ProblemLog, ReportPeriod, SourceTally
from tcsfm_ros.ros.params import (build_config, build_node_parameters, default_parameters,
                                  NODE_PARAMETER_NAMES, undeclared_warnings)
from tcsfm_ros.ros.publishing import FramePublishers, RELIABLE_ALL
from tcsfm_ros.ros.spinning import FrameWorker, resolve_executor, run_until_signal
from tcsfm_ros.ros.startup import StartupLog

#: Images an ``all``-mode node holds while no CameraInfo has arrived (``latest``: queue.size).
WAITING_FOR_CAMERA_INFO = 100


class StartupError(RuntimeError):
    """The node cannot start; the message says which parameter or file is at fault."""


class VoNode(Node):
    """Monocular visual odometry node (see the module docstring for its interface).

    Attributes: ``pipeline`` (:class:`~tcsfm_ros.pipeline.FramePipeline`: its ``session``,
    its ``path``), ``worker`` (:class:`~tcsfm_ros.ros.spinning.FrameWorker`: its ``queue``,
    ``thread``), ``counters`` (:class:`~tcsfm_ros.ros.diagnostics.Counters`, thread-safe),
    ``outputs`` (:class:`~tcsfm_ros.ros.publishing.FramePublishers`: its ``listeners``).
    """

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
        self._create_interfaces()
        self.pipeline = FramePipeline(self.tracker, self.params.depth_resolution,
                                      self.params.path_max_length, self.params.lost_quality,
                                      self.outputs.path_entry)
        self._state = 'waiting for camera_info'
        self.counters, self._problems = Counters(), ProblemLog()  # both locked: two threads
        self._last_restart = ''
        self._sources = SourceTally()  # the last frame's scale and sources, and the counts
        self.worker = FrameWorker(self._process, self._on_failure, self._restart,
                                  self.params.queue_size if self.params.queue_mode == 'latest'
                                  else None, on_stop=self._finish).start()
        self._period = ReportPeriod()  # /diagnostics: problems since the last report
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
        # Images received before any CameraInfo (the callbacks' one exclusive group: no lock).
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
        self.outputs = FramePublishers(self, self.params)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_service(Trigger, '~/reset', self._on_reset)

    # -- callbacks: convert and enqueue ---------------------------------------------------
    def _on_camera_info(self, serialized: bytes):
        try:
            msg = conversions.from_cdr(serialized, CAMERA_INFO_MSGTYPE, CameraInfo)
            if not self.pipeline.set_camera(msg.k, msg.p, msg.d, msg.distortion_model,
                                            msg.width, msg.height, msg.r):
                return  # unchanged: the cached model (and its maps) stays
        except ValueError as error:
            self.counters.add('rejected')
            self._report(f'camera_info rejected: {error}')
            return
        while self._waiting:  # images that arrived before the first CameraInfo, in order
            self._accept_image(*self._waiting.popleft())

    def _on_image(self, serialized: bytes):
        received = time.monotonic()
        self.counters.add('received')
        try:
            msg = conversions.from_cdr(serialized, self._msgtype, self._msg_class)
        except ValueError as error:
            self.counters.add('rejected')
            self._report(f'image rejected: {error}')
            return
        self._accept_image(msg, received)

    def _accept_image(self, msg, received):
        if self.pipeline.camera is None:  # hold it (bounded) until the first CameraInfo
            if len(self._waiting) == self._waiting.maxlen:
                self.counters.add('dropped')
            self._waiting.append((msg, received))
            self.counters.problem(waiting := self.pipeline.waiting_for_camera())
            self.get_logger().warning(f'image held: {waiting} on '
                                      f'{self.resolve_topic_name("camera_info")} (keeping the '
                                      f'last {self._waiting.maxlen} images until it arrives)',
                                      throttle_duration_sec=5.0)
            return
        try:  # the frame keeps the camera current now, whatever arrives later
            frame = self.pipeline.prepare(stamp_ns(msg.header.stamp),
                                          *self.pipeline.decode(self._msgtype, msg),
                                          tag=(msg.header.frame_id, received))
        except ValueError as error:
            self.counters.add('rejected')
            self._report(f'image rejected: {error}')
            return
        self.counters.add('dropped', int(self.worker.put(frame)))

    def _on_reset(self, request, response):
        self.worker.request_reset()
        response.success, response.message = True, 'tracking restarts at the next frame; ' \
            'the pose continues from the last published one'
        return response

    # -- worker: track and publish ------------------------------------------------------
    def _restart(self):
        self.pipeline.restart()
        self._last_restart = 'reset requested'
        self.get_logger().info('tracking restarted: reset requested')

    def _on_failure(self, frame, error):  # frame None: pipeline.finish() raised
        self.counters.add('failed')
        self._state = 'error: frame failed'
        what = f'frame at {frame.stamp_ns} ns' if frame is not None else 'the last frame'
        self._report(f'{what} failed: {type(error).__name__}: {error}', 'error')

    def _report(self, message: str, level: str = 'warning'):
        """Record ``message`` as the last problem and log it, one line per kind per 5 s."""
        self.counters.problem(message)
        self._problems.log(self.get_logger(), message, level)

    def _process(self, pushed: Frame):
        self._decided(self.pipeline.track(pushed))

    def _finish(self):  # the worker's last act: the frame the centred window holds back
        if (frame := self.pipeline.finish()) is not None:
            self._decided(frame)

    def _decided(self, frame: Frame):
        """Count, report and publish a frame the pipeline decided."""
        if frame.restarted:
            self._last_restart = frame.restarted
            self._report(f'{frame.restarted}: restarting tracking')
        if frame.status == REJECTED:
            self.counters.add('rejected')
            self._report(frame.reason)
        elif frame.status in (NON_FINITE, FAILED):
            self.counters.add('failed')
            self.counters.add('out_of_memory', int(frame.out_of_memory))
            what = 'non-finite output' if frame.status == NON_FINITE else 'tracker failed'
            self._state = 'error: out of memory' if frame.out_of_memory else f'error: {what}'
            self._report(f'frame at {frame.stamp_ns} ns: {frame.reason}', 'error')
        if frame.status != TRACKED or self.worker.abandoned:  # abandoned: publishers may go
            return  # skipped (input.stride, the centred window's first frame) or not tracked
        frame_id, received = frame.tag
        self.outputs.publish(frame, frame_id, self.pipeline.path)
        estimate = frame.estimate
        self._state = 'lost' if frame.lost and estimate.index > 0 else 'tracking'
        self._sources.add(estimate)
        self.counters.add('motion_contradictions', int(estimate.motion_contradiction))
        self._startup.published(frame)
        self.counters.published(1e3 * (time.monotonic() - received))

    # -- diagnostics ----------------------------------------------------------------------
    def _publish_diagnostics(self):
        worker = self.worker
        level, message, values = self._period.report(
            self.counters.snapshot(), self.pipeline.restarts, self._state, self._last_restart,
            worker.busy_since, self.params.diagnostics_stall_s,
            not worker.thread.is_alive() and not worker.stopping)
        values = {'device': str(self.device), **values, **self._sources.values(),
                  'queue_mode': self.params.queue_mode,
                  'inference': describe_forwards(self.tracker.forwards),
                  'omp_wait_policy': self._threads['omp_wait_policy'],
                  'executor': self.executor_kind}
        # The full name: two nodes (two cameras, two namespaces) must not look like one.
        self._diag_pub.publish(conversions.diagnostic_array(
            self.get_clock().now().to_msg(), f'{self.get_fully_qualified_name()}: visual '
            'odometry', str(self.device), level, message, values))

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop the worker once it published the queue and ``pipeline.finish()``'s frame.

        Returns whether it exited within ``timeout_s`` (False: abandoned, publishes no more).
        """
        return self.worker.stop(timeout_s) if hasattr(self, 'worker') else True

    def destroy_node(self):
        """Stop the worker (which publishes its last frames) before the publishers go."""
        self.stop()
        return super().destroy_node()


def main(args=None):
    """Run the node until SIGINT/SIGTERM (spinning.py), called by :mod:`.vo_node_main`."""
    return run_until_signal('vo_node', VoNode, (StartupError,), args)


if __name__ == '__main__':  # torch is loaded already: too late for OpenMP's waiting policy
    raise SystemExit('run: ros2 run tcsfm_ros vo_node (or python -m tcsfm_ros.ros.vo_node_main)')
