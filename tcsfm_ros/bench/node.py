"""The ``node`` section of ``tcsfm bench``: vo_node's overhead over real ROS 2, ROS-free here.

Image-in -> Odometry-out latency of ``vo_node`` minus the tracker's own time, and the sustained
frame rate in ``latest`` and ``all`` modes. The ROS part (the node and the camera harness, and
the process that runs them in a loopback-only network namespace of its own) is
:mod:`tcsfm_ros.ros.bench_node`, which ``tcsfm bench`` hands to :func:`node_section` as its
``node_driver``; this module knows nothing of ROS: it says what to measure (the spec of each
run) and turns the stamps recorded into figures (ms).
"""

from typing import Callable, Dict, Optional

from tcsfm_ros.bench.timing import KITTI_INTRINSICS, KITTI_SIZE, summary

# Half-resolution KITTI colour (rgb8, 340 kB): with the default Fast DDS transports an image
# over ~512 kB (the shared-memory segment) goes by UDP, where a best-effort subscription
# (`latest` mode's sensor-data QoS) loses most full-size 1226x370 rgb8 frames on loopback.
NODE_IMAGE_SIZE = (185, 613)
SHIPPED_ARCH = {'image_height': 64, 'image_width': 192, 'encoder_width': 16,
                'egomotion_channels': [16, 16, 32, 32, 64, 64, 64]}
FULL_ARCH = {}  # the default ModelConfig: the authors' architecture at 192x640


def node_camera(spec):
    """Return ``(rows, columns, Intrinsics)`` of the images the node benchmark publishes."""
    from tcsfm_ros.core.geometry.camera import Intrinsics
    rows, columns = spec['image_size']
    camera = Intrinsics(*KITTI_INTRINSICS, KITTI_SIZE[1], KITTI_SIZE[0])
    return rows, columns, camera.scaled(columns, rows)


def node_figures(recorded, tracked, spec) -> Dict[str, object]:
    """Turn the harness's stamps and the node's tracker times into latency and rate figures.

    The node's overhead of a frame is the time from the camera handing its image to DDS (its
    publish call returned) until the Odometry's bytes reach the recorder, minus the node's
    tracker time: DDS both ways, rclpy, the callbacks, the hand-off to the worker, the
    pipeline and the Odometry message. The camera's own work (building its messages,
    publishing the CameraInfo and the image: ``camera_publish``) comes before it.

    Args:
        recorded: the harness's ``{'latency': [[stamp_ns, receipt_ns or None, handed_ns]],
            'sustained': [[stamp_ns, receipt_ns or None]], 'published_s': seconds}``
            (wall-clock ns shared by the processes; ``handed_ns``: the image's publish call
            returned, the stamp itself where a row has none).
        tracked: ``{stamp_ns: ms}``, the node's own tracker time per frame.
        spec: the run's settings (``rate_hz``).
    """
    import numpy as np
    latency_rows = [(row[0], row[1], row[2] if len(row) > 2 else row[0])
                    for row in recorded['latency'][2:] if row[1] is not None]  # 2 warm-up
    e2e = [(r - s) / 1e6 for s, r, _ in latency_rows]
    camera_publish = [(h - s) / 1e6 for s, _, h in latency_rows]
    tracker = [tracked[s] for s, _, _ in latency_rows if s in tracked]
    overhead = [(r - h) / 1e6 - tracked[s] for s, r, h in latency_rows if s in tracked]
    sustained = recorded['sustained']
    got = sorted(r for _, r in sustained if r is not None)
    rate = (len(got) - 1) / ((got[-1] - got[0]) / 1e9) if len(got) > 1 else 0.0
    out = {'latency_frames': len(e2e),
           'end_to_end': summary(e2e) if e2e else None,
           'camera_publish': summary(camera_publish) if camera_publish else None,
           'tracker_in_node': summary(tracker) if tracker else None,
           'overhead': summary(overhead) if overhead else None,
           'sustained': {'published': len(sustained), 'input_rate_hz': spec['rate_hz'],
                         'published_rate_hz': len(sustained) / recorded['published_s'],
                         'odometry_out': len(got), 'dropped_or_lost': len(sustained) - len(got),
                         'output_rate_hz': rate}}
    if overhead and tracker:
        out['overhead_fraction_of_tracker'] = float(np.median(overhead)) / float(
            np.median(tracker))
    return out


def node_result(raw, spec) -> Dict[str, object]:
    """Return the figures of one :mod:`~tcsfm_ros.ros.bench_node` driver run.

    ``raw``: the driver's ``{'model', 'bare_tracker_ms': [ms], 'modes': {mode: {'recorded',
    'tracked': [[stamp_ns, ms]], 'node_counters'}}}``.
    """
    out = {'model': raw['model'], 'bare_tracker': summary(raw['bare_tracker_ms']), 'modes': {},
           'executor': raw.get('executor', 'single_threaded'),
           'backend': raw.get('backend', 'torch')}
    for mode, run in raw['modes'].items():
        tracked = {int(stamp): ms for stamp, ms in run['tracked']}
        out['modes'][mode] = node_figures(run['recorded'], tracked, spec)
        out['modes'][mode]['node_counters'] = run['node_counters']
    return out


def node_section(quick: bool, threads: int,
                 node_driver: Optional[Callable[[Dict[str, object]], Dict[str, object]]],
                 archs=None) -> Dict[str, object]:
    """Run the node benchmark: one ``node_driver(spec)`` per architecture, then the figures.

    ``node_driver`` runs vo_node and its camera for one spec and returns the raw records
    (:func:`node_result`'s ``raw``): :func:`tcsfm_ros.ros.bench_node.run_driver`, which
    ``tcsfm bench`` hands in where rclpy is importable; None: the section is skipped.
    """
    if node_driver is None:
        return {'skipped': 'no ROS harness (tcsfm bench runs tcsfm_ros.ros.bench_node where '
                           'rclpy is importable)'}
    # (label, architecture, vo_node's executor): the shipped size also with the Python
    # single-threaded executor, the one an rclpy older than Kilted has (the A/B of the hand-off).
    archs = archs or ([('tiny (quick test)', {'image_height': 64, 'image_width': 192,
                                              'encoder_width': 8,
                                              'egomotion_channels': [8] * 7}, 'auto')]
                      if quick else
                      [('shipped architecture 64x192', SHIPPED_ARCH, 'auto'),
                       ('shipped architecture 64x192, single_threaded executor', SHIPPED_ARCH,
                        'single_threaded'),
                       ('authors architecture 192x640', FULL_ARCH, 'auto')])
    out = {}
    for label, arch, executor in archs:
        full = arch is FULL_ARCH
        spec = {'model': arch, 'threads': threads, 'image_size': list(NODE_IMAGE_SIZE),
                'executor': executor,
                'latency_frames': 5 if quick else (8 if full else 22),
                'sustained_frames': 8 if quick else (12 if full else 60),
                'rate_hz': 30.0, 'timeout_s': 60.0, 'drain_s': 60.0 if not full else 120.0,
                'harness_timeout_s': 600}
        result = node_result(node_driver(spec), spec)
        result['label'] = label
        result['conditions'] = (
            f'vo_node (executor {result["executor"]}, as its main; inference.backend auto: '
            f'{result["backend"]}) in one process, the camera '
            f'and the Odometry recorder in a second, over Fast DDS on loopback in a private '
            f'network namespace; rgb8 {NODE_IMAGE_SIZE[1]}x{NODE_IMAGE_SIZE[0]} images with '
            f'CameraInfo; latency: one frame in flight; end to end: from the image stamp (the '
            f'camera starts building its messages) to the Odometry received (its bytes reach '
            f'the recorder, a raw subscription); camera publish: building and publishing the '
            f'CameraInfo and the image; overhead: from the image handed to DDS (its publish '
            f'call returned) to the Odometry received, minus the tracker; sustained: '
            f'{spec["sustained_frames"]} frames published at {spec["rate_hz"]:g} Hz')
        out[label] = result
    return out
