"""ROS parameters of ``vo_node``: the core config's dotted names plus the node's own.

Core sections (``egomotion.*``, ``scale.*``, ``pft.*``, ``camera.*``, ``input.*``,
``inference.*``, ``motion.*``) mirror
:class:`tcsfm_ros.core.config.Config` field by field, with its defaults; the ``model`` section
comes from the checkpoint and is not a parameter. Validation is the core's: an invalid value
stops the node at start-up with a message naming the parameter; a parameter the node does not
declare (a typo such as ``model`` for ``model_path``) is ignored with a warning naming the
nearest declared name (:func:`undeclared_warnings`).
"""

import dataclasses
from dataclasses import dataclass
import difflib
import enum
from typing import Any, Callable, Dict, Iterable, List, Optional

from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.core.platforms import PLATFORMS
from tcsfm_ros.core.session import LOST_QUALITY
from tcsfm_ros.shipped_model import find_shipped_model, no_model_message

CORE_SECTIONS = ('egomotion', 'scale', 'pft', 'camera', 'input', 'inference', 'motion',
                 'geometry')


#: Values of vo_node's ``executor`` parameter (:func:`tcsfm_ros.ros.spinning.make_executor`).
EXECUTOR_KINDS = ('auto', 'events', 'single_threaded')


@dataclass(frozen=True)
class NodeParameters:
    """The node's own parameters (frames, queue, outputs, model)."""

    model_path: str = ''
    model_preset: str = ''          # for the authors' best_model.pt: 'authors_kitti'
    platform: str = ''              # '' | car | ground_robot | handheld (core/platforms.py)
    device: str = 'auto'            # auto | cpu | cuda | cuda:N
    queue_mode: str = 'latest'      # latest (robots) | all (bag replay: nothing dropped)
    queue_size: int = 1             # latest mode: 1 bounds latency to 2x the tracker time
    image_transport: str = 'raw'    # raw | compressed
    odom_frame: str = 'odom'
    base_frame: str = 'base_link'
    publish_tf: bool = True
    path_max_length: int = 1000
    depth_resolution: str = 'network'  # network | input
    publish_points: bool = False
    points_decimation: int = 4
    diagnostics_period_s: float = 1.0
    diagnostics_stall_s: float = 10.0  # a frame in hand longer than this: 'worker stalled'
    lost_quality: float = LOST_QUALITY  # a residual above this counts as lost
    executor: str = 'auto'          # auto (events where rclpy has it) | events | single_threaded

    def validate(self):
        """Raise :class:`ConfigError` naming the first invalid parameter."""
        checks = [
            ('queue.mode', self.queue_mode in ('latest', 'all'), "'latest' or 'all'"),
            ('platform', self.platform in ('',) + tuple(PLATFORMS),
             "'' or one of " + ', '.join(sorted(PLATFORMS))),
            ('queue.size', isinstance(self.queue_size, int) and self.queue_size >= 1, '>= 1'),
            ('image_transport', self.image_transport in ('raw', 'compressed'),
             "'raw' or 'compressed'"),
            ('device', self.device == 'auto' or self.device == 'cpu'
             or self.device.startswith('cuda'), "'auto', 'cpu', 'cuda' or 'cuda:N'"),
            ('path.max_length', self.path_max_length >= 1, '>= 1'),
            ('depth.resolution', self.depth_resolution in ('network', 'input'),
             "'network' or 'input'"),
            ('points.decimation', self.points_decimation >= 1, '>= 1'),
            ('diagnostics.period_s', self.diagnostics_period_s > 0, '> 0'),
            ('diagnostics.stall_s', self.diagnostics_stall_s > 0, '> 0'),
            ('lost_quality', self.lost_quality > 0, '> 0'),
            ('executor', self.executor in EXECUTOR_KINDS,
             ', '.join(repr(kind) for kind in EXECUTOR_KINDS[:-1])
             + f' or {EXECUTOR_KINDS[-1]!r}'),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ConfigError(f'{name}: must be {expected}')


# ROS name -> NodeParameters field (dots group related parameters in YAML).
NODE_PARAMETER_NAMES = {
    'model_path': 'model_path', 'model_preset': 'model_preset', 'platform': 'platform',
    'device': 'device',
    'queue.mode': 'queue_mode', 'queue.size': 'queue_size',
    'image_transport': 'image_transport', 'frames.odom': 'odom_frame',
    'frames.base': 'base_frame', 'publish_tf': 'publish_tf',
    'path.max_length': 'path_max_length', 'depth.resolution': 'depth_resolution',
    'points.publish': 'publish_points', 'points.decimation': 'points_decimation',
    'diagnostics.period_s': 'diagnostics_period_s', 'diagnostics.stall_s': 'diagnostics_stall_s',
    'lost_quality': 'lost_quality', 'executor': 'executor',
}


def _ros_value(value):
    """Convert a config default to a type ROS parameters hold."""
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [float(v) for v in value]
    return value


def default_parameters(config: Optional[Config] = None) -> Dict[str, Any]:
    """Return every parameter name with its default (what ``declare_parameter`` gets).

    The core sections' defaults are ``config``'s (the loaded model's config, so that the
    authors' preset shows its own values; :meth:`Config.run_defaults`, what our checkpoints
    run with, when None).
    """
    defaults = {}
    config = config or Config.run_defaults()
    for section in CORE_SECTIONS:
        values = getattr(config, section)
        for f in dataclasses.fields(values):
            defaults[f'{section}.{f.name}'] = _ros_value(getattr(values, f.name))
    node = NodeParameters()
    for ros_name, field_name in NODE_PARAMETER_NAMES.items():
        defaults[ros_name] = getattr(node, field_name)
    return defaults


def build_config(values: Dict[str, Any], model_config: Config) -> Config:
    """Return the core config: the checkpoint's ``model_config`` with parameter values on top.

    A ROS double array (a list or an array) becomes a tuple in
    :class:`tcsfm_ros.core.config.CameraConfig`.
    """
    return model_config.with_overrides({name: value for name, value in values.items()
                                        if name.split('.', 1)[0] in CORE_SECTIONS})


def build_node_parameters(values: Dict[str, Any]) -> NodeParameters:
    """Return the validated node parameters."""
    kwargs = {field_name: values[ros_name] for ros_name, field_name in NODE_PARAMETER_NAMES.items()
              if ros_name in values}
    parameters = NodeParameters(**kwargs)
    parameters.validate()
    return parameters


def undeclared_warnings(undeclared: Iterable[str], declared: Iterable[str],
                        node_name: str = 'vo_node') -> List[str]:
    """Return one warning per ``undeclared`` name, naming the nearest ``declared`` one.

    ``"parameter 'model' is not declared by vo_node (did you mean 'model_path'?); ignored"``
    (difflib's closest match at a ratio of 0.5 or more; no hint without one).
    """
    declared = list(declared)
    lines = []
    for name in sorted(undeclared):
        near = difflib.get_close_matches(name, declared, n=1, cutoff=0.5)
        hint = f" (did you mean '{near[0]}'?)" if near else ''
        lines.append(f"parameter '{name}' is not declared by {node_name}{hint}; ignored")
    return lines


def load_model(params: NodeParameters, warn: Callable[[str], None],
               info: Callable[[str], None]):
    """Load ``model_path`` (the shipped model when unset, with a warning saying what it is).

    Returns ``(networks on the CPU, the checkpoint's run_config)``; raises :class:`ConfigError`
    (no model at all) or ``CheckpointError`` naming the file.
    """
    path = params.model_path
    if not path:
        found = find_shipped_model()
        if found is None:
            raise ConfigError(f'model_path: not set, and {no_model_message()}')
        path = str(found)
        # The default must not pass for a model of the robot's camera: say what it is.
        warn(f'model_path not set: using the shipped model {path}, trained on synthetic '
             'images only (for the demo and tests); on a real camera its depth and its own '
             'motion are not usable (the pose comes from the geometric stage, the network is '
             'only its prior). Set model_path to a model trained on your camera (tcsfm train) '
             "or the authors' best_model.pt with model_preset:=authors_kitti")
    checkpoint = load_checkpoint(path, params.model_preset or None)
    info(f'model {path} ({checkpoint.metadata.get("source_format")})')
    return checkpoint.networks('cpu'), checkpoint.run_config
