"""Two-process DDP on gloo (CPU): gradients averaged, rank 0 alone writes checkpoints."""

import os
from pathlib import Path
import socket
import subprocess
import sys

import pytest
import torch
import torch.multiprocessing as mp
import yaml

from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.training.trainer import train

from train_helpers import tiny_config  # noqa: I100

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def _overrides():
    return {'train.steps': 3, 'train.batch_size': 2, 'train.val_every': 0,
            'train.checkpoint_every': 10, 'data.max_frames': 10}


def _worker(rank: int, world_size: int, port: int, out: str, results: str) -> None:
    os.environ.update(MASTER_ADDR='127.0.0.1', MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    result = train(tiny_config(**_overrides()), out, device='cpu', progress=False)
    torch.save({'depth': result.depth_network.state_dict(),
                'egomotion': result.egomotion_network.state_dict(),
                'losses': result.train_losses, 'val': result.val_losses},
               Path(results) / f'rank{rank}.pt')


@pytest.mark.slow
def test_two_gloo_processes_end_with_identical_weights(tmp_path):
    out, results = tmp_path / 'run', tmp_path / 'results'
    results.mkdir()
    mp.spawn(_worker, args=(2, _free_port(), str(out), str(results)), nprocs=2, join=True)
    ranks = [torch.load(results / f'rank{r}.pt', weights_only=True) for r in range(2)]
    # Each rank trained on its own shard of the windows ...
    assert [a for _, a in ranks[0]['losses']] != [b for _, b in ranks[1]['losses']]
    # ... yet the averaged gradients leave both with the same weights.
    for name in ('depth', 'egomotion'):
        for key, value in ranks[0][name].items():
            assert torch.allclose(value.float(), ranks[1][name][key].float(), atol=1e-6), key
    # Rank 0 wrote the checkpoint of those weights; validation covered all windows exactly once.
    checkpoint = load_checkpoint(out / 'checkpoints' / 'last.pt')
    assert checkpoint.metadata['world_size'] == 2 and checkpoint.metadata['step'] == 3
    for key, value in checkpoint.depth_state_dict.items():
        assert torch.allclose(value.float(), ranks[0]['depth'][key].float(), atol=1e-6), key
    assert ranks[0]['val'] == ranks[1]['val'] and len(ranks[0]['val']) == 1
    fresh = tiny_config(**_overrides())
    assert load_checkpoint(out / 'checkpoints' / 'best.pt').config == fresh.core


@pytest.mark.slow
def test_torchrun_cli_two_processes(tmp_path):
    config = tmp_path / 'tiny.yaml'
    config.write_text(yaml.safe_dump(tiny_config(**_overrides()).to_dict()))
    out = tmp_path / 'run'
    env = dict(os.environ, OMP_NUM_THREADS='1',
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    command = [sys.executable, '-m', 'torch.distributed.run', '--nproc_per_node', '2',
               '--master_port', str(_free_port()), '-m', 'tcsfm_ros.cli.train',
               '--config', str(config), '--out', str(out), '--no-progress', '--device', 'cpu',
               'train.steps=2']
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count('tcsfm train: steps 0 -> 2 of 2') == 1, done.stdout
    assert load_checkpoint(out / 'checkpoints' / 'last.pt').metadata['world_size'] == 2
