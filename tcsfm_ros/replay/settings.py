"""What a replay is asked to do (:class:`ReplaySettings`), its errors, model and config."""

from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.core.config import Config, ConfigError, parse_overrides as parse_config_overrides
from tcsfm_ros.core.device import select_device as core_select_device
from tcsfm_ros.shipped_model import find_shipped_model, no_model_message

# vo_node's defaults (tcsfm_ros.ros.params.NodeParameters; a test keeps them equal).
ODOM_FRAME, BASE_FRAME = 'odom', 'base_link'
PATH_MAX_LENGTH = 1000

#: The node's default topic names, which the output bag uses.
TOPICS = {'odom': '/odom', 'path': '/path', 'depth': '/depth/image',
          'depth_info': '/depth/camera_info', 'tf': '/tf'}


#: What :func:`tcsfm_ros.replay.replay` writes into its output folder.
OUTPUT_FILES = {
    'odom_T_base.kitti.txt': 'odom_T_base of every tracked frame, KITTI rows (frames.csv maps '
                             'rows to frames)',
    'odom_T_base.tum.txt': 'the same with stamps (s): stamp tx ty tz qx qy qz qw',
    'camera.kitti.txt': 'camera poses relative to the first tracked camera pose (KITTI '
                        'poses/NN.txt convention)',
    'frames.csv': 'one row per image message: index, stamp, status (tracked | gap), reason, '
                  "and the sources of a tracked frame's rotation, direction and step, the "
                  'geometric fallback and inliers',
    'bag/': 'ROS 2 bag (MCAP): /odom, /path, /depth/image, /depth/camera_info, /tf, /clock',
    'depth/': 'colour-mapped inverse-depth PNGs (every preview_every-th tracked frame)',
    'depth.mp4': 'input image over its depth, every tracked frame (mp4v)',
    'trajectory.png': 'top-down (x forward, y left) trajectory, with ground truth if given',
    'metrics.json': 'ATE, t_err/r_err, RPE (raw, scale- and Sim3-aligned), gaps, timings, '
                    'frames per source of the scale, rotation, direction and step, fallbacks',
    'report.md': 'the same, for people',
}


class ReplayError(RuntimeError):
    """Replay cannot start or finish; the message says what to change."""


class ReplayStopped(ReplayError):
    """The bag broke partway (truncated, a corrupt chunk or page); the message names it.

    Every output was written for the messages before the break: ``result`` is the
    :class:`~tcsfm_ros.replay.results.ReplayResult` of those (its last record is the gap that
    says where reading stopped).
    """

    def __init__(self, message: str, result):
        """Keep ``result`` with the message."""
        super().__init__(message)
        self.result = result


def _stderr(line: str) -> None:
    import sys
    print(line, file=sys.stderr)


@dataclass
class ReplaySettings:
    """Everything :func:`tcsfm_ros.replay.replay` can be told besides the bag and the folder.

    Attributes:
        image_topic: Image or CompressedImage topic (None: the bag's only one).
        info_topic: its CameraInfo topic (None: the sibling ``camera_info`` or the only one).
        gt_poses: KITTI pose file (or ``(N,4,4)`` array), row i = image message i.
        gt_topic: PoseStamped / PoseWithCovarianceStamped / TransformStamped / Odometry topic
            of the bag, or a TF topic with ``gt_parent``/``gt_child``; associated to the frame
            stamps (exact, else interpolated between neighbours; none outside the span).
        gt_parent: TF chain parent frame.
        gt_child: TF chain child frame.
        gt_frame: the GT is the pose of the ``'camera'`` (optical frame) or the ``'base'``.
        gt_auto: without any of the above, use the bag's only pose topic (and say so).
        model: checkpoint (None: the shipped model); ignored with ``networks``.
        preset: config preset for the authors' checkpoints (``'authors_kitti'``).
        networks: ``(depth, egomotion)`` modules to use instead of a checkpoint (with
            ``config``, which is then used as is).
        config: the full config with injected ``networks`` (else the checkpoint's
            :attr:`~tcsfm_ros.core.checkpoint.Checkpoint.run_config`, what the node runs).
        overrides: dotted config overrides (``{'egomotion.iterations': 1}``) on top.
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.
        progress: show a tqdm progress bar with the rate.
        max_frames: stop after this many image messages (every output is written for them);
            0 (default) reads the whole topic.
        path_max_length: poses kept in ``/path`` (the node's bound).
        preview_every: write a depth PNG every this many tracked frames (0: none).
        video: write ``depth.mp4``.
        storage: output bag storage, ``'mcap'`` or ``'sqlite3'``.
        overwrite: replace earlier outputs in the folder instead of refusing.
        log: where notes for the user go (which ground truth was chosen); stderr by default.

    """

    image_topic: Optional[str] = None
    info_topic: Optional[str] = None
    gt_poses: Union[str, os.PathLike, np.ndarray, None] = None
    gt_topic: Optional[str] = None
    gt_parent: Optional[str] = None
    gt_child: Optional[str] = None
    gt_frame: str = 'camera'
    gt_auto: bool = True
    model: Union[str, os.PathLike, None] = None
    preset: Optional[str] = None
    networks: Any = None
    config: Optional[Config] = None
    overrides: Optional[Dict[str, Any]] = None
    device: str = 'auto'
    progress: bool = True
    max_frames: int = 0
    path_max_length: int = PATH_MAX_LENGTH
    preview_every: int = 5
    video: bool = True
    storage: str = 'mcap'
    overwrite: bool = False
    log: Callable[[str], None] = _stderr

    def validate(self) -> None:
        """Raise :class:`ReplayError` for contradicting ground-truth choices."""
        if self.gt_poses is not None and (self.gt_topic is not None
                                          or self.gt_parent is not None):
            raise ReplayError('give ground truth either as a poses file or as a bag topic')
        if (self.gt_parent is None) != (self.gt_child is None):
            raise ReplayError('a TF ground truth needs both gt_parent and gt_child')
        if not isinstance(self.max_frames, int) or self.max_frames < 0:
            raise ReplayError(f'max_frames must be an integer >= 0 (0: all), got '
                              f'{self.max_frames!r}')
        if self.gt_frame not in ('camera', 'base'):
            raise ReplayError(f"gt_frame must be 'camera' or 'base', got {self.gt_frame!r}")

    @property
    def wants_automatic_gt(self) -> bool:
        """Return whether no ground truth was given and the bag's only pose topic may serve."""
        return self.gt_auto and self.gt_poses is None and self.gt_topic is None \
            and self.gt_parent is None


def find_default_model() -> Optional[Path]:
    """Return the shipped model, or None (:func:`tcsfm_ros.shipped_model.find_shipped_model`)."""
    return find_shipped_model()


def select_device(name: str) -> torch.device:
    """Resolve ``auto|cpu|cuda|cuda:N`` as the node does (CUDA requested but absent: error)."""
    try:
        return core_select_device(name)
    except ValueError as error:
        raise ReplayError(str(error)) from None


def parse_overrides(items: Sequence[str]) -> Dict[str, Any]:
    """Parse ``['egomotion.iterations=1', 'scale.mode=fixed']`` (values read as YAML).

    :func:`tcsfm_ros.core.config.parse_overrides`; lists become tuples (the config's vector
    fields).
    """
    try:
        parsed = parse_config_overrides(items or ())
    except ConfigError as error:
        raise ReplayError(f'--set {error}') from None
    return {name: tuple(value) if isinstance(value, list) else value
            for name, value in parsed.items()}


def resolve_model(settings: ReplaySettings) -> Tuple[Any, Config, Optional[Path]]:
    """Return ``(networks, config, model path or None)`` for the settings.

    A checkpoint (``model`` or the shipped one) gives its ``run_config`` (what the node runs:
    the run defaults with its model and loss for ours, the whole preset for the authors') with
    the overrides; injected networks come with their ``config`` (overrides on top).
    """
    if settings.networks is not None:
        if settings.config is None:
            raise ReplayError('injected networks need their config')
        return settings.networks, settings.config.with_overrides(
            dict(settings.overrides or {})), None
    model_path = Path(settings.model) if settings.model is not None else find_default_model()
    if model_path is None:
        raise ReplayError(f'{no_model_message()}: pass --model PATH')
    checkpoint = load_checkpoint(model_path, settings.preset)
    return checkpoint.networks('cpu'), checkpoint.run_config.with_overrides(
        dict(settings.overrides or {})), model_path
