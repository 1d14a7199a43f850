"""Validation helpers of the config sections; the model (with its enums) and inference sections.

:mod:`tcsfm_ros.core.config` re-exports everything here; import from there.
"""

from dataclasses import dataclass
import enum
import os

from tcsfm_ros.core.overrides import ConfigError


def enum_field(section: str, name: str, enum_type, value):
    """Return ``enum_type(value)``, or raise :class:`ConfigError` naming ``section.name``."""
    try:
        return enum_type(value)
    except ValueError:
        allowed = ', '.join(repr(m.value) for m in enum_type)
        raise ConfigError(f'{section}.{name}: {value!r} is not one of {allowed}') from None


def require(condition: bool, section: str, name: str, message: str, value):
    """Raise :class:`ConfigError` ``section.name: message, got value`` unless ``condition``."""
    if not condition:
        raise ConfigError(f'{section}.{name}: {message}, got {value!r}')


class Parameterisation(str, enum.Enum):
    """How a pose 6-vector ``xi`` = [t, r] becomes a transform, and how corrections combine.

    Both accumulate corrections additively in the 6-vector (``xi = sum_i dxi_i``).
    ``SE3_EXP`` maps it with the SE(3) exponential (our models); ``EULER_ADDITIVE`` with the
    authors' ``pose_vec2mat`` (their checkpoints).
    """

    SE3_EXP = 'se3_exp'
    EULER_ADDITIVE = 'euler_additive'


class WarpConventionName(str, enum.Enum):
    """Recorded sampling convention (see :mod:`tcsfm_ros.core.geometry.warp`)."""

    EXACT = 'exact'
    AUTHORS = 'authors'


@dataclass(frozen=True)
class ModelConfig:
    """Network architecture and output interpretation (embedded in every checkpoint).

    Attributes:
        image_height, image_width: network input size in pixels (multiples of 32).
        encoder_width: ResNet18 base width (64 = the standard network, 32 = narrow).
        egomotion_channels: output channels of the seven egomotion convolutions.
        min_depth, max_depth: depth range of the disparity head, in ``depth_unit_m`` units.
        depth_unit_m: metres per network depth/translation unit (1 for ours, 30 for theirs).
        translation_scale: multiplier on the egomotion translation output (authors 0.01 in
            their 30 m unit; 0.3 in metres is the same output range).
        rotation_scale: multiplier on the egomotion rotation output (rad; authors 0.01).
        parameterisation: see :class:`Parameterisation`.
        warp_convention: see :class:`WarpConventionName`.

    """

    image_height: int = 192
    image_width: int = 640
    encoder_width: int = 64
    egomotion_channels: tuple = (16, 32, 64, 128, 256, 256, 256)
    min_depth: float = 1.0
    max_depth: float = 80.0
    depth_unit_m: float = 1.0
    translation_scale: float = 0.3
    rotation_scale: float = 0.01
    parameterisation: Parameterisation = Parameterisation.SE3_EXP
    warp_convention: WarpConventionName = WarpConventionName.EXACT

    def __post_init__(self):
        """Validate every field."""
        s = 'model'
        for name in ('image_height', 'image_width'):
            value = getattr(self, name)
            require(isinstance(value, int) and value > 0 and value % 32 == 0, s, name,
                    'must be a positive multiple of 32', value)
        require(isinstance(self.encoder_width, int) and self.encoder_width >= 8
                and self.encoder_width % 2 == 0, s, 'encoder_width',
                'must be an even integer >= 8', self.encoder_width)
        channels = tuple(self.egomotion_channels)
        require(len(channels) == 7 and all(isinstance(c, int) and c > 0 for c in channels),
                s, 'egomotion_channels', 'must be seven positive integers', channels)
        object.__setattr__(self, 'egomotion_channels', channels)
        require(0.0 < self.min_depth < self.max_depth < float('inf'), s, 'min_depth',
                f'must satisfy 0 < min_depth < max_depth (max_depth={self.max_depth})',
                self.min_depth)
        require(self.depth_unit_m > 0.0, s, 'depth_unit_m', 'must be positive',
                self.depth_unit_m)
        for name in ('translation_scale', 'rotation_scale'):
            require(getattr(self, name) > 0.0, s, name, 'must be positive', getattr(self, name))
        object.__setattr__(self, 'parameterisation', enum_field(
            s, 'parameterisation', Parameterisation, self.parameterisation))
        object.__setattr__(self, 'warp_convention', enum_field(
            s, 'warp_convention', WarpConventionName, self.warp_convention))

    @classmethod
    def authors_kitti(cls) -> 'ModelConfig':
        """Return the preset of the authors' KITTI odometry checkpoints."""
        return cls(image_height=192, image_width=640, encoder_width=64,
                   min_depth=0.06, max_depth=2.67, depth_unit_m=30.0,
                   translation_scale=0.01, rotation_scale=0.01,
                   parameterisation=Parameterisation.EULER_ADDITIVE,
                   warp_convention=WarpConventionName.AUTHORS)


@dataclass(frozen=True)
class InferenceConfig:
    """How the tracker runs its networks.

    Attributes:
        dtype: ``float32`` (default) or ``float64`` (conformance checks and debugging:
            networks, images and geometry in double precision, several times slower).
        backend: ``auto`` (default): the fastest installed backend as measured (openvino,
            then onnxruntime; both pass the numerics tests against torch), torch where they
            cannot run (GPU, float64) or are not installed; or name one: ``torch``,
            ``onnxruntime``, ``openvino`` (:mod:`tcsfm_ros.core.backends`; extras, CPU
            float32; PFT's depth stays in torch).
        threads, inter_op_threads: intra-op and inter-op pools of every backend, set once at
            start-up (:mod:`tcsfm_ros.core.threads`); threads 0 = the cores the process may use.
        cache_dir: where onnxruntime and openvino keep the exported and compiled networks
            between starts (:mod:`tcsfm_ros.core.backend_cache`): ``''`` (default) the user
            cache folder (``$TCSFM_CACHE_DIR``, else ``$XDG_CACHE_HOME/tcsfm_ros``, else
            ``~/.cache/tcsfm_ros``), an absolute folder (``~`` expanded), or ``'none'``: no
            cache (not ``off``, which YAML and ROS parameters read as false).

    """

    dtype: str = 'float32'
    backend: str = 'auto'
    threads: int = 0
    inter_op_threads: int = 1
    cache_dir: str = ''

    def __post_init__(self):
        """Validate every field."""
        require(self.dtype in ('float32', 'float64'), 'inference', 'dtype',
                "must be 'float32' or 'float64'", self.dtype)
        require(self.backend in ('torch', 'onnxruntime', 'openvino', 'auto'), 'inference',
                'backend', "must be 'torch', 'onnxruntime', 'openvino' or 'auto'", self.backend)
        for name in ('threads', 'inter_op_threads'):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 1024,
                    'inference', name, 'must be an integer in 0..1024 (0 = automatic)', value)
        value = self.cache_dir
        require(isinstance(value, str) and (value in ('', 'none') or os.path.isabs(
            os.path.expanduser(value))) and '\0' not in value, 'inference', 'cache_dir',
            "must be '' (the user cache folder), 'none' or an absolute folder", value)
