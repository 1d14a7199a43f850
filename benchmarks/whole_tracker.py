"""The whole shipped tracker per frame on each inference backend, one process per run.

``python benchmarks/whole_tracker.py [--frames 60] [--rounds 3]`` runs, for each round, one
process per installed backend in turn (torch, onnxruntime, openvino), each tracking the same
``--frames`` KITTI-size frames (shifted crops of one random texture) with the shipped model
(``models/tcsfm_synthetic.pt``, its own config, ``inference.backend`` set) on 2 threads, and
prints one JSON line per run: the median and mean ms per frame and the median of each stage.
Separate processes, so no runtime's thread pool is warm in another's run. The ``backends``
section of ``tcsfm bench`` times the network forwards alone; this is the whole ``track``.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import time

MODEL = Path(__file__).resolve().parents[1] / 'models' / 'tcsfm_synthetic.pt'


def run(backend: str, frames: int) -> dict:
    """Track ``frames`` frames on ``backend`` in this process; return the per-frame figures."""
    os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')  # as tcsfm and vo_node, before torch
    import numpy as np
    import torch

    from tcsfm_ros.core.checkpoint import load_checkpoint
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.core.tracker import Tracker
    from tcsfm_ros.bench.timing import KITTI_INTRINSICS, KITTI_SIZE
    torch.set_num_threads(2)
    checkpoint = load_checkpoint(MODEL)
    config = checkpoint.run_config.with_overrides({'inference.backend': backend})
    tracker = Tracker(config, checkpoint.networks(), 'cpu')
    rows, columns = KITTI_SIZE
    texture = np.random.default_rng(1).integers(0, 256, (rows, columns + 2 * frames + 8, 3),
                                                dtype=np.uint8)
    camera = Intrinsics(*KITTI_INTRINSICS, columns, rows)
    totals, stages = [], {}
    for index in range(frames + 2):
        image = np.ascontiguousarray(texture[:, 2 * index:2 * index + columns])
        start = time.perf_counter()
        estimate = tracker.track((index + 1) * 100_000_000, image, camera)
        elapsed = 1e3 * (time.perf_counter() - start)
        if index < 2:  # no egomotion on the first frame; the second warms up
            continue
        totals.append(elapsed)
        for name, value in estimate.timings_ms.items():
            stages.setdefault(name, []).append(value)
    return {'backend': tracker.forwards['egomotion']['backend'],
            'median_ms': round(float(np.median(totals)), 2),
            'mean_ms': round(float(np.mean(totals)), 2),
            'stages_median_ms': {k: round(float(np.median(v)), 2) for k, v in stages.items()}}


def main(argv=None) -> int:
    """Run the rounds of one process per backend; print a JSON line per run."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=60)
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--one', help=argparse.SUPPRESS)  # the child: one backend
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(run(args.one, args.frames)))
        return 0
    from tcsfm_ros.core.backends import available_backends
    backends = ['torch'] + [b for b in ('onnxruntime', 'openvino') if b in available_backends()]
    for round_index in range(args.rounds):
        for backend in backends:
            child = subprocess.run([sys.executable, __file__, '--one', backend,
                                    '--frames', str(args.frames)], capture_output=True,
                                   text=True, check=True)
            print(json.dumps({'round': round_index + 1,
                              **json.loads(child.stdout.strip().splitlines()[-1])}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
