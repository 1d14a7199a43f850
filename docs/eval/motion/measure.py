"""Issue 25's measurement: ``tcsfm eval`` once per motion model, the tracking done once.

Usage (from the repository root, the same arguments as ``tcsfm eval`` without ``--out``)::

    OUT=DIR python docs/eval/motion/measure.py free,planar,nonholonomic EVAL-ARGUMENTS...

writes ``DIR/<model>/eval.md`` and ``eval.json`` for each motion model, as ``tcsfm eval ...
--set motion.model=<model> --out DIR/<model>`` would. The motion prior never feeds back into
the estimation (egomotion, PFT, the refinement and the scale see only images and depth), so
each (sequence, mode) is tracked once with ``motion.model=free`` and each prior is then applied
to that run's frame-to-frame motions with the tracker's own :class:`MotionPrior` (in order, then
re-chained). ``CHECK=1`` tracks every run for real instead (to show that both give the same
figures). It prints the contradiction count of every run (frames, refine, count).
"""

import copy
import hashlib
import json
import os
import sys

import numpy as np

from tcsfm_ros.cli.main import main
from tcsfm_ros.core.config import CameraConfig, MotionConfig
from tcsfm_ros.core.motion import MotionPrior
from tcsfm_ros.core.tracker import base_T_camera_matrix
from tcsfm_ros.evaluation import runner

REAL = runner.track_sequence
CACHE = {}
COUNTS = {}


def apply_prior(world_T_camera: np.ndarray, motion: MotionConfig):
    """Return ``(world_T_camera`` ``[N,4,4]`` with ``motion`` applied per step, contradictions)."""
    prior = MotionPrior(motion, base_T_camera_matrix(CameraConfig()))
    out = [world_T_camera[0].copy()]
    for previous, current in zip(world_T_camera[:-1], world_T_camera[1:]):
        step, _ = prior.apply(np.linalg.inv(previous) @ current)
        out.append(out[-1] @ step)
    return np.stack(out), prior.contradictions


def track_once(model, frames, *args, overrides=None, **kwargs):
    """Stand in for ``runner.track_sequence``: track with ``free`` once, apply the prior."""
    overrides = dict(overrides or {})
    motion_keys = {k: overrides.pop(k) for k in list(overrides) if k.startswith('motion.')}
    if any(k.startswith('camera.') for k in overrides):
        raise SystemExit('measure.py applies the prior with the default camera mounting only')
    motion = MotionConfig(**{k.split('.', 1)[1]: v for k, v in motion_keys.items()})
    refine = overrides.get('egomotion.refine', 'off')
    if os.environ.get('CHECK') == '1':
        tracked = REAL(model, frames, *args, overrides=dict(overrides, **motion_keys), **kwargs)
        COUNTS.setdefault(motion.model.value, []).append((len(tracked), refine, 'tracked'))
        return tracked
    key = (hashlib.sha256(np.ascontiguousarray(frames.poses).tobytes()).hexdigest(),
           json.dumps(sorted(overrides.items()), default=str), repr(args),
           json.dumps(sorted(kwargs.items()), default=str))
    if key not in CACHE:
        CACHE[key] = REAL(model, frames, *args, overrides=overrides, **kwargs)
    tracked = copy.copy(CACHE[key])
    tracked.world_T_camera, count = apply_prior(CACHE[key].world_T_camera, motion)
    COUNTS.setdefault(motion.model.value, []).append((len(tracked), refine, count))
    return tracked


def run(models, arguments):
    """Run ``tcsfm eval ARGUMENTS --set motion.model=M --out $OUT/M`` for each model M."""
    runner.track_sequence = track_once
    status = 0
    for name in models:
        print('eval', name, flush=True)
        argv = ['eval', *arguments, '--out', os.path.join(os.environ['OUT'], name)]
        # One --set list (argparse keeps only the last): the model goes into the given one.
        at = argv.index('--set') + 1 if '--set' in argv else len(argv)
        argv[at:at] = (['--set'] if at == len(argv) else []) + [f'motion.model={name}']
        status |= main(argv)
        print('contradictions (frames, refine, count):', COUNTS.get(name), flush=True)
    return status


if __name__ == '__main__':
    sys.exit(run(sys.argv[1].split(','), sys.argv[2:]))
