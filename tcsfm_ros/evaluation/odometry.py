"""Odometry figures of a trajectory against ground truth: devkit segment errors and the ATE.

:func:`evaluate_odometry` scores a trajectory (``[N,4,4]`` ``world_T_camera``, m) with the KITTI
devkit's segment errors (t_err %, r_err deg/100 m, :mod:`~tcsfm_ros.evaluation.kitti_odometry`)
and the ATE (m, :mod:`~tcsfm_ros.evaluation.ate_rpe`), for the two alignments of the paper's
protocol (:data:`ALIGNMENTS`); :func:`pool_odometry` pools sequences; :func:`yaw_rate_gain` says
how much of the turns the estimate has.
"""


from dataclasses import dataclass, field
import math
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from tcsfm_ros.evaluation import ate_rpe, kitti_odometry
from tcsfm_ros.evaluation.kitti_odometry import segment_lengths, SegmentErrors
from tcsfm_ros.evaluation.trajectory import as_poses, path_distances, relative_to_first


#: The two alignments every figure is given for, and what each means.
ALIGNMENTS = {
    'none': 'raw: no alignment, the metric scale the tracker recovered (camera height)',
    'scale': "one least-squares scale factor for the whole trajectory (the paper's protocol; "
             's = sum(gt . est) / sum(est . est) over the first-frame-relative positions)',
}
#: The two depth alignments: the metric depth as output, and per-image median scaling.


# --- odometry metrics --------------------------------------------------------------------------

@dataclass(frozen=True)
class OdometryMetrics:
    """Odometry figures of one trajectory (or a pool of them) under one alignment.

    Attributes:
        alignment: ``'none'`` or ``'scale'`` (see :data:`ALIGNMENTS`).
        t_err_percent: mean devkit translational segment error (%), NaN without segments.
        r_err_deg_per_100m: mean devkit rotational segment error (deg/100 m), NaN likewise.
        ate_m: ATE, RMSE of the position errors (m) after the alignment (evo's APE, translation
            part), over the first-frame-relative trajectories.
        scale: the factor applied to the estimated translations (1 for ``none``).
        scale_defined: False when the estimate has no translation at all, so every scale fits
            equally (then ``scale`` = 1 and the figures equal the raw ones).
        lengths_m: the segment lengths used (m).
        num_segments: segments averaged.
        num_frames: poses compared.
        path_length_m: ground-truth path length (m).
        segments: the per-segment devkit errors (for pooling sequences).
        ate_sse: sum of squared position errors (m^2, for pooling).
        ate_sim3_m: ATE (m) after Umeyama's Sim(3) alignment (rotation, translation and scale;
            ``evo_ape -as``), whatever ``alignment`` is: the shape of the trajectory alone.
        ate_sim3_sse: its sum of squared position errors (m^2, for pooling).

    """

    alignment: str
    t_err_percent: float
    r_err_deg_per_100m: float
    ate_m: float
    scale: float
    scale_defined: bool
    lengths_m: Tuple[float, ...]
    num_segments: int
    num_frames: int
    path_length_m: float
    segments: SegmentErrors = field(repr=False)
    ate_sse: float = field(repr=False, default=float('nan'))
    ate_sim3_m: float = float('nan')
    ate_sim3_sse: float = field(repr=False, default=float('nan'))

    def as_dict(self) -> Dict[str, Any]:
        """Return the figures as plain data (no per-segment arrays)."""
        return {'alignment': self.alignment, 't_err_percent': self.t_err_percent,
                'r_err_deg_per_100m': self.r_err_deg_per_100m, 'ate_m': self.ate_m,
                'ate_sim3_m': self.ate_sim3_m,
                'scale': self.scale, 'scale_defined': self.scale_defined,
                'lengths_m': list(self.lengths_m), 'num_segments': self.num_segments,
                'num_frames': self.num_frames, 'path_length_m': self.path_length_m}


def evaluate_odometry(gt, estimate, lengths: Optional[Sequence[float]] = None,
                      step_size: int = kitti_odometry.STEP_SIZE) -> Dict[str, OdometryMetrics]:
    """Score an estimated trajectory against ground truth, raw and scale-aligned.

    Args:
        gt: ``[N,4,4]`` ground-truth ``world_T_camera`` (camera optical frame, metres; any
            world frame: both are re-expressed relative to their first pose).
        estimate: ``[N,4,4]`` estimated ``world_T_camera`` of the same frames (e.g.
            :attr:`TrackedSequence.world_T_camera`), metres.
        lengths: devkit segment lengths (m); default :func:`segment_lengths` of the GT path
            length (the devkit's 100..800 m shorter than the path, else 10..50 m).
        step_size: segment start spacing in frames (devkit: 10).

    Returns:
        ``{'none': OdometryMetrics, 'scale': OdometryMetrics}``: t_err (%) and r_err
        (deg/100 m) from :func:`tcsfm_ros.evaluation.kitti_odometry.evaluate` (the official
        devkit segment errors) and ATE (m) from :func:`tcsfm_ros.evaluation.ate_rpe.ape`, for
        no alignment and for one least-squares scale factor (the same factor for all three
        figures). The scale alignment never rotates or shifts the estimate.
    """
    gt = relative_to_first(as_poses(gt))
    estimate = relative_to_first(as_poses(estimate))
    if gt.shape != estimate.shape:
        raise ValueError(f'{gt.shape[0]} GT poses vs {estimate.shape[0]} estimated poses')
    path_length = float(path_distances(gt)[-1]) if len(gt) else 0.0
    lengths = tuple(float(x) for x in (segment_lengths(path_length) if lengths is None
                                       else lengths))
    moving = bool(np.any(np.abs(estimate[:, :3, 3]) > 0))
    sim3 = ate_rpe.ape(gt, estimate, alignment='sim3' if moving else 'none')
    out = {}
    for alignment in ALIGNMENTS:
        devkit_alignment = alignment if (moving or alignment == 'none') else 'none'
        result = kitti_odometry.evaluate(gt, estimate, devkit_alignment, lengths, step_size)
        ape = ate_rpe.ape(gt, estimate, alignment=devkit_alignment)
        if devkit_alignment == 'scale' and not math.isclose(ape.transform.scale, result.scale,
                                                            rel_tol=1e-9):
            raise RuntimeError('the devkit and the ATE used different scale factors')
        out[alignment] = OdometryMetrics(
            alignment, result.t_err_percent, result.r_err_deg_per_100m, ape.stats.rmse,
            float(result.scale), moving or alignment == 'none', lengths,
            result.num_segments, int(gt.shape[0]), path_length, result.segments,
            ape.stats.sse, sim3.stats.rmse, sim3.stats.sse)
    return out


def frame_yaws(poses) -> np.ndarray:
    """Return ``[N-1]`` rotations (rad) about the camera's y (down) axis between frames.

    ``poses`` ``[N,4,4]`` ``world_T_camera`` in the camera optical frame (x right, y down, z
    forward); the yaw of ``camera_{i}_T_camera_{i+1}`` is ``atan2(R[0,2], R[2,2])``, positive
    for a turn to the right.
    """
    poses = as_poses(poses)
    relative = np.linalg.inv(poses[:-1]) @ poses[1:]
    return np.arctan2(relative[:, 0, 2], relative[:, 2, 2])


def yaw_rate_gain(gts: Sequence, estimates: Sequence) -> Dict[str, float]:
    """Fit ``estimated yaw = gain * true yaw + offset`` over all consecutive frame pairs.

    A gain below 1 means turns are under-rotated (heading drifts in every turn), an offset a
    steady bias on straight road. ``gts`` and ``estimates`` are lists of ``[N_k,4,4]``
    ``world_T_camera`` trajectories (same frames). Returns ``{'gain', 'offset_deg_per_frame',
    'pairs', 'turning_pairs'}`` (turning: |true yaw| > 0.2 deg); gain and offset are NaN when
    the true yaws do not vary (a straight route).
    """
    if len(gts) != len(estimates):
        raise ValueError(f'{len(gts)} GT trajectories vs {len(estimates)} estimates')
    true, estimated = [], []
    for gt, estimate in zip(gts, estimates):
        gt, estimate = as_poses(gt), as_poses(estimate)
        if gt.shape != estimate.shape:
            raise ValueError(f'{gt.shape[0]} GT poses vs {estimate.shape[0]} estimated poses')
        if len(gt) > 1:
            true.append(frame_yaws(gt))
            estimated.append(frame_yaws(estimate))
    true = np.concatenate(true) if true else np.zeros(0)
    estimated = np.concatenate(estimated) if estimated else np.zeros(0)
    gain = offset = float('nan')
    if true.size >= 2 and np.std(true) > 1e-6:
        gain, offset = np.polyfit(true, estimated, 1)
    return {'gain': float(gain), 'offset_deg_per_frame': float(np.degrees(offset)),
            'pairs': int(true.size),
            'turning_pairs': int(np.sum(np.abs(true) > math.radians(0.2)))}


def pool_odometry(results: Sequence[Mapping[str, OdometryMetrics]]
                  ) -> Dict[str, OdometryMetrics]:
    """Pool several sequences' :func:`evaluate_odometry` results, as the devkit does.

    t_err / r_err are the means over the segments of *all* sequences; the ATE is the RMSE over
    the frames of all sequences (each aligned on its own); ``scale`` is the mean of the
    per-sequence factors; ``path_length_m`` the sum.
    """
    if not results:
        raise ValueError('nothing to pool')
    out = {}
    for alignment in ALIGNMENTS:
        parts = [r[alignment] for r in results]
        segments = SegmentErrors.concatenate([p.segments for p in parts])
        t_err, r_err = segments.mean()
        frames = sum(p.num_frames for p in parts)
        lengths = tuple(sorted({x for p in parts for x in p.lengths_m}))
        out[alignment] = OdometryMetrics(
            alignment, t_err, r_err, math.sqrt(sum(p.ate_sse for p in parts) / frames),
            float(np.mean([p.scale for p in parts])), all(p.scale_defined for p in parts),
            lengths, len(segments), frames, sum(p.path_length_m for p in parts), segments,
            sum(p.ate_sse for p in parts),
            math.sqrt(sum(p.ate_sim3_sse for p in parts) / frames),
            sum(p.ate_sim3_sse for p in parts))
    return out
