"""vo_node as robots run it: a process with a parameters file, -p overrides and signals."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip('rclpy')

from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint  # noqa: E402,I100
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from processes import run_side_by_side  # noqa: E402,I100

MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                    egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
VO_NODE = str(Path(sys.executable).with_name('vo_node'))


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp('model') / 'tiny.pt'
    save_checkpoint(path, Config(model=MODEL), *build_networks(MODEL),
                    metadata={'what': 'random weights for process tests'})
    return str(path)


def _start(*arguments):
    return subprocess.Popen([VO_NODE, '--ros-args', *arguments], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=dict(os.environ))


def _wait_for_line(process, needle, timeout_s=60):
    deadline = time.monotonic() + timeout_s
    lines = []
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            if process.poll() is not None:
                break
            continue
        lines.append(line)
        if needle in line:
            return line, lines
    raise AssertionError(f'{needle!r} not printed; output: {"".join(lines)}')


def test_params_file_and_overrides_reach_the_core_config(checkpoint, tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    egomotion:\n      iterations: 2\n'
                      '    scale:\n      mode: fixed\n')
    process = _start('--params-file', str(params), '-p', f'model_path:={checkpoint}',
                     '-p', 'pft.mode:=per_frame', '-p', 'queue.mode:=all')
    try:
        line, _ = _wait_for_line(process, 'tracking on')
        assert '2 egomotion passes' in line and 'pft per_frame' in line
        assert 'scale fixed' in line and 'queue all' in line
        started = time.monotonic()
        process.send_signal(signal.SIGTERM)
        output, _ = process.communicate(timeout=20)
        assert process.returncode == 0, output
        assert time.monotonic() - started < 20
    finally:
        if process.poll() is None:
            process.kill()


#: (parameter override, what the refusal must name)
INVALID = [('egomotion.iterations:=0', 'egomotion.iterations'),
           ('scale.mode:=guess', 'scale.mode'),
           ('model_path:=/nonexistent/model.pt', 'model.pt')]


@pytest.fixture(scope='module')
def refused(checkpoint):
    """Start the nodes of :data:`INVALID` side by side; return ``{argument: (status, stderr)}``.

    Independent processes that stop at start-up: together they take about the time of the
    slowest pair on two cores instead of the sum.
    """
    commands = {}
    for argument, _ in INVALID:
        arguments = ['-p', argument]
        if not argument.startswith('model_path'):
            arguments += ['-p', f'model_path:={checkpoint}']
        commands[argument] = [VO_NODE, '--ros-args', *arguments]
    ends = {argument: (status, stderr) for argument, (status, _, stderr)
            in run_side_by_side(commands).items()}
    return ends


@pytest.mark.parametrize('argument,name', INVALID)
def test_invalid_values_stop_the_node_naming_the_parameter(refused, argument, name):
    returncode, stderr = refused[argument]
    assert returncode == 1
    assert name in stderr, stderr


def test_an_undeclared_parameter_is_a_warning_naming_the_nearest_declared_one(checkpoint):
    # Also SIGINT once tracking: a clean exit with status 0 (SIGTERM: the params-file test).
    process = _start('-p', 'model:=x.pt', '-p', f'model_path:={checkpoint}',
                     '-p', 'egomotion.iteration:=2')
    try:
        _, lines = _wait_for_line(process, 'tracking on')
        warnings = [line for line in lines if 'is not declared by vo_node' in line]
        assert len(warnings) == 2, ''.join(lines)
        model = [line for line in warnings if "parameter 'model'" in line]
        assert len(model) == 1 and '[WARN]' in model[0]
        assert "(did you mean 'model_path'?)" in model[0] and 'ignored' in model[0]
        assert any("'egomotion.iteration'" in line and "'egomotion.iterations'" in line
                   for line in warnings)
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=20)
        assert process.returncode == 0, output
    finally:
        if process.poll() is None:
            process.kill()
