"""The deterministic "fill B" weights of the conformance references, as an authors' checkpoint.

The authors' released checkpoints are not available here, so the conformance references
(``shared/reference/README.md`` §3 and ``tcsfm_e2e_golden_06.json``) were made with weights
defined by a rule: entry ``k`` of a network's state dict (in layout order), element ``i``
(row-major) comes from output ``i`` of SplitMix64 with 64-bit state ``k``. This module builds
them from the layout file and writes them in the authors' ``best_model.pt`` format, so that the
whole pipeline can be checked against the golden without the real weights::

    python -m tcsfm_ros.evaluation.reference_weights LAYOUT.json best_model.pt

(``LAYOUT.json`` is ``tcsfm_checkpoint_layout.json`` of the reference folder). torch is
imported where it is used, so that :func:`main` sets OpenMP's waiting policy before it loads.
"""

import argparse
import json
from pathlib import Path
import sys
from typing import Dict, Iterable, TYPE_CHECKING

import numpy as np

from tcsfm_ros.core.threads import prefer_passive_waiting

if TYPE_CHECKING:  # for the annotations only: torch is imported where it is used
    import torch

_GOLDEN_GAMMA = np.uint64(0x9E3779B97F4A7C15)


def splitmix64_uniform(k: int, n: int) -> np.ndarray:
    """Return ``u_k[0..n-1]`` in [0,1): SplitMix64 outputs of 64-bit state k, top 53 bits."""
    with np.errstate(over='ignore'):
        z = np.uint64(k) + (np.arange(1, n + 1, dtype=np.uint64) * _GOLDEN_GAMMA)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * 2.0 ** -53


def fill_b_state_dict(entries: Iterable[dict]) -> Dict[str, 'torch.Tensor']:
    """Return fill B of every layout entry: float64 values rounded to float32 (int64 counters).

    Args:
        entries: the layout file's ``networks.<name>.state_dict`` list (``k``, ``key``,
            ``shape``, ``fill_B_role``, ``fan_in``).

    """
    import torch
    out = {}
    for entry in entries:
        k, shape, role = entry['k'], tuple(entry['shape']), entry['fill_B_role']
        n = int(np.prod(shape)) if shape else 1
        u = splitmix64_uniform(k, n)
        v = 2.0 * u - 1.0
        if role == 'zero_int':
            out[entry['key']] = torch.zeros(shape, dtype=torch.int64)
            continue
        values = {'fanin_weight': lambda: np.sqrt(3.0 / entry['fan_in']) * v,
                  'bias': lambda: 0.05 * v, 'norm_bias': lambda: 0.05 * v,
                  'norm_weight': lambda: 1.0 + 0.1 * v, 'running_mean': lambda: 0.1 * v,
                  'running_var': lambda: 0.5 + u}.get(role)
        if values is None:
            raise ValueError(f'unknown fill role {role!r} for {entry["key"]}')
        out[entry['key']] = torch.from_numpy(values().astype(np.float32).reshape(shape))
    return out


def write_authors_checkpoint(layout: dict, path) -> Path:
    """Write fill B of both networks as an authors' ``best_model.pt`` (their dict format).

    The keys are theirs (``epoch``, ``pose_state_dict``, ``depth_state_dict``,
    ``optimizer``, ``best_val_loss``); there is no optimiser state (these weights were never
    trained). Load it with ``load_checkpoint(path, preset='authors_kitti')``.
    """
    import torch
    networks = layout['networks']
    path = Path(path)
    torch.save({'epoch': 0,
                'pose_state_dict': fill_b_state_dict(networks['pose']['state_dict']),
                'depth_state_dict': fill_b_state_dict(networks['depth']['state_dict']),
                'optimizer': {'state': {}, 'param_groups': []}, 'best_val_loss': 0.0}, path)
    return path


def main(argv=None) -> int:
    """Command line: ``LAYOUT.json OUT.pt``; OpenMP's waiting policy first, before torch loads."""
    prefer_passive_waiting()
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('layout', help='tcsfm_checkpoint_layout.json')
    parser.add_argument('out', help='best_model.pt to write')
    args = parser.parse_args(argv)
    try:
        with open(args.layout, encoding='utf-8') as handle:
            layout = json.load(handle)
        write_authors_checkpoint(layout, args.out)
    except (OSError, ValueError, KeyError) as error:
        print(f'reference_weights: {args.layout}: {error}', file=sys.stderr)
        return 2
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
