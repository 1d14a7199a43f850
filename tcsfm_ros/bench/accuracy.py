"""The ``accuracy`` section of ``tcsfm bench``: the shipped model and the baselines, scored.

The model (its trained passes, 1 pass, and the trained passes + PFT) and the baselines of
:mod:`tcsfm_ros.evaluation.baselines` on the real KITTI excerpts of the data folder given to
``tcsfm bench --data DIR`` (``DIR/kitti_odometry``, sequences 06 and 01) and on the held-out
synthetic routes (rendered in memory), tracked and scored with
:mod:`tcsfm_ros.evaluation.runner`.
"""

from pathlib import Path
import time
from typing import Dict, Optional

from tcsfm_ros.bench.speed import model_dict

#: The KITTI odometry excerpts inside the ``--data`` folder.
KITTI_FOLDER = 'kitti_odometry'


class BenchError(RuntimeError):
    """An input ``tcsfm bench`` cannot use (the message says which)."""


def kitti_root(data_dir) -> Path:
    """Return ``data_dir/kitti_odometry``; raise :class:`BenchError` when it has no sequences."""
    if data_dir is None:
        raise BenchError('the accuracy section needs --data DIR: the test-data folder that '
                         f'holds {KITTI_FOLDER}/sequences (the real KITTI excerpts)')
    root = Path(data_dir) / KITTI_FOLDER
    if not (root / 'sequences').is_dir():
        raise BenchError(f'--data {data_dir}: no {KITTI_FOLDER}/sequences there (the real '
                         'KITTI excerpts the accuracy section tracks)')
    return root


def kitti_sequences(data_dir, limit: Optional[int]):
    """Return ``[(name, frames, intrinsics, gt [N,4,4])]`` of KITTI 06 and 01 under ``data_dir``.

    ``limit``: the first frames of each sequence only (None: all).
    """
    from tcsfm_ros.data.kitti import KittiOdometrySequence
    out = []
    root = kitti_root(data_dir)
    for name in ('06', '01'):
        if not (root / 'sequences' / name).is_dir():
            continue
        sequence = KittiOdometrySequence(root, name, camera=0)
        count = len(sequence) if limit is None else min(limit, len(sequence))
        frames = [sequence.frame(i) for i in range(count)]
        out.append((f'KITTI {name} (frames 0-{count - 1}, real, grey)', frames,
                    sequence.intrinsics, sequence.poses[:count]))
    return out


def heldout_sequences(frames: int):
    """Return the first ``frames`` frames of every held-out route, rendered in memory."""
    import numpy as np

    from tcsfm_ros.evaluation.heldout import load_heldout
    heldout = load_heldout()
    out = []
    for seed in heldout.seeds:
        route = heldout.sequence(seed)
        count = min(frames, len(route))
        rendered = [route.render(i).as_frame() for i in range(count)]
        out.append((f'held-out synthetic {seed} (frames 0-{count - 1})', rendered,
                    route.intrinsics, np.stack([f.world_T_camera for f in rendered])))
    return out, heldout.config_hash()


def odometry_row(evaluate, gt, estimate, seconds: float, extra=None) -> Dict[str, object]:
    metrics = evaluate(gt, estimate)
    row = {alignment: m.as_dict() for alignment, m in metrics.items()}
    row['seconds'] = seconds
    row.update(extra or {})
    return row


def accuracy_section(quick: bool, model_path: Optional[str], data_dir) -> Dict[str, object]:
    """Track the KITTI excerpts and held-out routes with the model and the baselines.

    Modes of the model: its trained passes at test time (4), 1 pass, and 4 passes + PFT
    (per frame, the paper's 20 epochs) on the frames that fit the time budget. Baselines on
    the same frames: zero motion, constant velocity (the ground-truth motion of the first
    pair: an oracle start) and ORB VO scaled by the same camera height (1.65 m). ``data_dir``:
    the folder holding ``kitti_odometry/`` (:func:`kitti_root`). torch's pools are as
    :func:`~tcsfm_ros.bench.run.run_bench` sized them (``threads``).
    """
    from tcsfm_ros.evaluation import baselines
    from tcsfm_ros.shipped_model import find_shipped_model
    try:
        from tcsfm_ros.evaluation.runner import evaluate_odometry, track_sequence
    except ImportError as error:
        return {'skipped': f'tcsfm_ros.evaluation.runner is not importable ({error})'}
    path = Path(model_path) if model_path else find_shipped_model()
    if path is None or not Path(path).is_file():
        return {'skipped': f'no model: {model_path or "the shipped model is not committed yet"}'}
    from tcsfm_ros.core.checkpoint import load_checkpoint
    checkpoint = load_checkpoint(path)
    trained = checkpoint.config.egomotion.iterations
    if quick:
        kitti_frames, heldout_frames, pft_frames, pft_epochs = 6, 6, 3, 2
    else:
        kitti_frames, heldout_frames, pft_frames, pft_epochs = None, 300, 51, 20
    sequences = kitti_sequences(data_dir, kitti_frames)
    heldout, heldout_hash = heldout_sequences(heldout_frames)
    sequences += heldout
    result = {'model': str(path), 'model_config': model_dict(checkpoint.config.model),
              'trained_iterations': trained, 'heldout_config_hash': heldout_hash,
              'scale': 'camera height 1.65 m (DNet ground plane) for the model and ORB VO',
              'protocol': ('causal window, metric scale from the camera height; devkit '
                           't_err/r_err at the segment lengths that fit the path (10-50 m '
                           'when it is shorter than 100 m: not the KITTI benchmark lengths), '
                           'ATE RMSE; raw and with one least-squares scale factor'),
              'pft': {'epochs': pft_epochs, 'frames': pft_frames, 'mode': 'per_frame'},
              'sequences': {}}
    for name, frames, intrinsics, gt in sequences:
        rows = {}
        for label, kwargs, limit in (
                (f'model, {trained} passes', {'iterations': trained}, None),
                ('model, 1 pass', {'iterations': 1}, None),
                (f'model, {trained} passes + PFT', {
                    'iterations': trained, 'pft': 'per_frame',
                    'overrides': {'pft.epochs': pft_epochs,
                                  'pft.average_last': min(5, pft_epochs)}}, pft_frames)):
            count = len(frames) if limit is None else min(limit, len(frames))
            start = time.perf_counter()
            tracked = track_sequence(checkpoint, frames[:count], keep_depth=False, **kwargs)
            rows[label] = odometry_row(evaluate_odometry, gt[:count], tracked.world_T_camera,
                                       time.perf_counter() - start,
                                       {'frames': count,
                                        'scale_sources': tracked.scale_source_counts()})
        images = [f.image for f in frames]
        rows['zero motion'] = odometry_row(evaluate_odometry, gt,
                                           baselines.zero_motion(len(frames)), 0.0,
                                           {'frames': len(frames)})
        motion = baselines.first_pair_motion(gt)
        rows['constant velocity (GT first-pair motion)'] = odometry_row(
            evaluate_odometry, gt, baselines.constant_velocity(len(frames), motion), 0.0,
            {'frames': len(frames)})
        start = time.perf_counter()
        orb = baselines.orb_vo(images, intrinsics)
        rows['ORB VO + camera-height scale'] = odometry_row(
            evaluate_odometry, gt, orb.world_T_camera, time.perf_counter() - start,
            dict(orb.summary(), frames=len(frames)))
        result['sequences'][name] = rows
    return result
