"""The demo's drive: render it into a bag, run ``vo_node`` on it over DDS (a process).

See :mod:`tcsfm_ros.demo` for the whole job; :mod:`tcsfm_ros.demo.outputs` writes what
was recorded.
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Dict, List, Optional

import numpy as np

from tcsfm_ros.core.config import Config
from tcsfm_ros.core.tracker import base_T_camera_matrix
from tcsfm_ros.replay import TOPICS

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


def base_T_camera(config: Config) -> np.ndarray:
    """Return the node's ``4x4`` base-to-camera-optical transform (m) of ``config.camera``."""
    return base_T_camera_matrix(config.camera)


def node_command(model: Path, image_topic: str, info_topic: str, device: str) -> List[str]:
    """Return the argv that starts ``vo_node`` for the demo (a process, as on a robot)."""
    return [sys.executable, '-m', 'tcsfm_ros.ros.vo_node_main', '--ros-args',
            '-p', f'model_path:={model}', '-p', 'queue.mode:=all', '-p', f'device:={device}',
            '-r', f'image:={image_topic}', '-r', f'camera_info:={info_topic}']


def start_node(command: List[str], log_path: Path, timeout_s: float):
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
    stop_node(process)
    raise DemoError(f'vo_node did not start within {timeout_s:g} s; see {log_path}')


def stop_node(process, timeout_s: float = 30.0) -> Optional[int]:
    """SIGINT the node (a clean shutdown), SIGKILL it if it hangs; return its status."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


@dataclass
class DemoRun:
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
        process = start_node(self.command, log_path, node_timeout_s)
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
            self.returncode = stop_node(process)
        self.timings['play_s'] = live.play_finished_s - live.play_started_s
        self.timings['live_s'] = live.finished_s - live.play_started_s
        if live.count(TOPICS['odom']) == 0:
            raise DemoError(f'vo_node published no {TOPICS["odom"]} ({live.stopped_because}); '
                            f'see {log_path}')
        return live
