"""Entry point of the ``tcsfm`` command."""

import argparse
import dataclasses
import json
from pathlib import Path
import sys

from tcsfm_ros import __version__
from tcsfm_ros.cli import (bench, convert, eval as eval_command, experiment, export, play,
                           replay, synth, train)


def _demo(args) -> int:
    """Run the DDS demo (:mod:`tcsfm_ros.demo`); print the report's path and headline numbers."""
    from tcsfm_ros.core.checkpoint import CheckpointError
    from tcsfm_ros.demo import DemoError, run_demo
    if args.frames < 2 or not args.rate > 0:
        print('tcsfm demo: --frames must be at least 2 and --rate positive', file=sys.stderr)
        return 2
    try:
        demo = run_demo(args.out, model=args.model, frames=args.frames, seed=args.seed,
                        moving_objects=args.moving_objects, rate=args.rate, device=args.device,
                        preview_every=args.preview_every, video=not args.no_video)
    except (DemoError, CheckpointError, OSError) as error:
        print(f'tcsfm demo: {error}', file=sys.stderr)
        return 2
    metrics = demo.result.metrics
    print(f'{demo.frames_tracked}/{demo.frames_sent} frames tracked '
          f'({demo.frames_received if demo.frames_received is not None else "n/a"} received '
          f'by vo_node), {len(metrics["gaps"])} gap(s)')
    truth = metrics.get('ground_truth', {})
    if 'ate_m' in metrics:
        def number(value, unit):
            return 'n/a' if value is None else f'{value:.3g} {unit}'
        ate, t_err = metrics['ate_m'], metrics['t_err_percent']
        print(f'against the exact synthetic poses ({truth.get("frames_evaluated")} frames, '
              f'{truth.get("path_length_m", 0):.0f} m, segments '
              f'{truth.get("segment_lengths_m")} m):')
        for name, label in (('raw', 'no alignment'), ('scale', 'one scale'),
                            ('sim3', 'Sim(3)')):
            print(f'  {label:13s} ATE {number(ate.get(name), "m")}, '
                  f't_err {number(t_err.get(name), "%")}')
    print(f'report: {demo.result.out / "report.md"}')
    if demo.node_returncode not in (0, None):
        print(f'tcsfm demo: vo_node exited with status {demo.node_returncode}; see '
              f'{demo.result.out / "vo_node.log"}', file=sys.stderr)
        return 1
    if demo.frames_tracked != demo.frames_sent:
        print(f'tcsfm demo: only {demo.frames_tracked} of {demo.frames_sent} frames were '
              f'tracked; see {demo.result.out / "frames.csv"} and vo_node.log', file=sys.stderr)
        return 1
    return 0


def _overfit(args) -> int:
    """Overfit both networks to one rendered pair and write the curves and depth to a folder."""
    import cv2
    import numpy as np

    from tcsfm_ros.core.checkpoint import CheckpointError
    from tcsfm_ros.training.overfit import CAUSAL_MOTION, overfit_pair, OverfitSettings

    out = Path(args.out)
    settings = OverfitSettings(steps=args.steps, seed=args.seed, initial_model=args.init_model)
    if args.pair == 'causal':
        settings = dataclasses.replace(settings, motion=CAUSAL_MOTION)
    start = (f'both networks initialised from {args.init_model}' if args.init_model else
             'randomly initialised networks')

    def progress(record):
        if record.step % 20 == 0 or record.step == settings.steps:
            print(f'step {record.step:4d}  loss {record.total:.4f}  photometric '
                  f'{record.photometric:.4f}  rotation error {record.rotation_error_rad:.4f} rad'
                  f'  translation error {record.translation_error_rel:.3f}  '
                  f'{record.seconds:6.1f} s', flush=True)

    try:
        result = overfit_pair(settings, progress=progress)
    except (CheckpointError, ValueError) as error:  # --init-model unreadable, or another model
        print(f'tcsfm overfit: --init-model: {error}', file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    first, last = result.history[0], result.history[-1]
    metrics = {
        'what': f'overfit to one rendered pair, full paper loss, {start}',
        'steps': settings.steps, 'seed': settings.seed, 'pair': args.pair,
        'initial_model': args.init_model,
        'config': settings.config.to_dict(),
        'photometric_first': first.photometric, 'photometric_last': last.photometric,
        'photometric_cut': 1.0 - last.photometric / first.photometric,
        'rotation_error_rad_first': first.rotation_error_rad,
        'rotation_error_rad_last': last.rotation_error_rad,
        'translation_error_rel_first': first.translation_error_rel,
        'translation_error_rel_last': last.translation_error_rel,
        'true_xi': result.true_xi, 'final_xi': result.final_xi,
        'final_forward_xi': result.final_forward_xi,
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
        '# tcsfm overfit: one rendered pair', '',
        f'{start[0].upper() + start[1:]}, {settings.steps} Adam steps of the full `paper` '
        'loss (forward + inverse, 4-pass feedback-coupled egomotion) on one '
        f'{args.pair} pair of the analytic street scene with exact depth and motion '
        f'(log target_T_source = {list(settings.motion)}, [t m, r rad]).', '',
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
    demo = commands.add_parser(
        'demo', help='the main job: a synthetic drive through vo_node over ROS 2, evaluated',
        description='Render a synthetic drive into a bag, start vo_node (a separate process, '
                    'queue.mode all) with the model, play the bag into it over DDS, record its '
                    'outputs and write the report tcsfm replay writes (metrics against the '
                    'exact synthetic poses). Run it in a loopback-only network namespace for '
                    'testing, as make demo does.')
    demo.add_argument('--out', default='out/demo',
                      help="output folder (default: out/demo; an earlier demo's files in it "
                      'are replaced)')
    demo.add_argument('--model', help='checkpoint (default: the shipped models/'
                      'tcsfm_synthetic.pt)')
    demo.add_argument('--frames', type=int, default=300,
                      help='frames to render at 10 Hz (default 300)')
    demo.add_argument('--seed', type=int, default=900,
                      help='synthetic world seed (default 900: not a training seed)')
    demo.add_argument('--moving-objects', type=int, default=2,
                      help='independently moving cars (default 2)')
    demo.add_argument('--rate', type=float, default=1.0,
                      help='playback speed factor (default 1: real time)')
    demo.add_argument('--device', default='auto', help="the node's device: auto | cpu | cuda")
    demo.add_argument('--preview-every', type=int, default=10,
                      help='depth PNG every N tracked frames (0: none; default 10)')
    demo.add_argument('--no-video', action='store_true', help='do not write depth.mp4')
    demo.set_defaults(handler=_demo)
    overfit = commands.add_parser(
        'overfit', help='overfit freshly initialised (or --init-model) networks to one '
        'rendered pair with the full loss and write a report')
    overfit.add_argument('--out', default='out/overfit',
                         help='output folder (default: out/overfit)')
    overfit.add_argument('--steps', type=int, default=200,
                         help='optimiser steps (default 200)')
    overfit.add_argument('--seed', type=int, default=0,
                         help='scene and weight seed (default 0)')
    overfit.add_argument('--pair', choices=('default', 'causal'), default='default',
                         help='default: the source 1 m ahead of the target; causal: 1 m behind, '
                         "as the tracker's previous frame when driving forward")
    overfit.add_argument('--init-model', metavar='PATH',
                         help='start both networks from this checkpoint of ours (same '
                         'architecture as the overfit: 64x192, encoder width 16, e.g. the '
                         'shipped model) instead of random weights')
    overfit.set_defaults(handler=_overfit)
    for module in (synth, convert, train, export, replay, play, eval_command, experiment, bench):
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
