"""Tests for tcsfm_ros.training.export and ``tcsfm export`` / ``tcsfm curves``."""

import json

import pytest
import torch

from tcsfm_ros.cli.main import main
from tcsfm_ros.core.checkpoint import build_networks, load_checkpoint, save_checkpoint
from tcsfm_ros.core.config import Config, ModelConfig
from tcsfm_ros.training.export import export_model, read_sums, sha256_of, verify_sums

MODEL = ModelConfig(encoder_width=8, egomotion_channels=(8, 8, 8, 8, 8, 8, 8),
                    image_height=32, image_width=64)


@pytest.fixture
def trained(tmp_path):
    torch.manual_seed(0)
    depth, egomotion = build_networks(MODEL)
    path = tmp_path / 'run' / 'best.pt'
    path.parent.mkdir()
    save_checkpoint(path, Config(model=MODEL), depth, egomotion, metadata={'step': 42})
    return path, depth.eval(), egomotion.eval()


def test_export_is_fp16_without_classifier_and_listed_in_sums(tmp_path, trained):
    path, depth, egomotion = trained
    out = tmp_path / 'models' / 'shipped.pt'
    digest = export_model(path, out, metadata={'command': 'tcsfm train ...'})
    assert digest == sha256_of(out)
    assert read_sums(out.parent) == {'shipped.pt': digest}
    assert verify_sums(out.parent) == [('shipped.pt', True)]
    raw = torch.load(out, map_location='cpu', weights_only=True)
    assert all(t.dtype == torch.float16 for k, t in raw['depth_state_dict'].items()
               if t.is_floating_point())
    assert not [k for k in raw['depth_state_dict'] if '.fc.' in k]
    assert out.stat().st_size < 0.5 * path.stat().st_size
    shipped = load_checkpoint(out)
    assert shipped.metadata['step'] == 42 and shipped.metadata['command'] == 'tcsfm train ...'
    assert shipped.metadata['exported_from'] == str(path)
    image = torch.rand(1, 3, 32, 64, generator=torch.Generator().manual_seed(1))
    loaded_depth, _ = shipped.networks()
    with torch.no_grad():
        torch.testing.assert_close(loaded_depth(image)[0], depth(image)[0], rtol=2e-2,
                                   atol=2e-3)
    # A changed file no longer matches its recorded sum.
    data = bytearray(out.read_bytes())
    data[len(data) // 2] ^= 0xFF
    out.write_bytes(bytes(data))
    assert verify_sums(out.parent) == [('shipped.pt', False)]


def test_second_export_keeps_other_entries(tmp_path, trained):
    path, _, _ = trained
    first = export_model(path, tmp_path / 'm' / 'a.pt')
    second = export_model(path, tmp_path / 'm' / 'b.pt')
    assert read_sums(tmp_path / 'm') == {'a.pt': first, 'b.pt': second}


def test_export_cli_names_a_bad_checkpoint(tmp_path, capsys):
    bad = tmp_path / 'broken.pt'
    bad.write_bytes(b'not a checkpoint')
    assert main(['export', str(bad), '--out', str(tmp_path / 'x.pt')]) == 2
    assert 'broken.pt' in capsys.readouterr().out
    assert not (tmp_path / 'x.pt').exists()


def test_curves_cli_plots_train_and_val(tmp_path):
    run = tmp_path / 'run'
    run.mkdir()
    lines = [{'step': s, 'split': 'train', 'photometric_forward': 0.1 / s,
              'supervised_depth': 1.0 / s} for s in range(1, 20)]
    lines.append({'step': 10, 'split': 'val', 'photometric_forward': 0.02})
    (run / 'metrics.jsonl').write_text('\n'.join(json.dumps(r) for r in lines) + '\n')
    png = tmp_path / 'curves.png'
    assert main(['curves', '--run', f'a={run}', '--out', str(png)]) == 0
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert main(['curves', '--run', str(run), '--out', str(png)]) == 2
