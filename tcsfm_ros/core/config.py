"""Typed configuration: every default and every validation rule of the core lives here.

Sections are frozen dataclasses; :class:`Config` groups them. Dotted names (``model.min_depth``,
``loss.geometric_weight`` ...) address fields from YAML, ROS parameters and the CLI, and every
validation error names the dotted field it is about.

Two named model presets exist: :func:`ModelConfig.authors_kitti` (the authors' released KITTI
odometry checkpoints: Euler parameterisation, their half-pixel warp, ~30 m depth unit) and the
default :class:`ModelConfig` (our models: SE(3) exponential, exact warp, metres). Two loss presets
exist: :func:`LossConfig.paper` (default) and :func:`LossConfig.authors_code`; see DESIGN.md §1.
"""

import dataclasses
from dataclasses import dataclass, field
import enum
import math
from typing import Any, Dict, Mapping

# The agreed import paths: ``from tcsfm_ros.core.config import ConfigError, parse_overrides``.
from tcsfm_ros.core.config_model import (enum_field as _enum_field,  # noqa: F401
                                         InferenceConfig, ModelConfig, Parameterisation,
                                         require as _require, WarpConventionName)
from tcsfm_ros.core.geometric import GeometryConfig
from tcsfm_ros.core.motion import MotionConfig, MotionModel  # noqa: F401
from tcsfm_ros.core.overrides import (apply_overrides, ConfigError,  # noqa: F401
                                      parse_overrides, read_yaml)


@dataclass(frozen=True)
class EgomotionConfig:
    """Feedback-coupled egomotion.

    Attributes:
        iterations: pose-network passes (4 on KITTI; pass i > 1 sees the re-synthesised source).
        average_forward_inverse: combine the forward and the negated inverse estimate.
        average: how the two are combined: ``se3`` (ours: the mean of the two transforms on
            SE(3), ``exp((log A + log B^-1) / 2)``) or ``vector`` (the authors' evaluation:
            ``(xi_fwd - xi_inv) / 2`` in the 6-vector, then mapped as ``integration`` says).
        integration: how a 6-vector becomes the frame-to-frame motion that is integrated:
            ``warp`` (ours: the exact inverse of the transform the view synthesis warps with,
            so the trajectory is the motion the networks are photometrically consistent
            with) or ``se3_exp`` (the authors' evaluation: the SE(3) exponential of the
            vector, translation first, whatever the model's parameterisation). The same for
            ``se3_exp`` models.
        window: ``causal`` (the source precedes the target; the default) or ``centred``
            (target between its neighbours, as the paper; output one frame late).
        refine: test-time pose refinement after the passes (and after PFT):
            ``off`` or ``photometric`` (Levenberg-Marquardt on SE(3) of each direction's
            pose alone, networks frozen, on the model's own view synthesis; kept only where
            it lowered the photometric error; :mod:`tcsfm_ros.core.refine`).
        refine_iterations: LM iterations (one warp each) at most per pyramid level.
        refine_levels: image pyramid levels, coarse to fine (1 = network resolution only).
        refine_huber: Huber threshold on the grey residual (intensities in [0, 1]).
        refine_damping: initial LM damping (relative to the Hessian's diagonal).
        refine_min_step: a level ends early once every step is below this (rad, depth units).

    """

    iterations: int = 4
    average_forward_inverse: bool = True
    average: str = 'se3'
    integration: str = 'warp'
    window: str = 'causal'
    refine: str = 'off'
    refine_iterations: int = 4
    refine_levels: int = 3
    refine_huber: float = 0.04
    refine_damping: float = 1e-4
    refine_min_step: float = 1e-5

    def __post_init__(self):
        """Validate every field."""
        _require(isinstance(self.iterations, int) and 1 <= self.iterations <= 32, 'egomotion',
                 'iterations', 'must be an integer in 1..32', self.iterations)
        _require(self.average in ('se3', 'vector'), 'egomotion', 'average',
                 "must be 'se3' (mean on SE(3)) or 'vector' ((xi_fwd - xi_inv) / 2)",
                 self.average)
        _require(self.integration in ('warp', 'se3_exp'), 'egomotion', 'integration',
                 "must be 'warp' (inverse of the warp transform) or 'se3_exp'",
                 self.integration)
        _require(self.window in ('causal', 'centred'), 'egomotion', 'window',
                 "must be 'causal' (sources before the target) or 'centred' (the paper's; "
                 'output one frame late)', self.window)
        if self.refine is False:  # YAML 1.1 reads a bare off as false (--set, params files)
            object.__setattr__(self, 'refine', 'off')
        _require(self.refine in ('off', 'photometric'), 'egomotion', 'refine',
                 "must be 'off' or 'photometric'", self.refine)
        _require(isinstance(self.refine_iterations, int) and 1 <= self.refine_iterations <= 100,
                 'egomotion', 'refine_iterations', 'must be an integer in 1..100',
                 self.refine_iterations)
        _require(isinstance(self.refine_levels, int) and 1 <= self.refine_levels <= 6,
                 'egomotion', 'refine_levels', 'must be an integer in 1..6', self.refine_levels)
        for name in ('refine_huber', 'refine_damping', 'refine_min_step'):
            value = getattr(self, name)
            _require(isinstance(value, (int, float)) and not isinstance(value, bool)
                     and 0.0 < value < float('inf'), 'egomotion', name,
                     'must be a positive finite number', value)


@dataclass(frozen=True)
class LossConfig:
    """The self-supervised objective (DESIGN.md §1 table); weights are dimensionless.

    Attributes:
        preset: name of the preset the values came from (``paper`` / ``authors_code`` /
            ``custom``); informational, recorded in checkpoints.
        l1_weight, ssim_weight: photometric mix ``l1*|I'-I| + ssim*(1-SSIM)/2``.
        smoothness_weight: edge-aware smoothness on mean-normalised disparity.
        smoothness_on_sources: also apply smoothness to the source disparities.
        geometric_weight: SC-SfMLearner geometric consistency (0 disables).
        self_discovered_mask: weight the photometric term by ``1 - depth inconsistency``.
        automask: monodepth2 identity automask with minimum reprojection over sources.
        inverse_weight: weight of the inverse (target->source) reconstruction term.
        inverse_l1_automask: the authors' L1-only automask on the inverse term.
        inverse_min_pixels: the inverse term is 0 when no more than this many pixels survive.
        pose_consistency_weight: weight of ``|xi_fwd + xi_inv|``.
        supervised_depth_weight: optional L1 on log depth against ground truth (0 = purely
            self-supervised; used only when a sample carries ground-truth depth).
        supervised_pose_weight: optional L1 on the final forward and inverse egomotion against
            ground-truth relative poses, in network output units (0 = purely self-supervised;
            used only when a sample carries ground-truth poses).
        supervised_pose_norm: ``l1`` (mean absolute residual) or ``l2`` (mean squared
            residual) for that term. L1 pulls every sample with the same force whatever its
            residual, so on mostly straight driving the rare turns barely move the rotation
            outputs; L2 weighs each sample by its residual.

    """

    preset: str = 'paper'
    l1_weight: float = 0.15
    ssim_weight: float = 0.85
    smoothness_weight: float = 0.05
    smoothness_on_sources: bool = False
    geometric_weight: float = 0.15
    self_discovered_mask: bool = True
    automask: bool = True
    inverse_weight: float = 1.0
    inverse_l1_automask: bool = False
    inverse_min_pixels: int = 0
    pose_consistency_weight: float = 0.0
    supervised_depth_weight: float = 0.0
    supervised_pose_weight: float = 0.0
    supervised_pose_norm: str = 'l1'

    def __post_init__(self):
        """Validate every field."""
        _require(self.supervised_pose_norm in ('l1', 'l2'), 'loss', 'supervised_pose_norm',
                 "must be 'l1' or 'l2'", self.supervised_pose_norm)
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type is float or f.type == 'float':
                _require(isinstance(value, (int, float)) and 0.0 <= value < float('inf'),
                         'loss', f.name, 'must be a finite non-negative number', value)
        _require(self.l1_weight + self.ssim_weight > 0.0, 'loss', 'l1_weight',
                 'l1_weight + ssim_weight must be positive', self.l1_weight)
        _require(isinstance(self.inverse_min_pixels, int) and self.inverse_min_pixels >= 0,
                 'loss', 'inverse_min_pixels', 'must be a non-negative integer',
                 self.inverse_min_pixels)

    @classmethod
    def paper(cls) -> 'LossConfig':
        """Return the loss as the paper describes it (the default)."""
        return cls()

    @classmethod
    def authors_code(cls) -> 'LossConfig':
        """Return the loss of the authors' KITTI training script (run_mono_exps_kitti.sh)."""
        return cls(preset='authors_code', smoothness_on_sources=True, geometric_weight=0.0,
                   self_discovered_mask=False, automask=False, inverse_weight=0.3,
                   inverse_l1_automask=True, inverse_min_pixels=10000,
                   pose_consistency_weight=5.0)

    @classmethod
    def from_preset(cls, name: str) -> 'LossConfig':
        """Return the named preset (``paper`` or ``authors_code``)."""
        presets = {'paper': cls.paper, 'authors_code': cls.authors_code}
        if name not in presets:
            raise ConfigError(f'loss.preset: {name!r} is not one of {sorted(presets)}')
        return presets[name]()


class ScaleMode(str, enum.Enum):
    """Where the metric scale of depth and translation comes from."""

    NETWORK = 'network'              # the network's own unit times model.depth_unit_m
    CAMERA_HEIGHT = 'camera_height'  # ground-plane camera height against a known height
    FIXED = 'fixed'                  # a user-given factor


@dataclass(frozen=True)
class ScaleConfig:
    """Scale recovery.

    Attributes:
        mode: see :class:`ScaleMode`.
        camera_height_m: known camera height above the road (KITTI 1.65 m, RobotCar 1.52 m).
        fixed_scale: metres per network unit in ``fixed`` mode.
        filter_window: median over this many most recent valid per-frame estimates.
        max_ground_angle_deg: ground normals must be within this angle of the expected one.
        min_ground_pixels: fewer ground pixels than this makes a frame's estimate invalid.
        ground_normals: how the surface normals of the ground test are computed: ``central``
            (ours: one cross product of central differences) or ``dnet`` (DNet's
            ``ScaleRecovery``, as the authors evaluate: the mean of four neighbour cross
            products, reflection-padded; :func:`tcsfm_ros.core.scale.dnet_surface_normals`).

    """

    mode: ScaleMode = ScaleMode.CAMERA_HEIGHT
    camera_height_m: float = 1.65
    fixed_scale: float = 1.0
    filter_window: int = 9
    max_ground_angle_deg: float = 5.0
    min_ground_pixels: int = 50
    ground_normals: str = 'central'

    def __post_init__(self):
        """Validate every field."""
        s = 'scale'
        object.__setattr__(self, 'mode', _enum_field(s, 'mode', ScaleMode, self.mode))
        for name in ('camera_height_m', 'fixed_scale'):
            value = getattr(self, name)
            _require(isinstance(value, (int, float)) and 0.0 < value < float('inf'), s, name,
                     'must be a positive finite number', value)
        _require(isinstance(self.filter_window, int) and self.filter_window >= 1, s,
                 'filter_window', 'must be an integer >= 1', self.filter_window)
        _require(0.0 < self.max_ground_angle_deg < 90.0, s, 'max_ground_angle_deg',
                 'must be in (0, 90) degrees', self.max_ground_angle_deg)
        _require(isinstance(self.min_ground_pixels, int) and self.min_ground_pixels >= 1, s,
                 'min_ground_pixels', 'must be an integer >= 1', self.min_ground_pixels)
        _require(self.ground_normals in ('central', 'dnet'), s, 'ground_normals',
                 "must be 'central' or 'dnet'", self.ground_normals)


@dataclass(frozen=True)
class CameraConfig:
    """Mounting of the camera on the robot (REP-103 base frame: x forward, y left, z up).

    Attributes:
        base_T_camera_xyz: camera optical centre in the base frame (m).
        base_T_camera_rpy: roll, pitch, yaw (rad, fixed axes X then Y then Z) of the camera's
            optical frame in the base frame; the default is the level REP-103 optical rotation.

    """

    base_T_camera_xyz: tuple = (0.0, 0.0, 0.0)
    base_T_camera_rpy: tuple = (-math.pi / 2, 0.0, -math.pi / 2)

    def __post_init__(self):
        """Validate every field."""
        for name in ('base_T_camera_xyz', 'base_T_camera_rpy'):
            value = tuple(float(v) for v in getattr(self, name))
            _require(len(value) == 3 and all(math.isfinite(v) for v in value), 'camera', name,
                     'must be three finite numbers', getattr(self, name))
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class InputConfig:
    """Pre-processing of incoming images.

    Attributes:
        stride: process every ``stride``-th frame (1 = all).
        crop: centre-crop to the network's aspect ratio (shifting cx, cy) instead of squashing.
        max_gap_s: a stamp more than this many seconds after the previous frame's restarts
            tracking (a paused bag, a camera that stalled: the motion in between is unknown);
            0 never restarts on a gap.
        flip_post_process: also run the depth network on the mirrored image and blend the two
            disparities (monodepth's post-processing, :func:`~tcsfm_ros.core.networks.depth.
            flip_post_process`); the blended depth is the one used for scale, egomotion and
            output. Doubles the depth network's cost. It refines the network's own prediction,
            so it cannot be combined with PFT (which replaces that prediction).
        resize: the filter that resizes the 8-bit image to the network input: ``area``
            (ours: OpenCV ``INTER_AREA``) or ``lanczos`` (Pillow ``LANCZOS``, as the authors'
            KITTI preprocessing; mono images are resized as one grey channel).
        jpeg_quality: 1..100 stores the resized 8-bit frame as a JPEG of this quality with
            Pillow's encoder and feeds the decoded frame to the networks (the authors' KITTI
            data are such JPEGs, quality 75, and their checkpoints were trained on them);
            0 (default) keeps it lossless.
        intrinsics_scaling: how K follows the resize: ``model`` (the model's convention:
            ``plain`` for the authors' warp, ``pixel_centre`` for ours), ``pixel_centre``
            (``cx' = (cx + 0.5) s - 0.5``) or ``plain`` (rows of K times the resize factors).

    """

    stride: int = 1
    crop: bool = False
    max_gap_s: float = 5.0
    flip_post_process: bool = False
    resize: str = 'area'
    jpeg_quality: int = 0
    intrinsics_scaling: str = 'model'

    def __post_init__(self):
        """Validate every field."""
        _require(isinstance(self.stride, int) and self.stride >= 1, 'input', 'stride',
                 'must be an integer >= 1', self.stride)
        _require(isinstance(self.max_gap_s, (int, float)) and not isinstance(self.max_gap_s, bool)
                 and math.isfinite(self.max_gap_s) and self.max_gap_s >= 0, 'input',
                 'max_gap_s', 'must be a finite number of seconds >= 0', self.max_gap_s)
        _require(isinstance(self.flip_post_process, bool), 'input', 'flip_post_process',
                 'must be true or false', self.flip_post_process)
        _require(self.resize in ('area', 'lanczos'), 'input', 'resize',
                 "must be 'area' (OpenCV INTER_AREA) or 'lanczos' (Pillow LANCZOS)", self.resize)
        _require(isinstance(self.jpeg_quality, int) and not isinstance(self.jpeg_quality, bool)
                 and 0 <= self.jpeg_quality <= 100, 'input', 'jpeg_quality',
                 'must be an integer in 0..100 (0 = no JPEG round trip)', self.jpeg_quality)
        _require(self.intrinsics_scaling in ('model', 'pixel_centre', 'plain'), 'input',
                 'intrinsics_scaling', "must be 'model', 'pixel_centre' or 'plain'",
                 self.intrinsics_scaling)


class PFTMode(str, enum.Enum):
    """Test-time parameter fine-tuning of the depth encoder."""

    OFF = 'off'
    PER_FRAME = 'per_frame'   # a fresh copy of the trained weights per window (the paper)
    CONTINUAL = 'continual'   # keep adapting one copy across the stream


#: Epochs averaged when ``pft.average_last`` is not given (fewer if ``pft.epochs`` is smaller).
PFT_AVERAGE_LAST = 5


@dataclass(frozen=True)
class PFTConfig:
    """Parameter fine-tuning (DESIGN.md §1).

    Attributes:
        mode: see :class:`PFTMode`.
        epochs: optimisation steps per window.
        average_last: average the predictions of this many last epochs (1..epochs); 0 (the
            default; None reads as 0) means min(5, epochs), so it follows ``epochs`` unless
            given. :attr:`averaged_epochs` is the resolved number.
        learning_rate: Adam learning rate on the depth encoder.
        prior_weight: weight of the (1 - SSIM)/2 prior towards the initial disparity.

    """

    mode: PFTMode = PFTMode.OFF
    epochs: int = 20
    average_last: int = 0
    learning_rate: float = 2e-4
    prior_weight: float = 0.1

    def __post_init__(self):
        """Validate every field."""
        s = 'pft'
        object.__setattr__(self, 'mode', _enum_field(s, 'mode', PFTMode, self.mode))
        _require(isinstance(self.epochs, int) and self.epochs >= 1, s, 'epochs',
                 'must be an integer >= 1', self.epochs)
        if self.average_last is None:  # not given: follows epochs (stored as 0, ROS-safe)
            object.__setattr__(self, 'average_last', 0)
        _require(isinstance(self.average_last, int) and not isinstance(self.average_last, bool)
                 and 0 <= self.average_last <= self.epochs, s, 'average_last',
                 f'must be an integer in 1..epochs ({self.epochs}), or 0 for min('
                 f'{PFT_AVERAGE_LAST}, epochs)', self.average_last)
        for name in ('learning_rate', 'prior_weight'):
            value = getattr(self, name)
            _require(isinstance(value, (int, float)) and 0.0 <= value < float('inf'), s, name,
                     'must be a finite non-negative number', value)

    @property
    def averaged_epochs(self) -> int:
        """Return how many last epochs are averaged: ``average_last``, or min(5, epochs) if 0."""
        return self.average_last or min(PFT_AVERAGE_LAST, self.epochs)


@dataclass(frozen=True)
class Config:
    """All core sections."""

    model: ModelConfig = field(default_factory=ModelConfig)
    egomotion: EgomotionConfig = field(default_factory=EgomotionConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    pft: PFTConfig = field(default_factory=PFTConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    # The dotted names input.* are the documented interface, hence the builtin's name.
    input: InputConfig = field(default_factory=InputConfig)  # noqa: A003
    motion: MotionConfig = field(default_factory=MotionConfig)  # core/motion.py
    geometry: GeometryConfig = field(default_factory=GeometryConfig)  # core/geometric.py
    inference: InferenceConfig = field(default_factory=InferenceConfig)

    def __post_init__(self):
        """Reject combinations of sections that cannot work together."""
        if self.input.flip_post_process and self.pft.mode != PFTMode.OFF:
            raise ConfigError(f'input.flip_post_process: cannot be combined with pft.mode='
                              f'{self.pft.mode.value} (PFT replaces the prediction the flip '
                              f'post-processing refines); set one of them off')

    @classmethod
    def run_defaults(cls, model: ModelConfig = None, loss: LossConfig = None) -> 'Config':
        """Return what our checkpoints run with (vo_node, replay, eval): defaults, camera on.

        The section defaults (the paper's pipeline, which the core's oracle and conformance
        tests pin) with the geometric stage and the road step on (``geometry.mode:
        essential``, ``geometry.step: road``): measured better on real KITTI 01 + 06, the
        camera-size held-out routes and the demo drive (docs/eval/geometry.md). ``model`` and
        ``loss`` are the checkpoint's (defaults when None). The authors' preset keeps the
        paper's pipeline exactly (:meth:`authors_kitti`).
        """
        return cls(model=model or ModelConfig(), loss=loss or LossConfig(),
                   geometry=GeometryConfig(mode='essential', step='road'))

    @classmethod
    def authors_kitti(cls) -> 'Config':
        """Return the authors' KITTI pipeline for their released checkpoints (``authors_kitti``).

        Their weights and output interpretation (:meth:`ModelConfig.authors_kitti`), their
        preprocessing (Pillow LANCZOS, a quality-75 JPEG round trip, plain K scaling), their
        2-frame window (the previous frame is the source), their ``(xi_fwd - xi_inv) / 2``
        average integrated with the SE(3) exponential, DNet's per-pair scale (1.65 m, lower
        median, no temporal filter) and their training loss; PFT settings as their
        ``run_sequential_optimization.py`` (off by default, as in their VO evaluation).
        ``docs/authors.md`` lists each choice with its source.
        """
        return cls(model=ModelConfig.authors_kitti(),
                   egomotion=EgomotionConfig(iterations=4, average_forward_inverse=True,
                                             average='vector', integration='se3_exp',
                                             window='causal'),
                   loss=LossConfig.authors_code(),
                   scale=ScaleConfig(mode=ScaleMode.CAMERA_HEIGHT, camera_height_m=1.65,
                                     filter_window=1, max_ground_angle_deg=5.0,
                                     min_ground_pixels=1, ground_normals='dnet'),
                   pft=PFTConfig(mode=PFTMode.OFF, epochs=20, average_last=5,
                                 learning_rate=2e-4, prior_weight=0.1),
                   input=InputConfig(resize='lanczos', jpeg_quality=75,
                                     intrinsics_scaling='plain'))

    def to_dict(self) -> Dict[str, Dict[str, Any]]:
        """Plain nested dict of built-in types (YAML/JSON/checkpoint safe)."""
        out = {}
        for section in dataclasses.fields(self):
            values = {}
            for f in dataclasses.fields(getattr(self, section.name)):
                value = getattr(getattr(self, section.name), f.name)
                if isinstance(value, enum.Enum):
                    value = value.value
                elif isinstance(value, tuple):
                    value = list(value)
                values[f.name] = value
            out[section.name] = values
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> 'Config':
        """Build from a nested mapping; unknown sections or fields raise :class:`ConfigError`.

        A ``loss.preset`` key selects the preset the other ``loss`` keys override.
        """
        if not isinstance(data, Mapping):
            raise ConfigError(f'config must be a mapping of sections, got {type(data).__name__}')
        sections = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(sections))
        if unknown:
            raise ConfigError(f'{unknown[0]}: unknown config section (known: {sorted(sections)})')
        built = {}
        for name, section_field in sections.items():
            values = data.get(name) or {}
            if not isinstance(values, Mapping):
                raise ConfigError(f'{name}: must be a mapping of fields, got {values!r}')
            section_type = section_field.default_factory().__class__
            known = {f.name for f in dataclasses.fields(section_type)}
            unknown = sorted(set(values) - known)
            if unknown:
                raise ConfigError(f'{name}.{unknown[0]}: unknown field (known: {sorted(known)})')
            if section_type is LossConfig and 'preset' in values:
                base = LossConfig.from_preset(values['preset'])
                built[name] = dataclasses.replace(base, **values)
            else:
                try:
                    built[name] = section_type(**values)
                except TypeError as error:
                    raise ConfigError(f'{name}: {error}') from None
        return cls(**built)

    def with_overrides(self, overrides: Mapping[str, Any]) -> 'Config':
        """Return a copy with dotted-name overrides applied (``{'egomotion.iterations': 1}``).

        See :func:`apply_overrides` (the one override implementation, shared with the training
        config).
        """
        sections = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return Config.from_dict(apply_overrides(self.to_dict(), sections, overrides))
