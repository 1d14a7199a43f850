"""``tcsfm eval``: the evaluation table (odometry and depth) of trained models and baselines.

The protocol is :mod:`tcsfm_ros.evaluation.protocol`; this is its command line. Example (the
full evaluation; DATA is the folder that holds the KITTI excerpts)::

    tcsfm eval --model out/train_synthetic/checkpoints/best.pt
        --model-1iter out/train_synthetic_1iter/checkpoints/best.pt
        --heldout config/heldout_synthetic.yaml --heldout-root out/heldout_synthetic
        --kitti DATA/kitti_odometry --depth DATA/kitti_raw_depth
        --modes 1/1,4/4,4/4+refine,4/4+pft,4/4+pft+refine --baselines --out out/eval

Modes are ``TRAINED/TEST[+pft][+refine]``: the model trained with TRAINED feedback passes
(``--model`` and ``--model-1iter`` are told apart by the iterations their checkpoints record),
run with TEST passes, with per-frame test-time fine-tuning for ``+pft`` and the photometric
pose refinement for ``+refine``. A ``+pft`` mode runs on the first ``--pft-frames`` frames of
every sequence only; every other mode and baseline is then scored on those same frames too.

Writes ``OUT/eval.md`` (the tables, with the per-frame cost of every mode) and
``OUT/eval.json`` (every figure).
"""

import argparse
import sys

from tcsfm_ros.cli.arguments import (add_deprecated_flag, add_overrides_option, override_key,
                                     size_torch_pools)


def _run(args) -> int:
    from tcsfm_ros.core.checkpoint import CheckpointError
    from tcsfm_ros.core.config import ConfigError, parse_overrides
    from tcsfm_ros.evaluation.protocol import EvalError, run
    from tcsfm_ros.core.platforms import platform_overrides
    from tcsfm_ros.replay import ReplayError
    try:
        # --platform under --set (a key the user names wins), recorded as the --set it is.
        args.set = [f'{key}={value}' for key, value in platform_overrides(args.platform).items()
                    if not any(override_key(item) == key for item in args.set)] + args.set
        size_torch_pools(parse_overrides(args.set))
        run(args)
    except (EvalError, CheckpointError, ConfigError, ReplayError, OSError, ValueError) as error:
        print(f'tcsfm eval: {error}', file=sys.stderr)
        return 2
    return 0


def add_parser(commands) -> argparse.ArgumentParser:
    """Register the ``eval`` subcommand on ``commands`` (an argparse subparsers action)."""
    parser = commands.add_parser(
        'eval', help='evaluate models and baselines: odometry (t_err, r_err, ATE) and depth',
        description='Track the held-out synthetic routes, KITTI odometry sequences and KITTI '
                    'LiDAR depth frames with each mode (TRAINED/TEST iterations, +pft for '
                    'test-time fine-tuning, +refine for the photometric pose refinement) and '
                    'the baselines; write OUT/eval.md (tables) and OUT/eval.json.')
    parser.add_argument('--model', required=True, help='checkpoint (e.g. the 4-iteration '
                        'model); its recorded training iterations decide which modes it serves')
    parser.add_argument('--model-1iter', help='the separately trained 1-iteration model')
    parser.add_argument('--heldout', default=None, help='held-out set file (default '
                        'config/heldout_synthetic.yaml)')
    parser.add_argument('--heldout-root', help='folder the held-out set is rendered in (KITTI '
                        'layout); never written to')
    parser.add_argument('--kitti', help='KITTI odometry root (sequences/, poses/)')
    parser.add_argument('--kitti-sequences', nargs='+', help='KITTI sequences (default: all '
                        'with poses and image_0)')
    parser.add_argument('--depth', help='KITTI raw folder with image_02/data and '
                        'proj_depth/groundtruth/image_02 (LiDAR depth frames)')
    parser.add_argument('--modes', default='1/1,4/4,4/4+pft',
                        help='comma-separated TRAINED/TEST[+pft][+refine], e.g. '
                        '1/1,4/4,4/4+refine,4/4+pft,4/4+pft+refine; +refine: the photometric '
                        'pose refinement (egomotion.refine=photometric) (default '
                        '1/1,4/4,4/4+pft)')
    parser.add_argument('--baselines', action='store_true',
                        help='add zero motion and constant velocity (oracle start)')
    parser.add_argument('--pft-frames', type=int, default=60,
                        help='+pft modes run on the first N frames of every sequence (0: all; '
                        'default 60)')
    parser.add_argument('--max-depth', type=float, default=80.0,
                        help='depth cap in metres (default 80)')
    parser.add_argument('--max-segment-m', type=float, default=None,
                        help='drop devkit segment lengths above this (m), e.g. 400 for 100-400 '
                        'm segments (default: every devkit length shorter than the shortest '
                        'sequence; runs under 100 m keep their 10-50 m lengths)')
    add_overrides_option(parser, 'config overrides for every mode, e.g. '
                         "egomotion.window=centred (the paper's window: PFT sees both "
                         "neighbours, about twice the PFT cost; default causal, the node's), "
                         'scale.mode=network (default camera_height), inference.threads=1 '
                         "(torch's CPU threads; default torch's choice), pft.epochs=10")
    parser.add_argument('--platform', default='', help='platform preset for every mode: car | '
                        'ground_robot | handheld (tcsfm_ros/core/platforms.py); --set keys win')
    parser.add_argument('--device', default='cpu', help='auto | cpu | cuda | cuda:N '
                        '(default cpu)')
    # Deprecated names of config keys (the committed docs/eval/ commands still use them).
    add_deprecated_flag(parser, '--window', 'egomotion.window', choices=('causal', 'centred'))
    add_deprecated_flag(parser, '--scale-source', 'scale.mode',
                        choices=('camera_height', 'network', 'fixed'))
    add_deprecated_flag(parser, '--threads', 'inference.threads', type=int)
    parser.add_argument('--out', default='out/eval', help='output folder (default out/eval)')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    parser.set_defaults(handler=_run)
    return parser
