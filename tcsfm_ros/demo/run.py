"""``run_demo``: the README's main job from start to end (see :mod:`tcsfm_ros.demo`)."""

from dataclasses import dataclass
from pathlib import Path
import shutil
import time
from typing import Callable, Optional

from tcsfm_ros.demo.drive import (DEFAULT_FRAMES, DEFAULT_MOVING_OBJECTS, DEFAULT_SEED, DEMO_FILES,
                                  DemoError, DemoRun)
from tcsfm_ros.demo.outputs import write_outputs
from tcsfm_ros.replay import OUTPUT_FILES, ReplayResult
from tcsfm_ros.shipped_model import find_shipped_model, no_model_message


@dataclass
class DemoResult:
    """The report :func:`run_demo` wrote, and what was sent to and received from the node."""

    result: ReplayResult
    frames_sent: int
    frames_received: Optional[int]
    frames_tracked: int
    node_returncode: Optional[int]


def _clear(out: Path) -> None:
    """Remove what an earlier demo wrote to ``out`` (only the demo's own file names)."""
    for name in list(OUTPUT_FILES) + list(DEMO_FILES):
        path = out / name.rstrip('/')
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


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
    run = DemoRun(out, model_path, rate, device, time.monotonic())
    run.config = load_checkpoint(model_path).run_config  # what vo_node runs it with
    run.render(frames, seed, moving_objects, log)
    live = run.live(node_timeout_s, idle_timeout_s, log)
    result = write_outputs(run, live, preview_every, video)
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
