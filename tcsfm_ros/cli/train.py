"""``tcsfm train``: train the depth and egomotion networks (CPU, one GPU, or torchrun DDP).

Examples::

    tcsfm train --config config/train_synthetic.yaml --out out/train_synthetic
    tcsfm train --config config/train_kitti.yaml data.root=/data/kitti_odometry train.steps=200
    tcsfm train --out out/train_synthetic --resume          # continue from last.pt
    torchrun --nproc_per_node 2 -m tcsfm_ros.cli.train --config config/train_kitti.yaml ...

Overrides are dotted ``key=value`` pairs, values parsed as YAML (``train.steps=200``,
``model.encoder_width=16``, ``loss.preset=authors_code``, ``data.train_sequences=[0,1]``).
"""

import argparse
import os
from pathlib import Path
import sys

from tcsfm_ros.core.threads import prefer_passive_waiting


def _resolve_config(args):
    """Return the training config from ``--config`` (or the resumed run's) plus overrides."""
    from tcsfm_ros.core.config import parse_overrides
    from tcsfm_ros.training.config import load_training_config
    overrides = parse_overrides(args.overrides)
    path = args.config
    if path is None and args.resume is not None:
        path = Path(args.out) / 'config.yaml'
    return load_training_config(path, overrides)


def _resume_path(args):
    if args.resume is None:
        return None
    if args.resume == 'auto':
        return Path(args.out) / 'checkpoints' / 'last.pt'
    return Path(args.resume)


def _run(args) -> int:
    import torch

    from tcsfm_ros.core.checkpoint import CheckpointError
    from tcsfm_ros.core.config import ConfigError
    from tcsfm_ros.training.trainer import train

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        config = _resolve_config(args)
        result = train(config, args.out, resume=_resume_path(args), device=args.device,
                       progress=not args.no_progress, stop_at=args.stop_at)
    except (ConfigError, CheckpointError) as error:
        print(f'tcsfm train: {error}', file=sys.stderr)
        return 2
    if int(os.environ.get('RANK', '0')) == 0:
        print(result.summary(), flush=True)
    return 0


def add_parser(subparsers):
    """Register ``train`` on the ``tcsfm`` sub-command parsers."""
    parser = subparsers.add_parser(
        'train', help='train the depth and egomotion networks (self-supervised)',
        description='Train the depth and egomotion networks with the self-supervised objective. '
                    'Multi-GPU / multi-machine: launch with torchrun.')
    configure(parser)
    return parser


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``tcsfm train`` to ``parser``."""
    parser.add_argument('--config', help='training YAML (a delta on the defaults); with '
                        "--resume and no --config, the run's own config.yaml")
    parser.add_argument('--out', default='out/train', help='output folder (default out/train)')
    parser.add_argument('--resume', nargs='?', const='auto', default=None, metavar='LAST_PT',
                        help='continue a run: from OUT/checkpoints/last.pt, or the given file')
    parser.add_argument('--device', default=None,
                        help='cpu, cuda, cuda:N (default: CUDA when available, else CPU)')
    parser.add_argument('--stop-at', type=int, default=None, metavar='STEP',
                        help='stop after this step (checkpoint written) without changing the '
                        'schedule; continue later with --resume')
    parser.add_argument('--threads', type=int, default=0,
                        help="CPU threads of this training process's torch (default: torch's "
                             'choice); not inference.threads, which is how a node runs the '
                             'model')
    parser.add_argument('--no-progress', action='store_true', help='no tqdm progress bar')
    parser.add_argument('overrides', nargs='*', metavar='KEY=VALUE',
                        help='dotted overrides, e.g. train.steps=200 model.encoder_width=16')
    parser.set_defaults(handler=_run)


def main(argv=None) -> int:
    """Run ``tcsfm train`` on its own (``python -m tcsfm_ros.cli.train``, torchrun ``-m``)."""
    prefer_passive_waiting()  # before anything loads torch (OpenMP reads it once)
    parser = argparse.ArgumentParser(prog='tcsfm train')
    configure(parser)
    args = parser.parse_args(argv)
    return args.handler(args)


if __name__ == '__main__':
    sys.exit(main())
