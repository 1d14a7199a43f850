"""The robot's parameters file does not override the loaded model's preset (issue 31).

``vo_node`` runs as robots start it (a process, ``--params-file config/vo_node.yaml``) with the
authors' ``best_model.pt`` (the fill-B weights of the conformance references, in their format)
and ``model_preset:=authors_kitti``; its parameters are read back over DDS through the node's
``get_parameters`` service. They must be the preset's (the model's run config), not our
defaults, and an explicit ``-p`` after the file must still win.
"""

import os
from pathlib import Path
import subprocess
import sys
import uuid

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.srv import GetParameters  # noqa: E402,I100 (after the importorskip)
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import parameter_value_to_python  # noqa: E402
from reference import load_json  # noqa: E402
from waiting import until  # noqa: E402

from tcsfm_ros.evaluation.reference_weights import write_authors_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
ROBOT_FILE = ROOT / 'config' / 'vo_node.yaml'
VO_NODE = str(Path(sys.executable).with_name('vo_node'))
# Config.authors_kitti()'s values where ours differ (Config()).
PRESET = {'input.resize': 'lanczos', 'input.jpeg_quality': 75, 'egomotion.average': 'vector',
          'egomotion.integration': 'se3_exp', 'scale.ground_normals': 'dnet',
          'scale.filter_window': 1, 'input.intrinsics_scaling': 'plain'}
# The robot's file as it reads, with what it sets.
ROBOT = {'model_preset': 'authors_kitti', 'scale.camera_height_m': 1.65, 'queue.mode': 'latest'}


@pytest.fixture(scope='module')
def authors_checkpoint(tmp_path_factory):
    """Return an authors' format best_model.pt (the fill-B weights, full size)."""
    folder = tmp_path_factory.mktemp('presets')
    return write_authors_checkpoint(load_json('tcsfm_checkpoint_layout.json'),
                                    folder / 'best_model.pt')


def _read_parameters(arguments, names, log_path, timeout_s=120.0):
    """Start vo_node with ``arguments``; return ``{name: value}`` from its parameter service."""
    namespace = '/presets' + uuid.uuid4().hex[:8]
    with open(log_path, 'w') as log:
        process = subprocess.Popen(
            [VO_NODE, '--ros-args', '-r', f'__ns:={namespace}', *arguments],
            stdout=log, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('preset_reader', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        client = node.create_client(GetParameters, f'{namespace}/vo_node/get_parameters')

        def ready():
            if process.poll() is not None:
                raise AssertionError(f'vo_node exited with {process.returncode}: '
                                     + Path(log_path).read_text())
            return client.service_is_ready()

        until(ready, timeout_s, 'the get_parameters service of vo_node')
        future = client.call_async(GetParameters.Request(names=list(names)))
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.done(), 'get_parameters did not answer'
        values = [parameter_value_to_python(v) for v in future.result().values]
        assert len(values) == len(names), values
        return dict(zip(names, values))
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.mark.parametrize('overrides,expected', [
    ([], {}),
    (['-p', 'input.jpeg_quality:=0'], {'input.jpeg_quality': 0}),
], ids=['preset', 'explicit_override'])
def test_robot_file_keeps_the_preset_and_an_explicit_override_wins(
        authors_checkpoint, tmp_path, overrides, expected):
    arguments = ['--params-file', str(ROBOT_FILE), '-p', f'model_path:={authors_checkpoint}',
                 '-p', 'model_preset:=authors_kitti', '-p', 'device:=cpu',
                 '-p', 'inference.backend:=torch', *overrides]
    wanted = dict(PRESET, **ROBOT, **expected)
    values = _read_parameters(arguments, list(wanted), tmp_path / 'vo_node.log')
    assert values == wanted, (Path(tmp_path / 'vo_node.log').read_text())


@pytest.mark.parametrize('overrides,expected', [
    ([], {}),
    (['-p', 'geometry.step:=network', '-p', 'motion.model:=planar'],
     {'geometry.step': 'network', 'motion.model': 'planar'}),
], ids=['platform', 'explicit_override'])
def test_platform_sets_its_keys_over_the_preset_and_under_explicit_ones(
        authors_checkpoint, tmp_path, overrides, expected):
    """``platform:=ground_robot`` on the authors' checkpoint: its keys, the rest the preset's."""
    arguments = ['--params-file', str(ROBOT_FILE), '-p', f'model_path:={authors_checkpoint}',
                 '-p', 'model_preset:=authors_kitti', '-p', 'platform:=ground_robot',
                 '-p', 'device:=cpu', '-p', 'inference.backend:=torch', *overrides]
    platform = {'geometry.mode': 'essential', 'geometry.step': 'road',
                'motion.model': 'nonholonomic', 'motion.allow_reverse': True}
    wanted = {**PRESET, **platform, **expected}
    values = _read_parameters(arguments, list(wanted), tmp_path / 'vo_node.log')
    assert values == wanted, (Path(tmp_path / 'vo_node.log').read_text())
