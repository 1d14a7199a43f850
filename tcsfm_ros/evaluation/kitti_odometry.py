"""KITTI odometry metrics: the official devkit segment errors, with kitti-odom-eval's options.

The segment errors follow the KITTI odometry devkit (``evaluate_odometry.cpp``) exactly:

* distances are the accumulated GT path length from frame 0;
* a segment starts at every ``step_size``-th frame (10) and, for each length (100, 200, ...,
  800 m), ends at the first frame whose distance *exceeds* (``>``) start distance + length;
  segments that run past the end of the sequence are dropped;
* the error pose is ``E = inv(inv(P_a) P_b) @ (inv(G_a) G_b)`` (P estimate, G ground truth);
  translational error ``|t(E)| / length`` and rotational error ``angle(E) / length`` (rad/m,
  ``angle = arccos(clip((trace(R) - 1) / 2, -1, 1))``).

:func:`evaluate` then reproduces kitti-odom-eval's ``eval_odom.py`` (Huangying-Zhan, commit
4b850b08): both trajectories re-expressed relative to their first pose, an optional alignment
(see :data:`ALIGNMENTS`), the per-sequence means of the segment errors over *all* segments of
*all* lengths (reported as % and deg/100 m), ATE (RMSE of position differences) and its RPE,
which is a **mean** (not an RMSE) over consecutive frame pairs.
"""

from dataclasses import dataclass, field
from typing import Dict, Iterable, Optional, Sequence, Tuple

import numpy as np

from tcsfm_ros.evaluation.trajectory import as_poses
from tcsfm_ros.evaluation.trajectory import path_distances
from tcsfm_ros.evaluation.trajectory import relative_to_first
from tcsfm_ros.evaluation.trajectory import rotation_angle_arccos
from tcsfm_ros.evaluation.trajectory import scale_lstsq
from tcsfm_ros.evaluation.trajectory import umeyama

#: The official KITTI segment lengths in metres.
KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)
#: Segment lengths for short runs (tens of metres), e.g. the 51-frame KITTI excerpts.
SHORT_LENGTHS = (10, 20, 25, 50)
#: The devkit's segment start spacing in frames.
STEP_SIZE = 10

#: kitti-odom-eval's ``--align`` options and what each does to the (first-frame-relative)
#: estimate before every metric is computed.
ALIGNMENTS = {
    'none': 'no alignment',
    'scale': 'one least-squares scale s = sum(gt.est) / sum(est.est) over all positions, '
             'applied to the estimated translations',
    'scale_7dof': 'Umeyama Sim(3) fit of the positions; only its scale is applied',
    '7dof': 'Umeyama Sim(3) fit of the positions; scale, then rotation + translation applied '
            'to every pose',
    '6dof': 'Umeyama SE(3) fit (scale 1) of the positions, applied to every pose',
}


def segment_lengths(path_length_m: float,
                    longest_m: Optional[float] = None) -> Tuple[float, ...]:
    """Return the devkit lengths (100..800 m) shorter than the path; if none, the short ones.

    A run shorter than 100 m (the 51-frame KITTI excerpts) has no devkit segment; it gets
    :data:`SHORT_LENGTHS` (10, 20, 25, 50 m) shorter than the path instead, which is not the
    KITTI benchmark and must be stated as such. ``longest_m`` (optional) drops the devkit
    lengths above it, e.g. 400 for the 100-400 m segments a target is stated for; it does not
    apply to the short lengths.
    """
    if longest_m is not None and not longest_m >= KITTI_LENGTHS[0]:
        raise ValueError(f'longest segment length must be at least {KITTI_LENGTHS[0]} m, '
                         f'got {longest_m}')
    devkit = tuple(float(x) for x in KITTI_LENGTHS
                   if x < path_length_m and (longest_m is None or x <= longest_m))
    if devkit:
        return devkit
    return tuple(float(x) for x in SHORT_LENGTHS if x < path_length_m)


@dataclass(frozen=True)
class SegmentErrors:
    """Per-segment devkit errors, one entry per (start frame, length) pair found.

    Attributes:
        first_frame: start frame of each segment.
        last_frame: end frame of each segment.
        length: nominal segment length (m).
        t_err: translational error per metre (unitless; x100 for %).
        r_err: rotational error per metre (rad/m).
        speed: ``length / (0.1 * (last - first + 1))`` (m/s, the devkit's 10 Hz assumption).
    """

    first_frame: np.ndarray
    last_frame: np.ndarray
    length: np.ndarray
    t_err: np.ndarray
    r_err: np.ndarray
    speed: np.ndarray

    def __len__(self) -> int:
        """Return the number of segments."""
        return int(self.first_frame.shape[0])

    @staticmethod
    def concatenate(parts: Iterable['SegmentErrors']) -> 'SegmentErrors':
        """Join the segments of several sequences (the devkit's all-sequences average)."""
        parts = list(parts)
        names = ('first_frame', 'last_frame', 'length', 't_err', 'r_err', 'speed')
        if not parts:
            return SegmentErrors(*(np.zeros(0) for _ in names))
        return SegmentErrors(*(np.concatenate([getattr(p, n) for p in parts]) for n in names))

    def mean(self) -> Tuple[float, float]:
        """Return ``(t_err %, r_err deg/100 m)`` averaged over all segments (NaN when none)."""
        if len(self) == 0:
            return float('nan'), float('nan')
        return (float(np.mean(self.t_err)) * 100.0,
                float(np.mean(self.r_err)) / np.pi * 180.0 * 100.0)

    def per_length(self) -> Dict[float, Tuple[float, float, int]]:
        """Return ``{length: (t_err %, r_err deg/100 m, number of segments)}``."""
        out = {}
        for length in np.unique(self.length):
            sel = self.length == length
            out[float(length)] = (float(np.mean(self.t_err[sel])) * 100.0,
                                  float(np.mean(self.r_err[sel])) / np.pi * 180.0 * 100.0,
                                  int(np.count_nonzero(sel)))
        return out


def last_frames(distances, first_frames, length: float) -> np.ndarray:
    """Return, per start frame, the first frame whose distance exceeds start + length, or -1.

    Vectorised form of the devkit's ``lastFrameFromSegmentLength``; ``distances`` must be
    non-decreasing (accumulated path lengths are).
    """
    distances = np.asarray(distances, dtype=np.float64)
    first_frames = np.asarray(first_frames, dtype=np.int64)
    if length <= 0:
        raise ValueError(f'segment length must be positive, got {length}')
    last = np.searchsorted(distances, distances[first_frames] + length, side='right')
    return np.where(last < distances.shape[0], last, -1)


def segment_errors(gt, est, lengths: Sequence[float] = KITTI_LENGTHS,
                   step_size: int = STEP_SIZE) -> SegmentErrors:
    """Compute the KITTI devkit segment errors of ``est`` against ``gt``.

    Args:
        gt: ``(N, 4, 4)`` ground-truth poses ``T_w_cam``.
        est: ``(N, 4, 4)`` estimated poses, frame ``i`` of both being the same instant.
        lengths: segment lengths in metres (GT path length).
        step_size: spacing of the segment start frames.

    Returns:
        The :class:`SegmentErrors`, ordered as the devkit lists them (by start frame, then by
        length).
    """
    gt = as_poses(gt)
    est = as_poses(est)
    if gt.shape[0] != est.shape[0]:
        raise ValueError(f'{gt.shape[0]} GT poses vs {est.shape[0]} estimated poses')
    if step_size < 1:
        raise ValueError(f'step_size must be >= 1, got {step_size}')
    n = gt.shape[0]
    lengths = np.asarray(lengths, dtype=np.float64)
    if n == 0 or lengths.size == 0:
        return SegmentErrors.concatenate([])
    dist = path_distances(gt)
    starts = np.arange(0, n, step_size)
    first = np.repeat(starts, lengths.size)
    seg_len = np.tile(lengths, starts.size)
    last = np.empty_like(first)
    for k, length in enumerate(lengths):
        last[k::lengths.size] = last_frames(dist, starts, float(length))
    keep = last >= 0
    first, last, seg_len = first[keep], last[keep], seg_len[keep]
    delta_gt = np.linalg.inv(gt[first]) @ gt[last]
    delta_est = np.linalg.inv(est[first]) @ est[last]
    error = np.linalg.inv(delta_est) @ delta_gt
    t = error[:, :3, 3]
    t_err = np.sqrt(t[:, 0] ** 2 + t[:, 1] ** 2 + t[:, 2] ** 2)
    r_err = rotation_angle_arccos(error[:, :3, :3])
    speed = seg_len / (0.1 * (last - first + 1.0))
    return SegmentErrors(first, last, seg_len, t_err / seg_len, r_err / seg_len, speed)


def ate(gt, est) -> float:
    """Return kitti-odom-eval's ATE: RMSE over frames of ``|t_gt - t_est|`` (no alignment)."""
    gt = as_poses(gt)
    est = as_poses(est)
    d = gt[:, :3, 3] - est[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def rpe(gt, est) -> Tuple[float, float]:
    """Return kitti-odom-eval's RPE ``(translation m, rotation deg)`` over consecutive frames.

    Both are **means** (not RMSE) over the pairs ``(i, i + 1)`` of the error
    ``inv(inv(G_i) G_i+1) @ (inv(P_i) P_i+1)``; the angle uses the devkit's arccos formula.
    """
    gt = as_poses(gt)
    est = as_poses(est)
    if gt.shape[0] < 2:
        return float('nan'), float('nan')
    gt_rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    est_rel = np.linalg.inv(est[:-1]) @ est[1:]
    error = np.linalg.inv(gt_rel) @ est_rel
    t = error[:, :3, 3]
    trans = np.sqrt(t[:, 0] ** 2 + t[:, 1] ** 2 + t[:, 2] ** 2)
    rot = rotation_angle_arccos(error[:, :3, :3])
    return float(np.mean(trans)), float(np.mean(rot)) * 180.0 / np.pi


def align(gt, est, alignment: str = 'none') -> Tuple[np.ndarray, np.ndarray, Dict[str, object]]:
    """Prepare a pair of trajectories the way kitti-odom-eval does before any metric.

    Both are re-expressed relative to their first pose, then ``est`` is aligned to ``gt`` as
    :data:`ALIGNMENTS` describes.

    Returns:
        ``(gt_rel, est_aligned, info)`` with ``info`` holding ``scale`` (the scale applied to
        the estimated translations, 1 for ``none``/``6dof``), ``rotation`` and ``translation``
        (the rigid part applied, identity unless ``7dof``/``6dof``).
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f'unknown alignment {alignment!r}: one of {sorted(ALIGNMENTS)}')
    gt = relative_to_first(gt)
    est = relative_to_first(est)
    if gt.shape[0] != est.shape[0]:
        raise ValueError(f'{gt.shape[0]} GT poses vs {est.shape[0]} estimated poses')
    rotation, translation, scale = np.eye(3), np.zeros(3), 1.0
    if alignment == 'scale':
        scale = scale_lstsq(est[:, :3, 3], gt[:, :3, 3])
    elif alignment in ('scale_7dof', '7dof', '6dof'):
        fit = umeyama(est[:, :3, 3], gt[:, :3, 3], with_scale=alignment != '6dof')
        scale = fit.scale
        if alignment != 'scale_7dof':
            rotation, translation = fit.rotation, fit.translation
    est = est.copy()
    est[:, :3, 3] *= scale
    if alignment in ('7dof', '6dof'):
        transform = np.eye(4)
        transform[:3, :3] = rotation
        transform[:3, 3] = translation
        est = transform @ est
    return gt, est, {'scale': scale, 'rotation': rotation, 'translation': translation}


@dataclass(frozen=True)
class KittiOdometryResult:
    """kitti-odom-eval's figures for one sequence.

    Attributes:
        t_err_percent: mean translational segment error (%); NaN when no segment fits
            (kitti-odom-eval would print 0 there).
        r_err_deg_per_100m: mean rotational segment error (deg/100 m); NaN likewise.
        ate_m: RMSE of the position error after the alignment (m).
        rpe_trans_m: mean consecutive-frame translation error (m).
        rpe_rot_deg: mean consecutive-frame rotation error (deg).
        alignment: the alignment option used.
        scale: scale applied to the estimate's translations.
        segments: the per-segment errors behind the first two figures.
    """

    t_err_percent: float
    r_err_deg_per_100m: float
    ate_m: float
    rpe_trans_m: float
    rpe_rot_deg: float
    alignment: str
    scale: float
    segments: SegmentErrors = field(repr=False)

    @property
    def num_segments(self) -> int:
        """Return the number of segments averaged."""
        return len(self.segments)

    def as_dict(self) -> Dict[str, float]:
        """Return the five headline figures plus alignment, scale and segment count."""
        return {'t_err_percent': self.t_err_percent,
                'r_err_deg_per_100m': self.r_err_deg_per_100m,
                'ate_m': self.ate_m, 'rpe_trans_m': self.rpe_trans_m,
                'rpe_rot_deg': self.rpe_rot_deg, 'alignment': self.alignment,
                'scale': self.scale, 'num_segments': self.num_segments}


def evaluate(gt, est, alignment: str = 'none', lengths: Optional[Sequence[float]] = None,
             step_size: int = STEP_SIZE) -> KittiOdometryResult:
    """Evaluate one sequence exactly as kitti-odom-eval's ``eval_odom.py`` does.

    Args:
        gt: ``(N, 4, 4)`` ground-truth poses.
        est: ``(N, 4, 4)`` estimated poses of the same frames.
        alignment: one of :data:`ALIGNMENTS` (``'none'``, ``'scale'``, ``'scale_7dof'``,
            ``'7dof'``, ``'6dof'``).
        lengths: segment lengths (m); default :data:`KITTI_LENGTHS`. Use e.g.
            :data:`SHORT_LENGTHS` for runs shorter than 100 m.
        step_size: segment start spacing in frames (devkit: 10).

    Returns:
        A :class:`KittiOdometryResult`.
    """
    gt_rel, est_aligned, info = align(gt, est, alignment)
    segments = segment_errors(gt_rel, est_aligned,
                              KITTI_LENGTHS if lengths is None else lengths, step_size)
    t_err, r_err = segments.mean()
    rpe_trans, rpe_rot = rpe(gt_rel, est_aligned)
    return KittiOdometryResult(t_err, r_err, ate(gt_rel, est_aligned), rpe_trans, rpe_rot,
                               alignment, float(info['scale']), segments)
