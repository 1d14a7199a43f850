"""``tcsfm export`` (a checkpoint -> a shipped fp16 model) and ``tcsfm curves`` (loss plots)."""

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``export`` and ``curves`` on ``subparsers`` (an argparse subparsers action)."""
    export = subparsers.add_parser(
        'export', help='write a checkpoint as a shipped model (fp16, no classifier, SHA256SUMS)',
        description='Write CHECKPOINT in float16 without the unused ImageNet classifier of '
                    'the encoder to OUT and record its SHA-256 in SHA256SUMS next to OUT.')
    export.add_argument('checkpoint', help='checkpoint to export (e.g. RUN/checkpoints/best.pt)')
    export.add_argument('--out', required=True, help='model file to write, e.g. '
                        'models/tcsfm_synthetic.pt')
    export.set_defaults(handler=run_export)
    curves = subparsers.add_parser(
        'curves', help='plot training and validation loss curves of training runs',
        description='Plot the photometric and supervised terms of the metrics.jsonl of each '
                    'run (training and validation) against step, one panel per term.')
    curves.add_argument('--run', action='append', required=True, metavar='LABEL=DIR',
                        help='a run folder (holding metrics.jsonl) with its label; repeatable')
    curves.add_argument('--out', required=True, help='PNG to write')
    curves.set_defaults(handler=run_curves)
    return export


def run_export(args) -> int:
    """Export the checkpoint and print its SHA-256."""
    from tcsfm_ros.core.checkpoint import CheckpointError
    from tcsfm_ros.training.export import export_model

    try:
        digest = export_model(args.checkpoint, args.out)
    except CheckpointError as error:
        print(f'tcsfm export: {error}')
        return 2
    print(f'{digest}  {args.out}')
    return 0


def run_curves(args) -> int:
    """Plot the runs' loss curves."""
    from tcsfm_ros.training.export import plot_loss_curves

    runs = []
    for item in args.run:
        label, sep, folder = item.partition('=')
        if not sep or not label or not folder:
            print(f'tcsfm curves: --run must be LABEL=DIR, got {item!r}')
            return 2
        runs.append((label, folder))
    try:
        print(f'wrote {plot_loss_curves(runs, args.out)}')
    except (OSError, ValueError) as error:
        print(f'tcsfm curves: {error}')
        return 2
    return 0
