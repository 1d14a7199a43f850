"""``tcsfm experiment``: the paper's experiments on held-out synthetic pairs (tables + plots)."""

import argparse
from pathlib import Path
import sys
import time

from tcsfm_ros.cli.arguments import positive_int

EXPERIMENTS = ('iterations', 'frame-skip', 'perturbation', 'depth-scale', 'loss-curves')


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``experiment`` subcommand on ``subparsers`` (an argparse subparsers action)."""
    parser = subparsers.add_parser(
        'experiment', help="run the paper's experiments (iterations, frame skip, pose "
                           'perturbation, depth scale, loss curves) on held-out pairs',
        description="Run one or all of the paper's experiments on pairs of the held-out "
                    'synthetic routes (config/heldout_synthetic.yaml), read from '
                    '--heldout-root when it holds the stamped rendered set, else rendered on '
                    'the fly. Each writes OUT/NAME.md (table), OUT/NAME.png (plot) and '
                    'OUT/NAME.json (raw numbers); "all" also writes OUT/experiments.md.')
    parser.add_argument('which', choices=EXPERIMENTS + ('all',), help='experiment to run')
    parser.add_argument('--model', required=True,
                        help='checkpoint of the main (multi-iteration) model')
    parser.add_argument('--model-1iter', default=None,
                        help='checkpoint of the 1-iteration model (joins the iteration '
                             'ablation, frame skip and depth scale)')
    parser.add_argument('--frames', type=positive_int, default=40,
                        help='held-out frames to use in total, in segments of max stride + 1 '
                             '(default 40: 8 segments, 32 stride-1 pairs)')
    parser.add_argument('--out', default='out/experiments',
                        help='output folder (default out/experiments)')
    parser.add_argument('--heldout-root', default='out/heldout_synthetic',
                        help='rendered held-out set to read when stamped (default '
                             'out/heldout_synthetic; never written)')
    parser.add_argument('--ablation-pairs', type=positive_int, default=8,
                        help='stride-1 pairs of the iteration ablation (PFT is its costly '
                             'part; default 8)')
    parser.add_argument('--pft-epochs', type=positive_int, default=None,
                        help="PFT epochs per pair (default: the checkpoint's, 20)")
    parser.add_argument('--max-stride', type=positive_int, default=4,
                        help='largest frame stride of the frame-skip experiment (default 4)')
    parser.add_argument('--device', default='cpu', help='auto, cpu, cuda or cuda:N '
                        '(default cpu)')
    parser.add_argument('--threads', type=positive_int, default=1,
                        help='torch CPU threads (default 1: on a CPU shared with training '
                             'jobs, more threads than free cores slow everything down)')
    parser.set_defaults(handler=run)
    return parser


def run(args) -> int:
    """Run the experiments ``args`` name and return the exit code."""
    import torch

    from tcsfm_ros.core.checkpoint import CheckpointError
    from tcsfm_ros.core.device import select_device
    from tcsfm_ros import experiments

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        device = select_device(args.device)
        model = experiments.load_model(args.model, device=device)
        model_1iter = None
        if args.model_1iter:
            model_1iter = experiments.load_model(args.model_1iter, device=device)
    except (CheckpointError, ValueError) as error:
        print(f'tcsfm experiment: {error}', file=sys.stderr)
        return 2
    strides = tuple(range(1, args.max_stride + 1))
    settings = experiments.Settings(frames=args.frames, strides=strides,
                                    ablation_pairs=args.ablation_pairs,
                                    pft_epochs=args.pft_epochs)
    names = list(EXPERIMENTS) if args.which == 'all' else [args.which]
    started = time.perf_counter()

    def progress(message):
        print(f'[{time.perf_counter() - started:6.1f} s] {message}', flush=True)

    try:
        segments = experiments.heldout_segments(args.frames, args.max_stride + 1,
                                                root=args.heldout_root)
    except ValueError as error:
        print(f'tcsfm experiment: {error}', file=sys.stderr)
        return 2
    origin = '/'.join(sorted({s.origin for s in segments}))
    progress(f'{len(segments)} held-out segments of {args.max_stride + 1} frames ({origin})')
    results = experiments.run_experiments(names, model, segments, args.out, settings,
                                          model_1iter, device, progress)
    for result in results:
        print(f'{result.name}: {Path(args.out) / result.name}.md, .png, .json '
              f'({result.seconds:.0f} s)')
    return 0
