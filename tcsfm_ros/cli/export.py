"""``tcsfm export`` (a checkpoint -> a shipped model, ONNX graphs, the cache) and ``curves``."""

import argparse

from tcsfm_ros.cli.arguments import add_deprecated_flag, add_overrides_option


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``export`` and ``curves`` on ``subparsers`` (an argparse subparsers action)."""
    export = subparsers.add_parser(
        'export', help='write a checkpoint as a shipped model (fp16, no classifier, SHA256SUMS)',
        description='Write CHECKPOINT in float16 without the unused ImageNet classifier of '
                    'the encoder to OUT and record its SHA-256 in SHA256SUMS next to OUT.')
    export.add_argument('checkpoint', help='checkpoint to export (e.g. RUN/checkpoints/best.pt)')
    export.add_argument('--out', help='model file to write, e.g. models/tcsfm_synthetic.pt '
                        '(with --onnx: a folder); required unless --cache')
    export.add_argument('--onnx', action='store_true',
                        help='write depth.onnx, egomotion.onnx and tcsfm_onnx.json (inputs, '
                             'pre-processing, constants) into the folder OUT instead; needs '
                             "the extra: pip install 'tcsfm_ros[onnx]'")
    export.add_argument('--preset', default=None,
                        help="config of an authors' best_model.pt (authors_kitti)")
    export.add_argument('--cache', action='store_true',
                        help='instead: build the backend cache of the checkpoint (the exported '
                             'and compiled networks vo_node reads at start-up) for the '
                             "inference settings of --set, e.g. in a robot's image")
    add_overrides_option(export, "with --cache: the robot's node's inference settings, e.g. "
                         'inference.backend=openvino (auto, onnxruntime, openvino; default '
                         'auto) inference.threads=4 (0, the default: the cores this process '
                         'may use; part of the cache key) inference.cache_dir=DIR (default: '
                         '$TCSFM_CACHE_DIR, else $XDG_CACHE_HOME/tcsfm_ros, else '
                         '~/.cache/tcsfm_ros)')
    # Deprecated names of the inference keys.
    add_deprecated_flag(export, '--cache-dir', 'inference.cache_dir')
    add_deprecated_flag(export, '--backend', 'inference.backend')
    add_deprecated_flag(export, '--threads', 'inference.threads', type=int)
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
    """Export the checkpoint and print its SHA-256 (``--onnx``: the graphs and their JSON)."""
    from tcsfm_ros.core.checkpoint import CheckpointError
    if args.cache:
        return run_export_cache(args)
    if not args.out:
        print('tcsfm export: --out is required (unless --cache)')
        return 2
    if args.onnx:
        return run_export_onnx(args)
    from tcsfm_ros.training.export import export_model

    try:
        digest = export_model(args.checkpoint, args.out)
    except CheckpointError as error:
        print(f'tcsfm export: {error}')
        return 2
    print(f'{digest}  {args.out}')
    return 0


def run_export_onnx(args) -> int:
    """Write the ONNX graphs of the checkpoint and their JSON into the folder ``args.out``."""
    from tcsfm_ros.core.backends import BackendError
    from tcsfm_ros.core.checkpoint import CheckpointError, load_checkpoint
    from tcsfm_ros.core.onnx_bundle import BUNDLE_JSON, write_onnx_bundle

    try:
        checkpoint = load_checkpoint(args.checkpoint, args.preset)
        record = write_onnx_bundle(checkpoint.run_config, checkpoint.networks('cpu'), args.out,
                                   source=str(args.checkpoint))
    except (CheckpointError, BackendError, OSError) as error:
        print(f'tcsfm export: {error}')
        return 2
    for kind, network in record['networks'].items():
        print(f'{network["sha256"]}  {args.out}/{network["file"]}  {network["input"]["shape"]}')
    print(f'wrote {args.out}/{BUNDLE_JSON}')
    return 0


def run_export_cache(args) -> int:
    """Build the backend cache entries of the checkpoint's networks; print what was found."""
    import logging
    import sys

    import torch

    from tcsfm_ros.core.backend_cache import LOG as cache_log
    from tcsfm_ros.core.backends import BackendError, tracker_forwards
    from tcsfm_ros.core.checkpoint import CheckpointError, load_checkpoint
    from tcsfm_ros.core.config import ConfigError, parse_overrides, PFTMode

    handler = logging.StreamHandler(sys.stdout)  # the cache's INFO lines (a rebuilt entry)
    cache_log.addHandler(handler)
    level, cache_log.level = cache_log.level, logging.INFO
    try:
        checkpoint = load_checkpoint(args.checkpoint, args.preset)
        config = checkpoint.run_config.with_overrides(parse_overrides(args.set))
        if config.inference.cache_dir == 'none':
            print('tcsfm export: inference.cache_dir none: there is no cache to build')
            return 2
        *_, what = tracker_forwards(config.inference, config.pft.mode is not PFTMode.OFF,
                                    config.model, *checkpoint.networks('cpu'), 'cpu',
                                    torch.float32)
    except (CheckpointError, ConfigError, BackendError, OSError) as error:
        print(f'tcsfm export: {error}')
        return 2
    finally:
        cache_log.removeHandler(handler)
        cache_log.setLevel(level)
    if not any('cache' in info for info in what.values()):
        print(f'tcsfm export: inference.backend {config.inference.backend} runs torch here (no '
              'onnxruntime or openvino extra installed): torch needs no cache')
        return 2
    words = {'miss': 'built', 'hit': 'already cached', 'not read': 'not needed'}
    for kind, info in what.items():
        found = ', '.join(f'{entry} {words.get(status, status)}' for entry, status in
                          info['cache'].items() if entry != 'dir') if 'cache' in info \
            else 'torch, not cached'
        print(f'{kind}: {info["backend"]} {info["version"]}, {info["intra_op"]} threads, '
              f'{config.model.image_height}x{config.model.image_width}: {found} '
              f'({info["build_s"]:.2f} s)')
    folders = sorted({info['cache']['dir'] for info in what.values() if 'cache' in info})
    print(f'cache folder: {", ".join(folders)}')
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
