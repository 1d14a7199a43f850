"""The package builds as robots build it: colcon, then the installed vo_node starts."""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('colcon_core')

from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint  # noqa: E402,I100
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _package_files():
    listed = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True,
                            check=True).stdout.split(b'\0')
    return [name.decode() for name in listed if name]


@pytest.mark.slow
def test_colcon_build_installs_a_runnable_vo_node(tmp_path):
    source = tmp_path / 'src' / 'tcsfm_ros'
    for name in _package_files():
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}:{os.environ["PATH"]}')
    build = subprocess.run(['colcon', 'build'], cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=600)
    assert build.returncode == 0, build.stdout + build.stderr
    install = tmp_path / 'install' / 'tcsfm_ros'
    executable = install / 'lib' / 'tcsfm_ros' / 'vo_node'
    assert executable.is_file() and os.access(executable, os.X_OK)
    share = install / 'share' / 'tcsfm_ros'
    assert (install / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'tcsfm_ros').is_file()
    for name in ('package.xml', 'config/vo_node.yaml', 'launch/vo.launch.py',
                 'models/README.md'):
        assert (share / name).is_file(), name

    model = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                        egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=model), *build_networks(model))
    script = (f'. {tmp_path}/install/setup.sh && python -c "import tcsfm_ros; '
              f'print(tcsfm_ros.__file__)" && exec {executable} --ros-args '
              f'--params-file {share}/config/vo_node.yaml -p model_path:={checkpoint}')
    process = subprocess.Popen(['sh', '-c', script], cwd=tmp_path, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in process.stdout:
            lines.append(line)
            if 'tracking on' in line:
                break
        output = ''.join(lines)
        assert str(install) in lines[0], f'not the installed package was imported: {output}'
        assert 'tracking on' in output, output
        process.send_signal(signal.SIGTERM)
        rest, _ = process.communicate(timeout=20)
        assert process.returncode == 0, output + rest
    finally:
        if process.poll() is None:
            process.kill()
