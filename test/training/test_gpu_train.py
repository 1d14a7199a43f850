"""``benchmarks/gpu_train.sh --smoke``: the prepared GPU recipe, end to end on the CPU."""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from reference import shared_dir  # noqa: E402,I100

from tcsfm_ros.core.checkpoint import load_checkpoint  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[2] / 'benchmarks' / 'gpu_train.sh'


@pytest.mark.slow
def test_the_smoke_run_trains_both_stages_and_evaluates_them(tmp_path):
    out = tmp_path / 'gpu'
    env = dict(os.environ, PYTHON=sys.executable, TCSFM_SHARED_DIR=str(shared_dir()),
               OMP_NUM_THREADS='1')
    # Without --smoke it needs a GPU and says so in one line (checked below). That run stops
    # before it writes anything, so it runs beside the smoke run, on the other core.
    bare = None
    if not torch.cuda.is_available():
        bare = subprocess.Popen(['sh', str(SCRIPT), str(tmp_path / 'gpu_full')], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        run = subprocess.run(['sh', str(SCRIPT), '--smoke', str(out)], env=env,
                             capture_output=True, text=True, timeout=900)
    finally:
        if bare is not None:
            _, bare_stderr = bare.communicate(timeout=60)
    assert run.returncode == 0, run.stderr + run.stdout
    assert 'gpu_train.sh: done in' in run.stdout
    # The real-frame stage started from the synthetic stage's weights and read both bags.
    synthetic = load_checkpoint(out / 'synthetic' / 'checkpoints' / 'last.pt')
    real = load_checkpoint(out / 'real' / 'checkpoints' / 'last.pt')
    assert real.config.model == synthetic.config.model
    assert any(not torch.equal(a.float(), b.float()) for a, b in zip(
        real.depth_state_dict.values(), synthetic.depth_state_dict.values()))
    report = (out / 'real' / 'data_report.txt').read_text()
    assert 'kitti06_0-50.mcap' in report and 'udacity_highway_clip' in report
    for stage in ('synthetic', 'real'):
        figures = json.loads((out / f'eval_{stage}' / 'eval.json').read_text())
        assert figures['kitti']['sequences'] == ['01'] and figures['lidar']['frames'] == 30
        assert '2/2' in figures['kitti']['full']['rows']
    summary = (out / 'summary.md').read_text()
    assert '| total |' in summary and 'device cpu' in summary
    if bare is not None:
        assert bare.returncode == 2 and 'no CUDA device' in bare_stderr, bare_stderr
        assert not (tmp_path / 'gpu_full').exists()
