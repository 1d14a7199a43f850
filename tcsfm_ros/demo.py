"""``tcsfm demo``: a synthetic drive through ``vo_node`` over real ROS 2, evaluated.

The README's main job, as a robot would run it:

1. render a drive through the procedural synthetic world (:mod:`tcsfm_ros.data.synthetic`) at
   the model's input size into a rosbag2 (``input_bag/``: rgb8 Image + CameraInfo, the exact
   ``world_T_camera`` on ``/ground_truth/pose``, ``/clock``);
2. start ``vo_node`` as its own process (``python -m tcsfm_ros.ros.vo_node``) with the model,
   ``queue.mode:=all`` (every frame processed) and the bag's camera topics remapped onto
   ``image``/``camera_info``; its log goes to ``vo_node.log``;
3. play the bag into it over DDS (:func:`tcsfm_ros.ros.play.play`: reliable keep-all,
   ``/clock``, at ``rate`` times real time) while recording what it publishes on its default
   topics (:data:`tcsfm_ros.replay.TOPICS`: ``/odom``, ``/path``, ``/depth/image``,
   ``/depth/camera_info``) as received, plus its ``/diagnostics`` counters;
4. write the report :func:`tcsfm_ros.replay.write_results` writes for ``tcsfm replay``:
   trajectories, ``frames.csv``, ``trajectory.png``, ``metrics.json``, ``report.md``, depth
   previews and ``depth.mp4``, with the metrics computed against the sequence's exact poses;
   the output bag ``bag/`` (MCAP with message schemas) holds the input topics and the node's
   messages as received, plus ``/tf`` (``odom`` -> ``base_link``) built from each ``/odom``.

rclpy is imported only by :func:`run_demo` (through :mod:`tcsfm_ros.ros.record`). Run it in a
loopback-only network namespace when testing (``make demo`` does): DDS discovers on every
interface.
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from tcsfm_ros.core.config import Config
from tcsfm_ros.core.tracker import base_T_camera_matrix
from tcsfm_ros.data.bags import pose_msg_to_matrix
from tcsfm_ros.replay import (DepthPreviews, FrameRecord, GroundTruth, node_config, OUTPUT_FILES,
                              ReplayResult, RunInfo, TOPICS, write_results)
from tcsfm_ros.shipped_model import find_shipped_model, no_model_message

#: A drive of 30 s at 10 Hz (about 250-350 m): KITTI's 100 m and 200 m segments fit.
DEFAULT_FRAMES = 300
#: Not a training (0-7), validation (100) or held-out (901-903) seed.
DEFAULT_SEED = 900
DEFAULT_MOVING_OBJECTS = 2

#: What the node publishes that the demo records (its default names) and their types.
RECORDED = {TOPICS['odom']: 'nav_msgs/msg/Odometry', TOPICS['path']: 'nav_msgs/msg/Path',
            TOPICS['depth']: 'sensor_msgs/msg/Image',
            TOPICS['depth_info']: 'sensor_msgs/msg/CameraInfo'}

#: What the demo writes besides :data:`tcsfm_ros.replay.OUTPUT_FILES`.
DEMO_FILES = {
    'input_bag/': 'the rendered drive: /camera/image_raw (rgb8), /camera/camera_info, '
                  '/ground_truth/pose (exact world_T_camera), /clock',
    'vo_node.log': "the node process's output",
}

#: The smallest size the drive is rendered at (width, height px): a camera's, like the
#: held-out twins' (config/heldout_synthetic_640.yaml).
CAMERA_SIZE = (640, 192)


class DemoError(RuntimeError):
    """The demo cannot run or its node failed; the message says what to do."""


@dataclass
class DemoResult:
    """The report :func:`run_demo` wrote, and what was sent to and received from the node."""

    result: ReplayResult
    frames_sent: int
    frames_received: Optional[int]
    frames_tracked: int
    node_returncode: Optional[int]


def base_T_camera(config: Config) -> np.ndarray:
    """Return the node's ``4x4`` base-to-camera-optical transform (m) of ``config.camera``."""
    return base_T_camera_matrix(config.camera)


def node_command(model: Path, image_topic: str, info_topic: str, device: str) -> List[str]:
    """Return the argv that starts ``vo_node`` for the demo (a process, as on a robot)."""
    return [sys.executable, '-m', 'tcsfm_ros.ros.vo_node', '--ros-args',
            '-p', f'model_path:={model}', '-p', 'queue.mode:=all', '-p', f'device:={device}',
            '-r', f'image:={image_topic}', '-r', f'camera_info:={info_topic}']


def _clear(out: Path) -> None:
    """Remove what an earlier demo wrote to ``out`` (only the demo's own file names)."""
    for name in list(OUTPUT_FILES) + list(DEMO_FILES):
        path = out / name.rstrip('/')
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _start_node(command: List[str], log_path: Path, timeout_s: float):
    """Start the node; return the process once it logged that it tracks (else DemoError)."""
    log = open(log_path, 'w', encoding='utf-8')
    environment = dict(os.environ, PYTHONUNBUFFERED='1')
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                               env=environment, start_new_session=True)
    log.close()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log_path.read_text(encoding='utf-8', errors='replace')
        if 'tracking on' in text:
            return process
        if process.poll() is not None:
            raise DemoError(f'vo_node exited with status {process.returncode} before it '
                            f'started; its output ({log_path}):\n{text[-3000:]}')
        time.sleep(0.1)
    _stop_node(process)
    raise DemoError(f'vo_node did not start within {timeout_s:g} s; see {log_path}')


def _stop_node(process, timeout_s: float = 30.0) -> Optional[int]:
    """SIGINT the node (a clean shutdown), SIGKILL it if it hangs; return its status."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def run_demo(out, model=None, frames: int = DEFAULT_FRAMES, seed: int = DEFAULT_SEED,
             moving_objects: int = DEFAULT_MOVING_OBJECTS, rate: float = 1.0,
             device: str = 'auto', preview_every: int = 10, video: bool = True,
             node_timeout_s: float = 180.0, idle_timeout_s: float = 60.0,
             log: Callable[[str], None] = print) -> DemoResult:
    """Render a drive, run it through ``vo_node`` over ROS 2, write the report to ``out``.

    Args:
        out: output folder (created; an earlier demo's files in it are replaced).
        model: checkpoint (None: the shipped model, :func:`find_shipped_model`).
        frames: frames to render (10 Hz).
        seed: the synthetic world's seed (town and route).
        moving_objects: independently moving cars.
        rate: playback speed factor (1: real time, as from a camera).
        device: the node's ``device`` parameter (``auto``, ``cpu``, ``cuda``, ``cuda:N``).
        preview_every: a depth PNG every this many tracked frames (0: none).
        video: write ``depth.mp4``.
        node_timeout_s: how long the node may take to start and to discover the player.
        idle_timeout_s: stop waiting for the node's outputs after this long without any.
        log: where progress lines go.

    Returns:
        A :class:`DemoResult`; its ``result.metrics`` are ``metrics.json``.

    Raises:
        DemoError: no model, or the node did not start or publish.

    """
    from tcsfm_ros.core.checkpoint import load_checkpoint

    if frames < 2:
        raise DemoError(f'frames must be at least 2, got {frames}')
    model_path = _model_path(model)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _clear(out)
    run = _Run(out, model_path, rate, device, time.monotonic())
    run.config = node_config(load_checkpoint(model_path).config)
    run.render(frames, seed, moving_objects, log)
    live = run.live(node_timeout_s, idle_timeout_s, log)
    result = _write(run, live, preview_every, video)
    metrics = result.metrics
    received = metrics['demo']['node_diagnostics'].get('received')
    return DemoResult(result, metrics['demo']['frames_sent'],
                      int(received) if received is not None else None, metrics['tracked'],
                      run.returncode)


def _model_path(model) -> Path:
    """Return the resolved checkpoint path (the shipped model by default) or raise DemoError."""
    model_path = Path(model) if model is not None else find_shipped_model()
    if model_path is None:
        raise DemoError(f'{no_model_message()}. The shipped model is models/tcsfm_synthetic.pt '
                        '(config/train_synthetic.yaml); pass --model PATH to use another.')
    if not model_path.is_file():
        raise DemoError(f'{model_path}: no such model file')
    return model_path.resolve()


@dataclass
class _Run:
    """One demo run's state, filled stage by stage (render, live, write)."""

    out: Path
    model_path: Path
    rate: float
    device: str
    started: float
    config: Optional[Config] = None
    sequence: Any = None
    images: Optional[Dict[int, np.ndarray]] = None
    input_bag: Optional[Path] = None
    image_topic: str = ''
    info_topic: str = ''
    command: Optional[List[str]] = None
    returncode: Optional[int] = None
    timings: Dict[str, float] = field(default_factory=dict)

    def render(self, frames: int, seed: int, moving_objects: int, log) -> None:
        """Render the drive at a camera's size (:data:`CAMERA_SIZE`) into ``input_bag/``.

        At least 640x192 (the model's input size when it is larger): the geometric stage works
        on the input image at its own resolution, and no camera is as small as the shipped
        model's 192x64 input.
        """
        from tcsfm_ros.data.bags import BagReader
        from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
        from tcsfm_ros.data.synthetic.bag import write_synthetic_bag
        width = max(CAMERA_SIZE[0], self.config.model.image_width)
        height = max(CAMERA_SIZE[1], self.config.model.image_height)
        self.sequence = SyntheticSequence(seed, SyntheticConfig(
            frames=frames, width=width, height=height, moving_objects=moving_objects))
        self.input_bag = self.out / 'input_bag'
        self.images = {}

        def keep(frame):
            self.images[frame.index] = frame.image
            if (frame.index + 1) % 50 == 0 or frame.index + 1 == frames:
                log(f'rendered {frame.index + 1}/{frames} frames')

        log(f'rendering {frames} frames of synthetic seed {seed} at {width}x{height} into '
            f'{self.input_bag}')
        write_synthetic_bag(self.sequence, self.input_bag, progress=keep)
        self.timings['render_s'] = time.monotonic() - self.started
        with BagReader(self.input_bag) as reader:
            topics = reader.topics()
        self.image_topic = next(t for t, m in topics.items() if m == 'sensor_msgs/msg/Image')
        self.info_topic = next(t for t, m in topics.items()
                               if m == 'sensor_msgs/msg/CameraInfo')

    def live(self, node_timeout_s: float, idle_timeout_s: float, log):
        """Start the node, play the bag into it and record what it publishes."""
        from tcsfm_ros.ros.record import play_and_record, RecordError
        self.command = node_command(self.model_path, self.image_topic, self.info_topic,
                                    self.device)
        log_path = self.out / 'vo_node.log'
        log(f'starting vo_node (model {self.model_path}, queue.mode all, device '
            f'{self.device}); log: {log_path}')
        tick = time.monotonic()
        process = _start_node(self.command, log_path, node_timeout_s)
        self.timings['node_start_s'] = time.monotonic() - tick
        try:
            live = play_and_record(self.input_bag, [self.image_topic, self.info_topic],
                                   RECORDED, TOPICS['odom'], rate=self.rate,
                                   discovery_timeout_s=node_timeout_s,
                                   idle_timeout_s=idle_timeout_s,
                                   node_alive=lambda: process.poll() is None, log=log)
        except RecordError as error:
            raise DemoError(f'{error} (node log: {log_path})') from None
        finally:
            self.returncode = _stop_node(process)
        self.timings['play_s'] = live.play_finished_s - live.play_started_s
        self.timings['live_s'] = live.finished_s - live.play_started_s
        if live.count(TOPICS['odom']) == 0:
            raise DemoError(f'vo_node published no {TOPICS["odom"]} ({live.stopped_because}); '
                            f'see {log_path}')
        return live


def _write_bag(run: _Run, live) -> Tuple[Dict[int, Any], Dict[int, Any], Dict[str, int]]:
    """Write ``bag/``: the input as played and the node's messages as received, plus ``/tf``.

    Returns the decoded Odometry and depth Image messages by stamp and the bag's counts.
    """
    from rosbags.highlevel import AnyReader
    from tcsfm_ros.data.bags import BagWriter

    writer = BagWriter(run.out / 'bag')
    decoded = []
    for message in live.messages:
        msg = writer.store.deserialize_cdr(message.data, message.msgtype)
        decoded.append((_stamp_ns(msg.header), message, msg))
    order = {topic: number for number, topic in enumerate(RECORDED)}
    decoded.sort(key=lambda item: (item[0], order[item[1].topic]))
    odometry: Dict[int, Any] = {}
    depths: Dict[int, Any] = {}
    try:
        with AnyReader([Path(run.input_bag)]) as reader:  # the input as played, for viewers
            for connection, stamp, data in reader.messages():
                if connection.topic != '/clock':
                    writer.write_serialized(connection.topic, connection.msgtype, data, stamp)
        for stamp, message, msg in decoded:
            writer.write_serialized(message.topic, message.msgtype, message.data, stamp)
            if message.topic == TOPICS['odom']:
                odometry[stamp] = msg
                # What the node's TF broadcaster sends with every pose (needs tf2_ros).
                writer.write_transform(TOPICS['tf'], stamp, msg.header.frame_id,
                                       msg.child_frame_id, pose_msg_to_matrix(msg.pose.pose))
            elif message.topic == TOPICS['depth']:
                depths[stamp] = msg
    finally:
        writer.close()
    return odometry, depths, dict(writer.counts)


def _records(run: _Run, odometry, depths, previews: DepthPreviews) -> List[FrameRecord]:
    """Return one record per rendered frame (tracked where an ``/odom`` came back)."""
    records: List[FrameRecord] = []
    for index, stamp_s in enumerate(run.sequence.stamps):
        stamp = int(round(stamp_s * 1e9))
        record = FrameRecord(index, stamp)
        msg = odometry.get(stamp)
        if msg is None:
            record.status, record.reason = 'gap', f'no {TOPICS["odom"]} received for this frame'
        else:
            record.status, record.odom_T_base = 'tracked', pose_msg_to_matrix(msg.pose.pose)
            record.scale_source = 'not published'
        records.append(record)
        depth = depths.get(stamp)
        if depth is not None and msg is not None:
            values = np.frombuffer(bytes(depth.data), np.float32).reshape(depth.height,
                                                                          depth.width)
            previews.add(index, stamp, values, run.images.get(index))
    previews.close()
    return records


def _demo_metrics(run: _Run, live, odometry) -> Dict[str, Any]:
    """Return the ``demo`` section of ``metrics.json``: what was sent, received, recorded."""
    index_of = {int(round(stamp * 1e9)): i for i, stamp in enumerate(run.sequence.stamps)}
    return {
        'what': 'a rendered synthetic drive played into vo_node over ROS 2 (DDS), its outputs '
                'recorded as received',
        'seed': run.sequence.seed,
        'rendered': {'frames': len(run.sequence), 'width': run.sequence.config.width,
                     'height': run.sequence.config.height},
        'rate': run.rate,
        'frames_sent': live.play.published.get(run.image_topic, 0),
        'node_command': run.command, 'node_returncode': run.returncode,
        'node_diagnostics': live.diagnostics,
        'recorded': {topic: live.count(topic) for topic in RECORDED},
        'stopped_because': live.stopped_because,
        'odom_for_unknown_stamps': len(sorted(set(odometry) - set(index_of))),
        'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', '0 (unset)'),
        'rmw_implementation': os.environ.get('RMW_IMPLEMENTATION', '(default)'),
        'phases_s': run.timings,
        'frame_wall_ms': 'interval between successive /odom arrivals at the recorder; wall_s '
                         'runs from the start of playback to the last /odom',
    }


def _write(run: _Run, live, preview_every: int, video: bool) -> ReplayResult:
    """Decode the recording, write the output bag, previews, trajectories and report."""
    tick = time.monotonic()
    odometry, depths, counts = _write_bag(run, live)
    previews = DepthPreviews(run.out, preview_every, video)
    records = _records(run, odometry, depths, previews)
    arrivals = sorted(m.received_s for m in live.messages if m.topic == TOPICS['odom'])
    run.timings['write_s'] = time.monotonic() - tick
    run.timings['total_s'] = time.monotonic() - run.started
    demo = _demo_metrics(run, live, odometry)
    truth = GroundTruth(list(run.sequence.world_T_camera),
                        f'synthetic sequence seed {demo["seed"]} (the exact world_T_camera of '
                        'the rendered camera; row i = frame i)', 'camera')
    info = RunInfo(run.input_bag, run.image_topic, run.config, base_T_camera(run.config),
                   run.model_path, live.diagnostics.get('device', 'unknown'), [],
                   list(1e3 * np.diff([live.play_started_s] + arrivals)),
                   (arrivals[-1] - live.play_started_s) if arrivals else 0.0, counts,
                   previews.previews,
                   title='tcsfm demo: a synthetic drive through vo_node over ROS 2',
                   extra={'demo': demo})
    result = write_results(run.out, records, truth, info)
    _append_report(run.out, demo, live)
    return result


def _append_report(out: Path, demo: Dict[str, Any], live) -> None:
    """Add the live run's own section to ``report.md``."""
    diagnostics = demo['node_diagnostics']
    lines = [
        '', '## The live run', '',
        f'`vo_node` ran as its own process (`{" ".join(demo["node_command"][1:])}`, exit '
        f'status {demo["node_returncode"]}); the rendered bag was played into it over DDS '
        f'(ROS_DOMAIN_ID {demo["ros_domain_id"]}, {demo["rmw_implementation"]}) and its '
        'outputs recorded as received.', '',
        '| | frames |', '|---|---|',
        f'| images played | {demo["frames_sent"]} |',
        f'| received by the node | {diagnostics.get("received", "n/a")} |',
        f'| processed (published) by the node | {diagnostics.get("processed", "n/a")} |',
        f'| dropped / rejected / failed | {diagnostics.get("dropped", "n/a")} / '
        f'{diagnostics.get("rejected", "n/a")} / {diagnostics.get("failed", "n/a")} |',
        f'| `/odom` recorded | {demo["recorded"].get(TOPICS["odom"], 0)} |', '',
        f'Recording stopped: {demo["stopped_because"]}. Node restarts: '
        f'{diagnostics.get("restarts", "n/a")}; median latency '
        f'{diagnostics.get("latency_ms_median", "n/a")} ms. Phases (s): '
        + ', '.join(f'{k} {v:.1f}' for k, v in demo['phases_s'].items()) + '.', '',
        'Frame timings above are the intervals between `/odom` arrivals (the node runs at '
        'the playback rate or its own speed, whichever is slower). The node publishes no '
        'per-stage timings or scale source; `tcsfm replay` on `input_bag/` gives them.', '']
    lines += [f'* `{name}`: {what}' for name, what in DEMO_FILES.items()]
    lines += ["* `bag/`: the input topics as played plus the node's `/odom`, `/path`, "
              '`/depth/image`, `/depth/camera_info` as received, and `/tf` (odom -> '
              'base_link) from each `/odom`; view it with `rviz2 -d config/vo.rviz` while '
              '`ros2 bag play out/demo/bag`, or open the MCAP in Foxglove.', '']
    with open(out / 'report.md', 'a', encoding='utf-8') as handle:
        handle.write('\n'.join(lines))
