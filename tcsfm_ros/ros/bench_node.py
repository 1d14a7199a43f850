"""The ROS 2 part of ``tcsfm bench``'s node section: vo_node and a camera over real DDS.

Two processes, inside a loopback-only network namespace of their own (``unshare -rn``,
``ROS_DOMAIN_ID`` :data:`NODE_DOMAIN_ID`), started by :func:`run_driver`, which ``tcsfm bench``
(:mod:`tcsfm_ros.cli.bench`) hands to :func:`tcsfm_ros.bench.node.node_section`: :func:`driver`
runs :class:`~tcsfm_ros.ros.vo_node.VoNode` with the executor vo_node's main uses (each
published frame's tracking time read from its record: ``outputs.listeners``, ``track_ms``),
and starts :func:`harness` in a child, the camera that publishes rgb8 images with their
CameraInfo and records when each Odometry comes back. Both write plain JSON; the figures
are computed ROS-free by :mod:`tcsfm_ros.bench.node`, which knows nothing of this module. Run
as ``python -m tcsfm_ros.ros.bench_node --driver SPEC.json`` (the harness: ``--harness``).
Light at import (rclpy and torch are imported where used): :func:`main` sets OpenMP's waiting
policy before either loads.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time

from tcsfm_ros.bench.node import node_camera
from tcsfm_ros.bench.timing import texture_frames
from tcsfm_ros.core.threads import prefer_passive_waiting

#: The DDS domain of the node benchmark's private network namespace.
NODE_DOMAIN_ID = 93
#: Where ``python -m tcsfm_ros...`` finds the package (the folder that holds ``tcsfm_ros/``).
PACKAGE_PARENT = Path(__file__).resolve().parents[2]


def camera_messages(image, stamp: int, camera):
    """Return the ``(Image, CameraInfo)`` of a uint8 RGB frame ``[H,W,3]`` stamped ``stamp`` ns.

    ``camera``: the frame's :class:`~tcsfm_ros.core.geometry.camera.Intrinsics`; the
    CameraInfo is the node's own for an undistorted image (plumb_bob, D = 0, R = I,
    P = [K | 0]: :func:`tcsfm_ros.ros.conversions.camera_info_message`).
    """
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    from tcsfm_ros.ros import conversions
    height, width = image.shape[:2]
    header = Header(stamp=conversions.time_message(stamp), frame_id='camera_optical_frame')
    msg = Image(header=header, height=height, width=width, encoding='rgb8', step=3 * width)
    msg.data = image.tobytes()
    return msg, conversions.camera_info_message(header, camera)


def harness(spec_path) -> int:
    """Camera + recorder process: publish frames to vo_node, time the Odometry that comes back.

    Image stamps are the wall clock when the camera starts building the messages
    (``time.time_ns``, shared by the processes of one machine), so ``receipt - stamp`` is the
    latency from capture; each latency frame also records when the image was handed to DDS
    (its CameraInfo first, the image's publish call returned), where the node's part begins.
    The receipt is timed as the Odometry's bytes reach the recorder's callback (a raw
    subscription), before the recorder parses them.
    """
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, Image

    from tcsfm_ros.data.bags.messages import stamp_ns
    from tcsfm_ros.ros import conversions
    from tcsfm_ros.ros.spinning import Spinner
    spec = json.loads(Path(spec_path).read_text())
    reliable = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_camera', context=context, namespace=spec['namespace'])
    image_pub = node.create_publisher(Image, 'image', reliable)
    info_pub = node.create_publisher(CameraInfo, 'camera_info', reliable)
    received = {}
    arrived = threading.Event()  # waited on, not polled: a polling loop takes CPU and GIL

    def on_odometry(serialized):  # raw: timed when its bytes arrive, before any parsing
        now = time.time_ns()
        stamp = conversions.from_cdr(serialized, 'nav_msgs/msg/Odometry', Odometry).header.stamp
        received.setdefault(stamp_ns(stamp), now)
        arrived.set()
    odometry = node.create_subscription(Odometry, 'odom', on_odometry, reliable, raw=True)
    spinner = Spinner(context, [node]).start()
    height, width, camera = node_camera(spec)
    frames = texture_frames(spec['latency_frames'] + spec['sustained_frames'], (height, width))

    handed = {}  # stamp -> when DDS had the image (its publish call returned)

    def publish(image):
        stamp = time.time_ns()
        image_msg, info_msg = camera_messages(image, stamp, camera)
        info_pub.publish(info_msg)
        image_pub.publish(image_msg)
        handed[stamp] = time.time_ns()
        return stamp

    _wait_for_the_node(image_pub, info_pub, odometry)
    latency_stamps = _one_in_flight(publish, frames[:spec['latency_frames']], received,
                                    arrived, spec['timeout_s'])
    sustained_stamps, published_s = _at_rate(publish, frames[spec['latency_frames']:],
                                             received, spec['rate_hz'], spec['drain_s'])
    Path(spec['out']).write_text(json.dumps({
        'latency': [[s, received.get(s), handed[s]] for s in latency_stamps],
        'sustained': [[s, received.get(s)] for s in sustained_stamps],
        'published_s': published_s, 'received': len(received)}))
    spinner.stop()
    node.destroy_node()
    rclpy.shutdown(context=context)
    return 0


def _wait_for_the_node(image_pub, info_pub, odometry, timeout_s: float = 20.0) -> None:
    """Wait (at most ``timeout_s``) until vo_node subscribes to the camera and publishes odom."""
    deadline = time.monotonic() + timeout_s
    while (image_pub.get_subscription_count() == 0 or info_pub.get_subscription_count() == 0
           or odometry.get_publisher_count() == 0) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # discovery of the other endpoints of the two processes settles


def _one_in_flight(publish, frames, received, arrived, timeout_s: float):
    """Publish each frame once the previous one's Odometry arrived; return their stamps (ns).

    ``publish(image)`` returns the stamp; ``received`` fills (stamp -> receipt ns) and
    ``arrived`` is set by the Odometry callback; each frame waits at most ``timeout_s``.
    """
    stamps = []
    for image in frames:
        arrived.clear()
        stamp = publish(image)
        stamps.append(stamp)
        deadline = time.monotonic() + timeout_s
        while stamp not in received and arrived.wait(max(0.0, deadline - time.monotonic())):
            arrived.clear()
        time.sleep(0.05)  # let the node finish publishing depth and path before the next one
    return stamps


def _at_rate(publish, frames, received, rate_hz: float, drain_s: float):
    """Publish the frames at ``rate_hz``, then wait up to ``drain_s`` for their Odometry.

    Returns ``(stamps ns, seconds the publishing took)``.
    """
    period, stamps = 1.0 / rate_hz, []
    start = time.monotonic()
    for index, image in enumerate(frames):
        time.sleep(max(0.0, start + index * period - time.monotonic()))
        stamps.append(publish(image))
    published_s = time.monotonic() - start
    deadline = time.monotonic() + drain_s
    while time.monotonic() < deadline and not all(s in received for s in stamps):
        time.sleep(0.01)
    time.sleep(0.3)
    return stamps, published_s


def _bare_tracker_ms(spec, model):
    """Time the bare tracker on the benchmark's frames, in this process, before any DDS runs."""
    import torch

    from tcsfm_ros.core.checkpoint import build_networks
    from tcsfm_ros.core.config import Config
    from tcsfm_ros.core.tracker import Tracker
    rows, columns, camera = node_camera(spec)
    torch.manual_seed(0)
    bare = Tracker(Config(model=model), build_networks(model), 'cpu')
    bare_ms = []
    for index, image in enumerate(texture_frames(spec['latency_frames'] + 2, (rows, columns))):
        start = time.perf_counter()
        bare.track((index + 1) * 100_000_000, image, camera)
        if index >= 2:
            bare_ms.append(1e3 * (time.perf_counter() - start))
    return bare_ms


def _run_harness(spec, namespace):
    """Run :func:`harness` in a child process against ``namespace``; return what it recorded."""
    with tempfile.TemporaryDirectory() as folder:
        harness_spec = dict(spec, namespace=namespace, out=str(Path(folder) / 'h.json'))
        spec_path = Path(folder) / 'spec.json'
        spec_path.write_text(json.dumps(harness_spec))
        child = subprocess.run([sys.executable, '-m', 'tcsfm_ros.ros.bench_node',
                                '--harness', str(spec_path)],
                               timeout=spec['harness_timeout_s'], capture_output=True,
                               text=True, env=dict(os.environ, OMP_NUM_THREADS='1'))
        written = Path(folder) / 'h.json'
        if not written.exists():
            raise RuntimeError(f'node harness failed ({child.returncode}): '
                               f'{child.stderr[-2000:]}')
        return json.loads(written.read_text())


def _run_mode(spec, model, mode: str):
    """Run vo_node in ``queue.mode`` ``mode`` against the harness; return the raw records."""
    import rclpy
    from rclpy.parameter import Parameter
    import torch

    from tcsfm_ros.core.checkpoint import build_networks
    from tcsfm_ros.core.config import Config
    from tcsfm_ros.ros.spinning import Spinner
    from tcsfm_ros.ros.vo_node import VoNode
    context = rclpy.Context()
    rclpy.init(context=context)
    namespace = f'/bench_{mode}_{os.getpid()}'
    torch.manual_seed(0)
    vo = VoNode(networks=build_networks(model), model_config=Config(model=model),
                context=context, namespace=namespace,
                parameter_overrides=[Parameter('queue.mode', value=mode),
                                     Parameter('device', value='cpu'),
                                     Parameter('executor', value=spec.get('executor', 'auto')),
                                     # torch's pools: sized once, by the node, from its config
                                     Parameter('inference.threads', value=spec['threads'])])
    tracked = {}  # stamp_ns -> ms: each published frame's own tracking time, on the worker

    def on_published(frame):
        tracked[frame.stamp_ns] = frame.track_ms
    vo.outputs.listeners.append(on_published)
    spinner = Spinner(context, [vo], executor=vo.executor_kind).start()  # as vo_node's main
    try:
        recorded = _run_harness(spec, namespace)
        counters = vo.counters.snapshot()
        node_counts = {'received': counters.received, 'processed': counters.processed,
                       'dropped': counters.dropped, 'rejected': counters.rejected,
                       'failed': counters.failed, 'tracked': len(tracked)}
    finally:
        spinner.stop()
        vo.destroy_node()
        rclpy.shutdown(context=context)
    return {'recorded': recorded, 'tracked': sorted(tracked.items()),
            'node_counters': node_counts, 'executor': vo.executor_kind,
            'backend': vo.tracker.forwards['egomotion']['backend']}


def driver(spec_path) -> int:
    """Run vo_node in this process and the camera harness in a child; write the raw records.

    Writes ``spec['out']``: ``{'model', 'bare_tracker_ms': [ms], 'modes': {'latest' | 'all':
    {'recorded', 'tracked': [[stamp_ns, ms]], 'node_counters'}}}``; ``tracked``: the
    published frames' :attr:`~tcsfm_ros.pipeline.Frame.track_ms` (the pipeline's tracking
    session call, ``Tracker.track`` and the session's guards), ``node_counters['tracked']``
    how many. torch's pools are the
    node's, sized from ``inference.threads`` = ``spec['threads']`` as vo_node sizes them; the
    bare tracker, timed after, runs with the same.
    """
    from tcsfm_ros.core.config import ModelConfig
    spec = json.loads(Path(spec_path).read_text())
    model = ModelConfig(**spec['model'])
    modes = {mode: _run_mode(spec, model, mode) for mode in ('latest', 'all')}
    results = {'model': spec['model'], 'bare_tracker_ms': _bare_tracker_ms(spec, model),
               'executor': modes['all'].pop('executor'), 'backend': modes['all'].pop('backend'),
               'modes': modes}
    modes['latest'].pop('executor')
    modes['latest'].pop('backend')
    Path(spec['out']).write_text(json.dumps(results))
    return 0


def run_driver(spec) -> dict:
    """Run :func:`driver` for ``spec`` in a loopback-only network namespace; return its records.

    The node section's ``node_driver`` (:func:`tcsfm_ros.bench.node.node_section`): ``spec``
    without ``out`` (a temporary file is used); returns what :func:`driver` wrote. Raises
    RuntimeError with the end of its stderr when the driver fails.
    """
    with tempfile.TemporaryDirectory() as folder:
        spec = dict(spec, out=str(Path(folder) / 'node.json'))
        spec_path = Path(folder) / 'spec.json'
        spec_path.write_text(json.dumps(spec))
        inner = (f'ip link set lo up && ROS_DOMAIN_ID={NODE_DOMAIN_ID} '
                 f'RMW_IMPLEMENTATION=rmw_fastrtps_cpp {sys.executable} -m '
                 f'tcsfm_ros.ros.bench_node --driver {spec_path}')
        child = subprocess.run(['unshare', '-rn', 'sh', '-c', inner], capture_output=True,
                               text=True, timeout=900, cwd=str(PACKAGE_PARENT))
        if child.returncode != 0:
            raise RuntimeError(f'node benchmark failed ({child.returncode}): '
                               f'{child.stderr[-3000:]}')
        return json.loads(Path(spec['out']).read_text())


def main(argv=None) -> int:
    """Entry point of ``python -m tcsfm_ros.ros.bench_node``: ``--driver`` or ``--harness``.

    OpenMP's waiting policy first, before the role imports rclpy and torch.
    """
    prefer_passive_waiting()
    parser = argparse.ArgumentParser(prog='python -m tcsfm_ros.ros.bench_node')
    role = parser.add_mutually_exclusive_group(required=True)
    role.add_argument('--driver', metavar='SPEC_JSON', help='run vo_node and the harness')
    role.add_argument('--harness', metavar='SPEC_JSON', help='run the camera and recorder')
    args = parser.parse_args(argv)
    return driver(args.driver) if args.driver else harness(args.harness)


if __name__ == '__main__':
    sys.exit(main())
