"""Entry point of the ``tcsfm`` command."""

import argparse
import json
from pathlib import Path
import sys

from tcsfm_ros import __version__
from tcsfm_ros.cli import convert, export, play, replay, synth, train


def _demo(args) -> int:
    """Overfit both networks to one rendered pair and write the curves and depth to a folder."""
    import cv2
    import numpy as np

    from tcsfm_ros.training.overfit import overfit_pair, OverfitSettings

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = OverfitSettings(steps=args.steps, seed=args.seed)

    def progress(record):
        if record.step % 20 == 0 or record.step == settings.steps:
            print(f'step {record.step:4d}  loss {record.total:.4f}  photometric '
                  f'{record.photometric:.4f}  rotation error {record.rotation_error_rad:.4f} rad'
                  f'  translation error {record.translation_error_rel:.3f}  '
                  f'{record.seconds:6.1f} s', flush=True)

    result = overfit_pair(settings, progress=progress)
    first, last = result.history[0], result.history[-1]
    metrics = {
        'what': 'overfit of randomly initialised networks to one rendered pair, full paper loss',
        'steps': settings.steps, 'seed': settings.seed,
        'config': settings.config.to_dict(),
        'photometric_first': first.photometric, 'photometric_last': last.photometric,
        'photometric_cut': 1.0 - last.photometric / first.photometric,
        'rotation_error_rad_first': first.rotation_error_rad,
        'rotation_error_rad_last': last.rotation_error_rad,
        'translation_error_rel_first': first.translation_error_rel,
        'translation_error_rel_last': last.translation_error_rel,
        'true_xi': result.true_xi, 'final_xi': result.final_xi,
        'seconds': last.seconds,
        'history': [vars(h) for h in result.history],
    }
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=1))

    def colour(depth):
        inverse = 1.0 / depth.numpy()
        scaled = (255 * (inverse - inverse.min()) / max(np.ptp(inverse), 1e-9)).astype(np.uint8)
        return cv2.applyColorMap(scaled, cv2.COLORMAP_MAGMA)

    image = (result.target_image.permute(1, 2, 0).numpy() * 255).astype(np.uint8)[..., ::-1]
    panel = np.concatenate([image, colour(result.true_depth), colour(result.final_depth)])
    cv2.imwrite(str(out / 'target_true-depth_learned-depth.png'), panel)
    report = [
        '# tcsfm demo: overfit one rendered pair', '',
        f'Randomly initialised networks, {settings.steps} Adam steps of the full `paper` loss '
        '(forward + inverse, 4-pass feedback-coupled egomotion) on one pair of the analytic '
        'street scene with exact depth and motion.', '',
        '| | step 0 | last step |', '|---|---|---|',
        f'| photometric term | {first.photometric:.4f} | {last.photometric:.4f} |',
        f'| rotation error (rad) | {first.rotation_error_rad:.4f} | '
        f'{last.rotation_error_rad:.4f} |',
        f'| translation direction error (relative) | {first.translation_error_rel:.3f} | '
        f'{last.translation_error_rel:.3f} |', '',
        f'Wall time {last.seconds:.1f} s. `target_true-depth_learned-depth.png`: the target '
        'image, its exact inverse depth and the learned inverse depth.', '']
    (out / 'report.md').write_text('\n'.join(report))
    print(f'wrote {out / "report.md"}, {out / "metrics.json"}')
    return 0


def build_parser():
    """Build the argument parser of ``tcsfm``."""
    parser = argparse.ArgumentParser(
        prog='tcsfm',
        description='Tightly-coupled self-supervised structure from motion: tools around the '
                    'visual-odometry node.')
    parser.add_argument('--version', action='version', version='%(prog)s ' + __version__)
    commands = parser.add_subparsers(dest='command')
    demo = commands.add_parser('demo', help='overfit the networks to one rendered pair and '
                               'write a report (the most end-to-end job that exists so far)')
    demo.add_argument('--out', default='out/demo', help='output folder (default: out/demo)')
    demo.add_argument('--steps', type=int, default=200, help='optimiser steps (default 200)')
    demo.add_argument('--seed', type=int, default=0, help='scene and weight seed (default 0)')
    demo.set_defaults(handler=_demo)
    for module in (synth, convert, train, export, replay, play):
        module.add_parser(commands)
    return parser


def main(argv=None):
    """Run ``tcsfm`` with ``argv`` (the process arguments when None) and return its status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if getattr(args, 'steps', 1) < 1:
        parser.error('--steps must be at least 1')
    return args.handler(args)


if __name__ == '__main__':
    sys.exit(main())
