"""The robot's parameters file, the reference table of docs/node.md and the declared parameters."""

import importlib.util
from pathlib import Path
import sys
import types

import yaml

from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.ros.params import build_config, build_node_parameters, default_parameters

ROOT = Path(__file__).resolve().parents[1]
REFERENCE_HEADING = '### Every parameter'  # in docs/node.md


def _flatten(tree, prefix=''):
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def _cell(value):
    """Return ``value`` as the reference table writes it (a parameters file's YAML)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1000).strip()
    return text[:-len('\n...')] if text.endswith('\n...') else text


def _reference_rows():
    """Return ``{name: (default cell, authors_kitti cell)}`` of docs/node.md's table."""
    text = (ROOT / 'docs' / 'node.md').read_text(encoding='utf-8')
    section = text.split(f'\n{REFERENCE_HEADING}\n', 1)[1].split('\n#', 1)[0]
    rows = {}
    for line in section.splitlines():
        if not line.startswith('| `'):
            continue
        cells = [cell.strip() for cell in line.strip('|').split('|')]
        assert len(cells) == 4, line
        name, default, authors = (cell.strip('`') for cell in cells[:3])
        assert name not in rows, f'{name} listed twice'
        rows[name] = (default, authors)
    return rows


def test_robot_file_lists_declared_parameters_at_defaults_no_preset_changes():
    """The robot's file must not override what the loaded model's run config decides."""
    data = yaml.safe_load((ROOT / 'config' / 'vo_node.yaml').read_text())
    values = _flatten(data['/**']['ros__parameters'])
    ours, authors = default_parameters(), default_parameters(Config.authors_kitti())
    assert set(values) <= set(ours), sorted(set(values) - set(ours))
    for name, value in values.items():
        assert value == ours[name], name
        assert ours[name] == authors[name], (
            f"{name} differs between the presets; listing it overrides the model's")
    # What a robot has to set is there.
    assert {'model_path', 'model_preset', 'camera.base_T_camera_xyz',
            'camera.base_T_camera_rpy', 'scale.camera_height_m'} <= set(values)
    # The preset's own choices are not.
    for name in ('input.resize', 'input.jpeg_quality', 'egomotion.average',
                 'scale.ground_normals', 'scale.filter_window'):
        assert name not in values, name


def test_reference_table_lists_every_parameter_with_both_defaults():
    rows = _reference_rows()
    ours, authors = default_parameters(), default_parameters(Config.authors_kitti())
    expected = {name: (_cell(value), '' if authors[name] == value else _cell(authors[name]))
                for name, value in ours.items()}
    assert set(rows) == set(expected), (
        f'missing: {sorted(set(expected) - set(rows))}, '
        f'not parameters: {sorted(set(rows) - set(expected))}')
    wrong = [f'| `{name}` | `{cells[0]}` | {f"`{cells[1]}`" if cells[1] else ""} |'
             for name, cells in expected.items() if rows[name] != cells]
    assert not wrong, 'docs/node.md rows should read:\n' + '\n'.join(wrong)
    # A cell reads back as the value it stands for (what a parameters file would hold).
    for name, (default, preset) in rows.items():
        assert yaml.safe_load(default) == ours[name], name
        assert yaml.safe_load(preset or default) == authors[name], name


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


def _fake_launch_modules():
    """Return stand-ins for ``launch`` and ``launch_ros`` (absent from the PyPI wheels)."""
    def module(name, **attributes):
        made = types.ModuleType(name)
        made.__dict__.update(attributes)
        return made

    class Recorded:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    class LaunchConfiguration(Recorded):
        def perform(self, context):
            return context[self.args[0]]

    return {'launch': module('launch', LaunchDescription=Recorded),
            'launch.actions': module('launch.actions', DeclareLaunchArgument=Recorded,
                                     OpaqueFunction=Recorded),
            'launch.substitutions': module('launch.substitutions',
                                           LaunchConfiguration=LaunchConfiguration),
            'launch_ros': module('launch_ros'),
            'launch_ros.actions': module('launch_ros.actions', Node=Recorded)}


def test_launch_file_passes_a_parameters_file_only_when_given(monkeypatch):
    for name, module in _fake_launch_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('vo_launch', ROOT / 'launch' / 'vo.launch.py')
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    description = launch_file.generate_launch_description()
    entities = description.args[0]
    arguments = {e.args[0]: e.kwargs['default_value'] for e in entities
                 if 'default_value' in e.kwargs}
    assert arguments['params_file'] == '' and arguments['use_sim_time'] == 'false'
    opaque = [e for e in entities if 'function' in e.kwargs]
    assert len(opaque) == 1
    context = {'image': 'image', 'camera_info': 'camera_info'}
    for params_file, use_sim_time, expected in [
            ('', 'false', [{'use_sim_time': False}]),
            ('/robot/params.yaml', 'true', ['/robot/params.yaml', {'use_sim_time': True}])]:
        node, = opaque[0].kwargs['function'](
            dict(context, params_file=params_file, use_sim_time=use_sim_time))
        assert node.kwargs['executable'] == 'vo_node'
        assert node.kwargs['parameters'] == expected, params_file


def test_what_a_robot_sets_is_the_robot_file_and_the_rest_is_tuning():
    """docs/node.md's first table is config/vo_node.yaml's keys; the second, all the others."""
    text = (ROOT / 'docs' / 'node.md').read_text(encoding='utf-8')
    section = text.split(f'\n{REFERENCE_HEADING}\n', 1)[1].split('\n#', 1)[0]
    robot, researcher = (
        [line.split('`')[1] for line in part.splitlines() if line.startswith('| `')]
        for part in section.split('**What a robot sets**\n', 1)[1].split(
            '**What a researcher tunes**\n', 1))
    data = yaml.safe_load((ROOT / 'config' / 'vo_node.yaml').read_text())
    assert robot == list(_flatten(data['/**']['ros__parameters']))
    assert sorted(robot + researcher) == sorted(default_parameters())
    # The camera's mounting is the robot's; the method's sections are not.
    assert 'scale.camera_height_m' in robot and 'camera.base_T_camera_rpy' in robot
    method = ('egomotion', 'geometry', 'pft', 'input', 'inference', 'motion')
    assert not [name for name in robot if name.split('.')[0] in method]
