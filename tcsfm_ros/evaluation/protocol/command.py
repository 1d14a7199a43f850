"""``tcsfm eval`` as a library call: validate the settings, run every dataset, write both files."""

import json
import math
from pathlib import Path
import platform
import time

from tcsfm_ros.evaluation.protocol.inputs import heldout_sequences, kitti_sequences
from tcsfm_ros.evaluation.protocol.modes import EvalError, load_models, parse_modes
from tcsfm_ros.evaluation.protocol.report import write_report
from tcsfm_ros.evaluation.protocol.scoring import evaluate_lidar, evaluate_trajectories


def _timing(run_log):
    """Frame-weighted mean per-stage timings (ms) of every mode over all its tracker runs."""
    totals = {}
    for run in run_log:
        bucket = totals.setdefault(run['mode'], {'frames': 0, 'sums': {}, 'weights': {}})
        bucket['frames'] += run['frames']
        for stage, value in run['timing_ms'].items():
            if math.isfinite(value):
                bucket['sums'][stage] = bucket['sums'].get(stage, 0.0) + value * run['frames']
                bucket['weights'][stage] = bucket['weights'].get(stage, 0) + run['frames']
    return {label: {'frames': b['frames'],
                    **{s: v / b['weights'][s] for s, v in b['sums'].items()}}
            for label, b in totals.items()}


def command_line(args) -> str:
    """Return the ``tcsfm eval`` command that reproduces ``args`` (every option explicit).

    A config setting is recorded by its one name, as the ``--set`` item it is (the deprecated
    ``--window``, ``--scale-source`` and ``--threads`` were turned into theirs as the command
    was parsed); the window and scale mode that ran are in the result's ``settings``.
    """
    parts = ['tcsfm eval', f'--model {args.model}']
    for option, value in (('--model-1iter', args.model_1iter), ('--heldout', args.heldout),
                          ('--heldout-root', args.heldout_root), ('--kitti', args.kitti),
                          ('--depth', args.depth)):
        if value is not None:
            parts.append(f'{option} {value}')
    if args.kitti_sequences:
        parts.append('--kitti-sequences ' + ' '.join(args.kitti_sequences))
    parts += [f'--modes {args.modes}'] + (['--baselines'] if args.baselines else [])
    parts += [f'--pft-frames {args.pft_frames}', f'--max-depth {args.max_depth:g}']
    if args.max_segment_m is not None:
        parts.append(f'--max-segment-m {args.max_segment_m:g}')
    if args.set:
        parts.append('--set ' + ' '.join(args.set))
    parts.append(f'--device {args.device}')
    parts.append(f'--out {args.out}')
    return ' '.join(parts)


# --- the command -------------------------------------------------------------------------------

def run(args) -> dict:
    """Run the evaluation described by parsed ``args``; write ``eval.md`` and ``eval.json``.

    ``args`` holds the options of ``tcsfm eval`` (``tcsfm_ros.cli.eval``) by their names;
    config settings (the window, the scale mode, ``inference.threads``) are its ``--set``
    items (``args.set``). torch's thread pools are sized by the command, once, from those,
    not here. Raises :class:`EvalError` (or ``ConfigError``, ``CheckpointError``) before
    anything runs when a setting or an input cannot be used.
    """
    from tcsfm_ros.evaluation.jsonsafe import json_safe

    start = time.perf_counter()
    load_start = _load_average()
    say = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    modes = parse_modes(args.modes)
    models = load_models([('--model', args.model), ('--model-1iter', args.model_1iter)])
    sample = _check(args, modes, models)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {
        'command': command_line(args),
        'modes': [m.label for m in modes],
        'models': {t: {k: v for k, v in info.items() if k != 'checkpoint'}
                   for t, info in models.items()},
        'settings': _settings(args, sample, modes),
    }
    result.update(_datasets(args, models, modes, say))
    result['timing'] = _timing(args.run_log)
    result['wall_s'] = time.perf_counter() - start
    result['settings']['load_average'] = {'start': load_start, 'end': _load_average()}
    result = json_safe(result)
    (out / 'eval.json').write_text(json.dumps(result, indent=1))
    write_report(result, out)
    say(f'wrote {out / "eval.md"} and {out / "eval.json"} in {result["wall_s"]:.0f} s')
    return result


def _check(args, modes, models):
    """Refuse what cannot run; set ``args.device_obj``, ``overrides``, ``run_log``.

    Returns the config a mode runs with (the ``+pft`` and ``+refine`` settings on when a mode
    has them), built up front so that a bad override fails before anything runs.
    """
    from tcsfm_ros.core.config import Config, parse_overrides
    from tcsfm_ros.core.device import select_device
    for mode in modes:
        if mode.trained not in models:
            raise EvalError(f'mode {mode.label} needs a model trained with {mode.trained} '
                            f'iteration(s); given: {sorted(models) or "none"}')
    if args.pft_frames is not None and args.pft_frames < 0:
        raise EvalError('--pft-frames must be >= 0 (0: all frames)')
    max_segment = args.max_segment_m
    if max_segment is not None and not (math.isfinite(max_segment) and max_segment >= 100):
        raise EvalError(f'--max-segment-m must be at least 100 (the shortest devkit segment), '
                        f'got {max_segment:g}')
    if not (args.heldout_root or args.kitti or args.depth):
        raise EvalError('nothing to evaluate: give --heldout-root, --kitti and/or --depth')
    try:
        args.device_obj = select_device(args.device)
    except ValueError as error:
        raise EvalError(str(error)) from None
    args.overrides = parse_overrides(args.set)
    args.run_log = []
    refine = next((m.overrides() for m in modes if m.refine), {})
    return Config().with_overrides({
        'pft.mode': 'per_frame' if any(m.pft for m in modes) else 'off', **args.overrides,
        **refine})


def _settings(args, sample, modes) -> dict:
    """Return the settings record of the result (what every mode shares)."""
    import torch
    settings = {'window': sample.egomotion.window, 'scale_source': sample.scale.mode.value,
                'camera_height_m': sample.scale.camera_height_m,
                'device': str(args.device_obj), 'threads': torch.get_num_threads(),
                'overrides': args.overrides, 'pft_frames': args.pft_frames,
                'pft': sample.to_dict()['pft'],
                'max_depth_m': args.max_depth, 'baselines': args.baselines,
                'max_segment_m': args.max_segment_m,
                'machine': f'{platform.machine()}, {_cpu_count()} CPU core(s)'}
    if any(m.refine for m in modes):
        settings['refine'] = {k: v for k, v in sample.to_dict()['egomotion'].items()
                              if k.startswith('refine')}
    return settings


def _datasets(args, models, modes, say) -> dict:
    """Track and score every dataset ``args`` names: ``{'heldout', 'kitti', 'lidar'}``."""
    from tcsfm_ros.data.synthetic.kitti import read_depth_png
    result = {}
    if args.heldout_root:
        heldout, routes = heldout_sequences(args.heldout, args.heldout_root)
        say(f'held-out synthetic: {len(routes)} routes of '
            f'{sorted({heldout.route_frames(seed) for seed in heldout.seeds})} frames')

        def depth_loader(paths):
            return lambda count: [read_depth_png(p) for p in paths[:count]]

        data = evaluate_trajectories(
            'heldout', [(n, s) for n, s, _ in routes],
            {n: depth_loader(p) for n, _, p in routes}, models, modes, args, say)
        data['config_hash'] = heldout.config_hash()
        data['heldout_file'] = str(args.heldout)
        result['heldout'] = data
    if args.kitti:
        sequences = kitti_sequences(args.kitti, args.kitti_sequences)
        say(f'KITTI odometry: sequences {", ".join(n for n, _ in sequences)}')
        result['kitti'] = evaluate_trajectories('kitti', sequences, None, models, modes, args,
                                                say)
    if args.depth:
        from tcsfm_ros.data.kitti import KittiRawDrive
        drive = KittiRawDrive(args.depth, camera=2, depth='png')
        say(f'KITTI LiDAR depth: {len(drive)} frames')
        result['lidar'] = evaluate_lidar(drive, models, modes, args, say)
    return result


def _load_average():
    """Return the 1-minute load average (None where the system has none)."""
    import os
    return os.getloadavg()[0] if hasattr(os, 'getloadavg') else None


def _cpu_count():
    import os
    return len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()
