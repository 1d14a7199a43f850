"""``tcsfm overfit`` (the former demo): a short run writes its report, curves and depth panel."""

import json

import pytest

from tcsfm_ros.cli.main import main
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import Config, ModelConfig
from tcsfm_ros.shipped_model import find_shipped_model
from tcsfm_ros.training.overfit import CAUSAL_MOTION


def test_overfit_writes_the_report_metrics_and_panel(tmp_path, capsys):
    out = tmp_path / 'overfit'
    assert main(['overfit', '--out', str(out), '--steps', '2', '--seed', '1']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['steps'] == 2 and metrics['seed'] == 1
    assert [h['step'] for h in metrics['history']] == [0, 1, 2]
    assert metrics['photometric_first'] > 0
    assert (out / 'report.md').read_text().startswith('# tcsfm overfit')
    assert (out / 'target_true-depth_learned-depth.png').stat().st_size > 1000
    assert 'wrote' in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(['overfit', '--out', str(out), '--steps', '0'])


def test_overfit_from_the_shipped_model_on_the_causal_pair(tmp_path, capsys):
    shipped = find_shipped_model()
    assert shipped is not None, 'models/tcsfm_synthetic.pt is missing'
    runs = {}
    for name, extra in (('random', []), ('shipped', ['--init-model', str(shipped)])):
        out = tmp_path / name
        assert main(['overfit', '--out', str(out), '--steps', '1', '--pair', 'causal'] +
                    extra) == 0
        runs[name] = json.loads((out / 'metrics.json').read_text())
    shipped_run = runs['shipped']
    assert shipped_run['initial_model'] == str(shipped) and shipped_run['pair'] == 'causal'
    assert shipped_run['true_xi'] == list(CAUSAL_MOTION)
    assert 'initialised from' in (tmp_path / 'shipped' / 'report.md').read_text()
    assert runs['random']['initial_model'] is None
    # The trained weights explain the pair better than random ones from the first step.
    first = {name: run['history'][0] for name, run in runs.items()}
    assert first['shipped']['photometric'] < first['random']['photometric']
    assert first['shipped']['rotation_error_rad'] < first['random']['rotation_error_rad']


def test_overfit_refuses_a_missing_or_mismatched_initial_model(tmp_path, capsys):
    missing = tmp_path / 'missing.pt'
    assert main(['overfit', '--out', str(tmp_path / 'a'), '--init-model', str(missing)]) == 2
    assert 'missing.pt: checkpoint file does not exist' in capsys.readouterr().err
    assert not (tmp_path / 'a').exists()
    empty = tmp_path / 'empty.pt'
    empty.write_bytes(b'')
    assert main(['overfit', '--out', str(tmp_path / 'a'), '--init-model', str(empty)]) == 2
    assert 'empty.pt: checkpoint file is empty' in capsys.readouterr().err
    assert not (tmp_path / 'a').exists()
    other = ModelConfig(image_height=32, image_width=96, encoder_width=16,
                        egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
    path = tmp_path / 'small.pt'
    save_checkpoint(path, Config(model=other), *build_networks(other))
    assert main(['overfit', '--out', str(tmp_path / 'b'), '--init-model', str(path),
                 '--steps', '1']) == 2
    assert 'its model differs from the overfit settings in image_height, image_width' in \
        capsys.readouterr().err
    assert not (tmp_path / 'b').exists()
