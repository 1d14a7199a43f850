"""``tcsfm overfit`` (the former demo): a short run writes its report, curves and depth panel."""

import json

import pytest

from tcsfm_ros.cli.main import main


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
