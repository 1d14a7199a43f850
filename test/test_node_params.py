"""The shipped parameters file matches the node's declared parameters and the core config."""

from pathlib import Path

import yaml

from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.ros.params import build_config, build_node_parameters, default_parameters

ROOT = Path(__file__).resolve().parents[1]


def _flatten(tree, prefix=''):
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def test_yaml_lists_every_parameter_with_its_default():
    data = yaml.safe_load((ROOT / 'config' / 'vo_node.yaml').read_text())
    values = _flatten(data['/**']['ros__parameters'])
    defaults = default_parameters()
    assert set(values) == set(defaults)
    for name, value in defaults.items():
        assert values[name] == value, name


def test_values_reach_the_core_config_and_bad_ones_are_named():
    values = dict(default_parameters(), **{'egomotion.iterations': 2, 'scale.mode': 'fixed',
                                           'camera.base_T_camera_xyz': [0.1, 0.0, 1.2]})
    config = build_config(values, Config())
    assert config.egomotion.iterations == 2 and config.scale.mode.value == 'fixed'
    assert config.camera.base_T_camera_xyz == (0.1, 0.0, 1.2)
    for name, value in [('pft.mode', 'sometimes'), ('scale.camera_height_m', -1.0),
                        ('input.stride', 0)]:
        try:
            build_config(dict(values, **{name: value}), Config())
        except ConfigError as error:
            assert name in str(error)
        else:
            raise AssertionError(f'{name}={value!r} was accepted')
    try:
        build_node_parameters(dict(values, **{'queue.mode': 'never'}))
    except ConfigError as error:
        assert 'queue.mode' in str(error)
    else:
        raise AssertionError('queue.mode=never was accepted')
