"""ScanNet two-view metrics: depth (Eigen metrics + scale-invariant log error) and relative pose.

Pose errors compare an estimated relative pose ``(R_est, t_est)`` of an image pair with the
ground truth ``(R_gt, t_gt)`` (same convention for both, e.g. ``T_cam1_cam0``):

* rotation error: the angle of ``R_est^T R_gt`` (deg);
* translation angle error: the angle between ``t_est`` and ``t_gt`` (deg); a monocular
  two-view translation is known only up to scale, so its direction is what is compared
  (``sign_invariant`` also forgives a flipped sign, as essential-matrix methods need);
* translation error after a per-pair scale fit: ``|s t_est - t_gt|`` with the least-squares
  ``s = (t_est . t_gt) / (t_est . t_est)`` (cm when the GT is in metres).
"""

from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np

from tcsfm_ros.evaluation.depth import compute_depth_errors, scale_and_clip
from tcsfm_ros.evaluation.trajectory import rotation_angle

#: ScanNet depth range used for evaluation (m).
MIN_DEPTH = 1e-3
MAX_DEPTH = 10.0
#: Depth metric names: the Eigen seven plus the scale-invariant log error.
DEPTH_METRIC_NAMES = ('abs_rel', 'sq_rel', 'rmse', 'rmse_log', 'a1', 'a2', 'a3', 'si_log')


def scale_invariant_log_error(gt, pred, lam: float = 1.0) -> float:
    """Return ``sqrt(mean(d^2) - lam * mean(d)^2)`` with ``d = log(pred) - log(gt)``.

    With ``lam = 1`` (default) this is Eigen et al.'s scale-invariant error in its RMSE form
    (DeMoN's "sc-inv"): the std of the log ratio, unchanged by any global scale of ``pred``.
    ``lam = 0.85`` with a factor 100 gives the KITTI depth benchmark's SILog.
    """
    gt = np.asarray(gt, dtype=np.float64).reshape(-1)
    pred = np.asarray(pred, dtype=np.float64).reshape(-1)
    if gt.shape != pred.shape or gt.size == 0:
        raise ValueError(f'need two non-empty arrays of one size: {gt.shape} vs {pred.shape}')
    d = np.log(pred) - np.log(gt)
    return float(np.sqrt(max(np.mean(d * d) - lam * np.mean(d) ** 2, 0.0)))


def evaluate_depth(gt_depth, pred_depth, min_depth: float = MIN_DEPTH,
                   max_depth: float = MAX_DEPTH, median_scaling: bool = True,
                   mask: Optional[np.ndarray] = None) -> Tuple[Dict[str, float], float]:
    """Evaluate one ScanNet depth map (no crop; GT 0 = invalid).

    Args:
        gt_depth: ``(H, W)`` GT depth (m).
        pred_depth: ``(H, W)`` predicted depth at the GT's resolution.
        min_depth: pixels need ``gt > min_depth``; lower clip of the prediction.
        max_depth: pixels need ``gt < max_depth``; upper clip of the prediction.
        median_scaling: scale the prediction by ``median(gt) / median(pred)`` first.
        mask: optional extra boolean mask of pixels to use.

    Returns:
        ``(metrics, ratio)`` with :data:`DEPTH_METRIC_NAMES` and the scale applied.
    """
    gt_depth = np.asarray(gt_depth, dtype=np.float64)
    pred_depth = np.asarray(pred_depth, dtype=np.float64)
    if gt_depth.shape != pred_depth.shape:
        raise ValueError(f'prediction {pred_depth.shape} must match GT {gt_depth.shape}')
    valid = (gt_depth > min_depth) & (gt_depth < max_depth) & np.isfinite(pred_depth)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    gt = gt_depth[valid]
    pred = pred_depth[valid]
    if gt.size == 0:
        raise ValueError('no valid GT pixels')
    pred, ratio = scale_and_clip(gt, pred, min_depth, max_depth, median_scaling)
    metrics = compute_depth_errors(gt, pred)
    metrics['si_log'] = scale_invariant_log_error(gt, pred)
    return metrics, ratio


def rotation_error_deg(r_est, r_gt) -> np.ndarray:
    """Return the angle (deg) of ``R_est^T R_gt`` for ``(..., 3, 3)`` rotations."""
    r_est = np.asarray(r_est, dtype=np.float64)
    r_gt = np.asarray(r_gt, dtype=np.float64)
    return np.degrees(rotation_angle(np.swapaxes(r_est, -1, -2) @ r_gt))


def translation_angle_error_deg(t_est, t_gt, sign_invariant: bool = False) -> np.ndarray:
    """Return the angle (deg) between ``(..., 3)`` translation directions.

    Computed as ``atan2(|a x b|, a . b)`` (accurate at all angles). A zero vector has no
    direction: its error is NaN. ``sign_invariant`` returns ``min(angle, 180 - angle)``.
    """
    a = np.asarray(t_est, dtype=np.float64)
    b = np.asarray(t_gt, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    angle = np.degrees(np.arctan2(cross, dot))
    zero = (np.linalg.norm(a, axis=-1) == 0) | (np.linalg.norm(b, axis=-1) == 0)
    angle = np.where(zero, np.nan, angle)
    if sign_invariant:
        angle = np.minimum(angle, 180.0 - angle)
    return angle


def fit_translation_scale(t_est, t_gt) -> np.ndarray:
    """Return the least-squares ``s = (t_est . t_gt) / (t_est . t_est)`` per pair.

    A zero ``t_est`` gets ``s = 0``.
    """
    a = np.asarray(t_est, dtype=np.float64)
    b = np.asarray(t_gt, dtype=np.float64)
    num = np.sum(a * b, axis=-1)
    den = np.sum(a * a, axis=-1)
    return np.divide(num, den, out=np.zeros_like(num, dtype=np.float64), where=den > 0)


def translation_error_cm(t_est, t_gt, fit_scale: bool = True) -> np.ndarray:
    """Return ``|s t_est - t_gt| * 100`` (cm for metres) with ``s`` the per-pair LSQ scale.

    ``fit_scale=False`` uses ``s = 1`` (for metric-scale estimates).
    """
    a = np.asarray(t_est, dtype=np.float64)
    b = np.asarray(t_gt, dtype=np.float64)
    s = fit_translation_scale(a, b) if fit_scale else np.ones(a.shape[:-1])
    return 100.0 * np.linalg.norm(np.asarray(s)[..., None] * a - b, axis=-1)


@dataclass(frozen=True)
class TwoViewPoseResult:
    """Per-pair two-view pose errors and their summary.

    Attributes:
        rot_deg: rotation errors (deg), one per pair.
        trans_angle_deg: translation direction errors (deg).
        trans_cm: translation errors after the per-pair scale fit (cm).
        scale: the fitted per-pair scales.
    """

    rot_deg: np.ndarray = field(repr=False)
    trans_angle_deg: np.ndarray = field(repr=False)
    trans_cm: np.ndarray = field(repr=False)
    scale: np.ndarray = field(repr=False)

    def summary(self) -> Dict[str, float]:
        """Return mean and median of each error (NaN entries ignored)."""
        out = {}
        for name in ('rot_deg', 'trans_angle_deg', 'trans_cm'):
            values = getattr(self, name)
            out[name + '_mean'] = float(np.nanmean(values))
            out[name + '_median'] = float(np.nanmedian(values))
        return out


def evaluate_two_view_poses(r_est, t_est, r_gt, t_gt,
                            sign_invariant: bool = False) -> TwoViewPoseResult:
    """Evaluate ``(N, 3, 3)`` / ``(N, 3)`` estimated relative poses against the GT ones."""
    r_est = np.asarray(r_est, dtype=np.float64).reshape(-1, 3, 3)
    r_gt = np.asarray(r_gt, dtype=np.float64).reshape(-1, 3, 3)
    t_est = np.asarray(t_est, dtype=np.float64).reshape(-1, 3)
    t_gt = np.asarray(t_gt, dtype=np.float64).reshape(-1, 3)
    n = r_est.shape[0]
    if not (r_gt.shape[0] == t_est.shape[0] == t_gt.shape[0] == n):
        raise ValueError('need the same number of estimated and GT rotations and translations')
    return TwoViewPoseResult(rotation_error_deg(r_est, r_gt),
                             translation_angle_error_deg(t_est, t_gt, sign_invariant),
                             translation_error_cm(t_est, t_gt), fit_translation_scale(t_est, t_gt))
