"""Typed training configuration: ``{train: {...}, data: {...}}`` plus the core sections.

A training YAML file is a *delta* on the defaults below and on the core defaults of
:class:`tcsfm_ros.core.config.Config` (``model``, ``egomotion``, ``loss``, ``scale`` ...)::

    train: {steps: 2000, batch_size: 4}
    data: {source: synthetic, train_sequences: [0, 1, 2], val_sequences: [100]}
    model: {image_height: 64, image_width: 192, encoder_width: 16}
    loss: {preset: paper, supervised_depth_weight: 0.02}

Command-line overrides are dotted ``key=value`` strings whose values are parsed as YAML,
exponent floats included (``train.steps=200``, ``train.egomotion_lr=1e-3``,
``loss.preset=authors_code``, ``data.train_sequences=[0,1]``); they are parsed by
:func:`tcsfm_ros.core.config.parse_overrides`. Every error is a :class:`ConfigError` naming the
dotted key.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Tuple

import yaml

from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.core.overrides import apply_overrides, read_yaml


DATA_SOURCES = ('kitti_odometry', 'synthetic', 'folder', 'bag', 'kitti_raw', 'robotcar')
_TRAINING_SECTIONS = ('train', 'data')


def _require(condition: bool, name: str, message: str, value) -> None:
    if not condition:
        raise ConfigError(f'{name}: {message}, got {value!r}')


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class TrainSettings:
    """The optimisation loop (DESIGN.md §1 for the paper's values).

    Attributes:
        steps: optimiser steps of the whole run; when > 0 it wins over ``epochs``.
        epochs: run length in passes over the training windows (used when ``steps`` is 0);
            fractional values are allowed. The step count is ``ceil(epochs * steps/epoch)``.
        batch_size: windows per optimiser step *per process* (the global batch is this times
            the number of processes).
        depth_lr, egomotion_lr: Adam learning rates (paper 1e-4 and 2e-4).
        betas: Adam betas (paper (0.9, 0.999)).
        lr_halvings: the learning rates are halved this many times, at evenly spaced steps
            (paper 4: at 1/5, 2/5, 3/5 and 4/5 of the run).
        grad_clip_norm: clip the global gradient norm to this value (0 = no clipping).
        seed: seeds the weights, the data order and the augmentation (all reproducible).
        deterministic: ask torch for deterministic algorithms (exact resume; slower on GPU).
        amp: mixed precision for the *networks* on CUDA (the geometry and the losses stay in
            float32); ignored on CPU.
        flip_probability: per-window probability of a horizontal flip (images, loss images,
            depth, and ``cx -> W - 1 - cx``).
        jitter_probability: per-window probability of colour jitter (seen by the networks
            only; the loss compares the original images).
        brightness, contrast, saturation, hue: jitter ranges (monodepth2's values; the paper
            gives none): factors drawn from ``[1 - x, 1 + x]``, the hue shift from
            ``[-hue, hue]`` of a full turn.
        supervised_warmup_steps: for the first this many steps the supervised depth term
            uses ``supervised_warmup_weight`` instead of ``loss.supervised_depth_weight``
            (needs data with ground-truth depth; 0 = no warm-up).
        supervised_warmup_weight: the supervised depth weight during the warm-up.
        supervised_warmup_pose_weight: the supervised pose weight during the warm-up (replaces
            ``loss.supervised_pose_weight`` there; needs ground-truth poses).
        log_every: scalars (loss terms, learning rates, speed) every this many steps.
        image_every: image panels (depth, warped source, masks) every this many steps
            (0 = never).
        val_every: validation every this many steps (0 = only at the end); the best
            validation loss so far is kept in ``checkpoints/best.pt``.
        val_batches: at most this many validation batches per process (0 = all).
        checkpoint_every: ``checkpoints/last.pt`` every this many steps (always at the end).
        tensorboard: write TensorBoard event files when the ``tensorboard`` package is
            installed (scalars are always written to ``metrics.jsonl``).
        init_checkpoint: start from these weights instead of random ones (our format, or the
            authors' ``best_model.pt`` with ``init_preset``); the model config must match.
        init_preset: preset for an authors' checkpoint (``authors_kitti``).
        backend: ``torch.distributed`` backend under torchrun: ``auto`` (nccl on CUDA, gloo
            otherwise), ``gloo`` or ``nccl``.

    """

    steps: int = 0
    epochs: float = 20.0
    batch_size: int = 4
    depth_lr: float = 1e-4
    egomotion_lr: float = 2e-4
    betas: Tuple[float, float] = (0.9, 0.999)
    lr_halvings: int = 4
    grad_clip_norm: float = 0.0
    seed: int = 0
    deterministic: bool = False
    amp: bool = True
    flip_probability: float = 0.5
    jitter_probability: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.1
    supervised_warmup_steps: int = 0
    supervised_warmup_weight: float = 1.0
    supervised_warmup_pose_weight: float = 0.0
    log_every: int = 10
    image_every: int = 200
    val_every: int = 500
    val_batches: int = 0
    checkpoint_every: int = 500
    tensorboard: bool = True
    init_checkpoint: Optional[str] = None
    init_preset: Optional[str] = None
    backend: str = 'auto'

    def __post_init__(self):
        """Validate every field."""
        s = 'train'
        _require(_is_int(self.steps) and self.steps >= 0, f'{s}.steps',
                 'must be an integer >= 0 (0: use train.epochs)', self.steps)
        _require(_is_number(self.epochs) and self.epochs >= 0, f'{s}.epochs',
                 'must be a number >= 0', self.epochs)
        _require(self.steps > 0 or self.epochs > 0, f'{s}.steps',
                 'train.steps or train.epochs must be positive', self.steps)
        _require(_is_int(self.batch_size) and self.batch_size >= 1, f'{s}.batch_size',
                 'must be an integer >= 1', self.batch_size)
        for name in ('depth_lr', 'egomotion_lr'):
            value = getattr(self, name)
            _require(_is_number(value) and 0 < value < 1, f'{s}.{name}', 'must be in (0, 1)',
                     value)
        betas = tuple(self.betas) if isinstance(self.betas, (list, tuple)) else self.betas
        _require(isinstance(betas, tuple) and len(betas) == 2
                 and all(_is_number(b) and 0 <= b < 1 for b in betas), f'{s}.betas',
                 'must be two numbers in [0, 1)', self.betas)
        object.__setattr__(self, 'betas', tuple(float(b) for b in betas))
        for name in ('lr_halvings', 'supervised_warmup_steps', 'image_every', 'val_every',
                     'val_batches', 'seed'):
            value = getattr(self, name)
            _require(_is_int(value) and value >= 0, f'{s}.{name}', 'must be an integer >= 0',
                     value)
        for name in ('log_every', 'checkpoint_every'):
            value = getattr(self, name)
            _require(_is_int(value) and value >= 1, f'{s}.{name}', 'must be an integer >= 1',
                     value)
        for name in ('flip_probability', 'jitter_probability'):
            value = getattr(self, name)
            _require(_is_number(value) and 0 <= value <= 1, f'{s}.{name}',
                     'must be in [0, 1]', value)
        for name in ('brightness', 'contrast', 'saturation'):
            value = getattr(self, name)
            _require(_is_number(value) and 0 <= value < 1, f'{s}.{name}', 'must be in [0, 1)',
                     value)
        _require(_is_number(self.hue) and 0 <= self.hue <= 0.5, f'{s}.hue',
                 'must be in [0, 0.5]', self.hue)
        for name in ('grad_clip_norm', 'supervised_warmup_weight',
                     'supervised_warmup_pose_weight'):
            value = getattr(self, name)
            _require(_is_number(value) and 0 <= value < float('inf'), f'{s}.{name}',
                     'must be a finite number >= 0', value)
        for name in ('deterministic', 'amp', 'tensorboard'):
            _require(isinstance(getattr(self, name), bool), f'{s}.{name}', 'must be true/false',
                     getattr(self, name))
        for name in ('init_checkpoint', 'init_preset'):
            value = getattr(self, name)
            _require(value is None or isinstance(value, str), f'{s}.{name}',
                     'must be a string or null', value)
        _require(self.backend in ('auto', 'gloo', 'nccl'), f'{s}.backend',
                 "must be 'auto', 'gloo' or 'nccl'", self.backend)


@dataclass(frozen=True)
class DataSettings:
    """Where the training windows come from.

    Attributes:
        source: ``kitti_odometry`` (``root/sequences/NN``), ``synthetic`` (the procedural
            driving world, rendered at the model's size), ``folder`` (image folders under
            ``root``, each with ``intrinsics_file``) or ``bag`` (ROS 1 / ROS 2 bags: the
            frames the node would track, :func:`tcsfm_ros.data.bag_sequence.
            read_bag_segments`; ``root`` is a bag or a folder of bags, the sequences are bag
            paths relative to it, ``'.'`` the root bag itself), ``kitti_raw`` (KITTI raw
            drives, ``root/<date>/<drive>_sync``, camera ``data.camera``, depth where the
            drive has it) or ``robotcar`` (Oxford RobotCar image folders under ``root``, e.g.
            ``<traversal>/stereo/centre``, with the SDK's ``data.camera_models``).
        root: dataset root (KITTI odometry root; the parent of the image folders); required
            by those two sources (checked when the data is built).
        train_sequences, val_sequences: the split, by sequence: KITTI sequence numbers
            (``['00', '02']``), synthetic seeds (``[0, 1]``), or folder names under ``root``.
            An empty ``val_sequences`` disables validation (and ``best.pt``).
        camera: KITTI odometry camera (0/1 gray, 2/3 colour).
        frames: frames per synthetic sequence.
        moving_objects: independently moving vehicles per synthetic sequence (0: none).
        tall_vehicle_share: chance that a synthetic moving vehicle is a van, lorry or bus
            instead of a car (``SyntheticConfig.tall_vehicle_share``).
        speed_factor, frame_rate_hz, camera_height_m, pitch_deg, roll_deg, hfov_deg: the
            synthetic world's ranges (``SyntheticConfig``, :mod:`tcsfm_ros.data.synthetic.
            mounting`): each a number or a ``[low, high]`` pair drawn per sequence from its
            seed (cruising-speed factor; frame rate, Hz, null = 10; camera height, m; pitch and
            roll, degrees; horizontal field of view, degrees, null = KITTI 00's lens).
        max_frames: use at most the first this many frames of every sequence (0 = all).
        intrinsics_file: per-folder intrinsics file name (``folder`` source).
        image_topic, info_topic: the ``bag`` source's Image/CompressedImage and CameraInfo
            topics (null: the bag's only image topic and its CameraInfo).
        val_fraction: ``bag`` source: hold back this last fraction of every training bag's
            frames for validation (0: none; a split point, so no window crosses it).
        camera_models: the RobotCar SDK's ``models`` folder (``robotcar`` source).
        window: frames per window (3: target in the middle, as the paper).
        stride: frame step inside a window.
        num_workers: DataLoader worker processes per training process.

    """

    source: str = 'kitti_odometry'
    root: Optional[str] = None
    train_sequences: Tuple = ('00', '02', '05', '06', '07', '08')
    val_sequences: Tuple = ('09',)
    camera: int = 2
    frames: int = 200
    moving_objects: int = 0
    tall_vehicle_share: float = 0.0
    speed_factor: Any = 1.0
    frame_rate_hz: Any = None
    camera_height_m: Any = 1.65
    pitch_deg: Any = 0.0
    roll_deg: Any = 0.0
    hfov_deg: Any = None
    max_frames: int = 0
    intrinsics_file: str = 'intrinsics.yaml'
    image_topic: Optional[str] = None
    info_topic: Optional[str] = None
    val_fraction: float = 0.0
    camera_models: Optional[str] = None
    window: int = 3
    stride: int = 1
    num_workers: int = 2

    def __post_init__(self):
        """Validate every field."""
        s = 'data'
        _require(self.source in DATA_SOURCES, f'{s}.source', f'must be one of {DATA_SOURCES}',
                 self.source)
        _require(self.root is None or isinstance(self.root, str), f'{s}.root',
                 'must be a path string or null', self.root)
        for name in ('train_sequences', 'val_sequences'):
            value = getattr(self, name)
            _require(isinstance(value, (list, tuple)), f'{s}.{name}', 'must be a list', value)
            value = tuple(value)
            if self.source == 'synthetic':
                _require(all(_is_int(v) and v >= 0 for v in value), f'{s}.{name}',
                         'must be a list of integer seeds >= 0 for the synthetic source', value)
            else:
                _require(all(isinstance(v, (str, int)) and not isinstance(v, bool)
                             for v in value), f'{s}.{name}',
                         'must be a list of sequence names', value)
                value = tuple(str(v) for v in value)
            object.__setattr__(self, name, value)
        _require(len(self.train_sequences) > 0, f'{s}.train_sequences',
                 'must name at least one sequence', self.train_sequences)
        overlap = sorted(set(map(str, self.train_sequences)) & set(map(str, self.val_sequences)))
        _require(not overlap, f'{s}.val_sequences',
                 f'must not share sequences with data.train_sequences ({overlap})',
                 self.val_sequences)
        _require(self.camera in (0, 1, 2, 3) and _is_int(self.camera), f'{s}.camera',
                 'must be 0, 1, 2 or 3', self.camera)
        _require(_is_int(self.frames) and self.frames >= 3, f'{s}.frames',
                 'must be an integer >= 3', self.frames)
        _require(_is_int(self.moving_objects) and self.moving_objects >= 0,
                 f'{s}.moving_objects', 'must be an integer >= 0', self.moving_objects)
        _require(_is_number(self.tall_vehicle_share) and 0 <= self.tall_vehicle_share <= 1,
                 f'{s}.tall_vehicle_share', 'must be a number in [0, 1]',
                 self.tall_vehicle_share)
        from tcsfm_ros.data.synthetic.mounting import check_range, RANGE_FIELDS
        for name in RANGE_FIELDS:
            try:
                object.__setattr__(self, name, check_range(name, getattr(self, name)))
            except ValueError as error:
                raise ConfigError(f'{s}.{error}') from None
        _require(_is_int(self.max_frames) and self.max_frames >= 0, f'{s}.max_frames',
                 'must be an integer >= 0', self.max_frames)
        _require(isinstance(self.intrinsics_file, str) and self.intrinsics_file,
                 f'{s}.intrinsics_file', 'must be a file name', self.intrinsics_file)
        for name in ('image_topic', 'info_topic'):
            _require(getattr(self, name) is None or isinstance(getattr(self, name), str),
                     f'{s}.{name}', 'must be a topic name or null', getattr(self, name))
        _require(self.camera_models is None or isinstance(self.camera_models, str),
                 f'{s}.camera_models', 'must be a folder path or null', self.camera_models)
        _require(_is_number(self.val_fraction) and 0 <= self.val_fraction < 1,
                 f'{s}.val_fraction', 'must be a number in [0, 1)', self.val_fraction)
        _require(_is_int(self.window) and self.window >= 3 and self.window % 2 == 1,
                 f'{s}.window', 'must be an odd integer >= 3', self.window)
        for name in ('stride',):
            _require(_is_int(self.stride) and self.stride >= 1, f'{s}.{name}',
                     'must be an integer >= 1', self.stride)
        _require(_is_int(self.num_workers) and self.num_workers >= 0, f'{s}.num_workers',
                 'must be an integer >= 0', self.num_workers)


@dataclass(frozen=True)
class TrainingConfig:
    """The core :class:`Config` (embedded in checkpoints) plus the training sections."""

    core: Config = field(default_factory=Config)
    train: TrainSettings = field(default_factory=TrainSettings)
    data: DataSettings = field(default_factory=DataSettings)

    def to_dict(self) -> Dict[str, Dict[str, Any]]:
        """Return the resolved config as one nested dict of plain types (YAML safe)."""
        out = {name: _plain_section(getattr(self, name)) for name in _TRAINING_SECTIONS}
        out.update(self.core.to_dict())
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> 'TrainingConfig':
        """Build from a nested mapping (a delta on the defaults); unknown keys raise."""
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(f'config must be a mapping of sections, got {type(data).__name__}')
        sections = {}
        for name, section_type in (('train', TrainSettings), ('data', DataSettings)):
            values = data.get(name) or {}
            if not isinstance(values, Mapping):
                raise ConfigError(f'{name}: must be a mapping of fields, got {values!r}')
            known = {f.name for f in dataclasses.fields(section_type)}
            unknown = sorted(set(values) - known)
            if unknown:
                raise ConfigError(f'{name}.{unknown[0]}: unknown field (known: {sorted(known)})')
            sections[name] = section_type(**values)
        core = Config.from_dict({k: v for k, v in data.items() if k not in _TRAINING_SECTIONS})
        return cls(core=core, **sections)

    def with_overrides(self, overrides: Mapping[str, Any]) -> 'TrainingConfig':
        """Return a copy with dotted overrides (``{'train.steps': 200}``) applied.

        The same code as :meth:`Config.with_overrides` (``core.config.apply_overrides``),
        over the core sections plus ``train`` and ``data``.
        """
        sections = {f.name: getattr(self.core, f.name) for f in dataclasses.fields(self.core)}
        sections.update((name, getattr(self, name)) for name in _TRAINING_SECTIONS)
        return TrainingConfig.from_dict(apply_overrides(self.to_dict(), sections, overrides))


def _plain_section(section) -> Dict[str, Any]:
    values = {}
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        values[f.name] = list(value) if isinstance(value, tuple) else value
    return values


def load_training_config(path=None, overrides: Optional[Mapping[str, Any]] = None
                         ) -> TrainingConfig:
    """Read a training YAML file (a delta on the defaults; none = the defaults) + overrides."""
    data: Any = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f'{path}: config file not found')
        try:
            data = read_yaml(path.read_text()) or {}
        except yaml.YAMLError as error:
            raise ConfigError(f'{path}: not valid YAML: {error}') from None
    config = TrainingConfig.from_dict(data)
    return config.with_overrides(overrides) if overrides else config
