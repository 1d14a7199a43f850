"""Eigen-split monocular depth metrics (as monodepth / monodepth2 compute them).

Per image: valid pixels are those with ``min_depth < gt < max_depth`` (1e-3 and 80 m) inside
the Garg crop; the prediction is median-scaled (``median(gt) / median(pred)`` over those
pixels) when it is only known up to scale, clipped to ``[min_depth, max_depth]``, and then

* Abs Rel ``mean(|gt - pred| / gt)``, Sq Rel ``mean((gt - pred)^2 / gt)``,
* RMSE ``sqrt(mean((gt - pred)^2))``, RMSE log ``sqrt(mean((log gt - log pred)^2))``,
* ``delta < 1.25^k`` (k = 1, 2, 3): fraction with ``max(gt / pred, pred / gt) < 1.25^k``.

Dataset figures are the means of the per-image figures.
"""

from dataclasses import dataclass, field
from typing import Dict, Iterable, Optional, Tuple

import numpy as np
import torch

from tcsfm_ros.core.networks.depth import flip_post_process

#: Names of the metrics, in the order monodepth2 prints them.
METRIC_NAMES = ('abs_rel', 'sq_rel', 'rmse', 'rmse_log', 'a1', 'a2', 'a3')
#: Garg et al. crop as fractions of the image: (top, bottom, left, right).
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
#: Default depth cap for KITTI (m).
MIN_DEPTH = 1e-3
MAX_DEPTH = 80.0


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """Return the boolean Garg crop mask for an image of ``height`` x ``width``.

    Rows ``int(0.40810811 h) .. int(0.99189189 h)`` and columns
    ``int(0.03594771 w) .. int(0.96405229 w)`` (end-exclusive), as monodepth2 truncates them.
    """
    top, bottom, left, right = (np.array(GARG_CROP) * [height, height, width, width]).astype(
        np.int32)
    mask = np.zeros((height, width), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def compute_depth_errors(gt, pred) -> Dict[str, float]:
    """Compute the seven Eigen metrics between matching 1-D arrays of positive depths."""
    gt = np.asarray(gt, dtype=np.float64).reshape(-1)
    pred = np.asarray(pred, dtype=np.float64).reshape(-1)
    if gt.shape != pred.shape:
        raise ValueError(f'gt and pred differ in size: {gt.shape} vs {pred.shape}')
    if gt.size == 0:
        raise ValueError('no valid pixels to evaluate')
    if np.any(gt <= 0) or np.any(pred <= 0):
        raise ValueError('depths must be positive')
    thresh = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    log_diff = np.log(gt) - np.log(pred)
    return {
        'abs_rel': float(np.mean(np.abs(diff) / gt)),
        'sq_rel': float(np.mean(diff ** 2 / gt)),
        'rmse': float(np.sqrt(np.mean(diff ** 2))),
        'rmse_log': float(np.sqrt(np.mean(log_diff ** 2))),
        'a1': float(np.mean(thresh < 1.25)),
        'a2': float(np.mean(thresh < 1.25 ** 2)),
        'a3': float(np.mean(thresh < 1.25 ** 3)),
    }


def valid_mask(gt_depth, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH,
               crop: Optional[str] = 'garg') -> np.ndarray:
    """Return the evaluation mask of a ``(H, W)`` GT depth map (0 = no measurement).

    Args:
        gt_depth: GT depth in metres.
        min_depth: pixels need ``gt > min_depth``.
        max_depth: pixels need ``gt < max_depth``.
        crop: ``'garg'`` (the Eigen-split crop) or ``None``.
    """
    gt_depth = np.asarray(gt_depth)
    if gt_depth.ndim != 2:
        raise ValueError(f'GT depth must be (H, W), got {gt_depth.shape}')
    mask = (gt_depth > min_depth) & (gt_depth < max_depth)
    if crop == 'garg':
        mask &= garg_crop_mask(*gt_depth.shape)
    elif crop is not None:
        raise ValueError(f"unknown crop {crop!r}: 'garg' or None")
    return mask


def evaluate_depth(gt_depth, pred_depth, min_depth: float = MIN_DEPTH,
                   max_depth: float = MAX_DEPTH, crop: Optional[str] = 'garg',
                   median_scaling: bool = True) -> Tuple[Dict[str, float], float]:
    """Evaluate one predicted depth map against its GT depth map.

    Args:
        gt_depth: ``(H, W)`` GT depth in metres, 0 (or anything outside the range) = invalid.
        pred_depth: ``(H, W)`` predicted depth, already resized to the GT's size.
        min_depth: lower GT bound and lower clip of the prediction.
        max_depth: upper GT bound and upper clip of the prediction.
        crop: ``'garg'`` or ``None``.
        median_scaling: multiply the prediction by ``median(gt) / median(pred)`` over the valid
            pixels first (monocular methods); the ratio is returned.

    Returns:
        ``(metrics, ratio)``: the :data:`METRIC_NAMES` metrics and the scale applied (1 when
        ``median_scaling`` is off).
    """
    _, gt, pred, ratio = scored_pixels(gt_depth, pred_depth, min_depth, max_depth, crop,
                                       median_scaling)
    return compute_depth_errors(gt, pred), ratio


def scored_pixels(gt_depth, pred_depth, min_depth: float = MIN_DEPTH,
                  max_depth: float = MAX_DEPTH, crop: Optional[str] = 'garg',
                  median_scaling: bool = True):
    """Return ``(mask, gt, pred, ratio)``: the pixels :func:`evaluate_depth` scores.

    ``mask`` is the ``(H, W)`` valid mask, ``gt`` and ``pred`` the valid pixels (1-D, m; the
    prediction median-scaled if asked and clipped) and ``ratio`` the scale applied.
    """
    gt_depth = np.asarray(gt_depth, dtype=np.float64)
    pred_depth = np.asarray(pred_depth, dtype=np.float64)
    if gt_depth.shape != pred_depth.shape:
        raise ValueError(f'prediction {pred_depth.shape} must match GT {gt_depth.shape}; '
                         'resize it first')
    mask = valid_mask(gt_depth, min_depth, max_depth, crop)
    gt = gt_depth[mask]
    if gt.size == 0:
        raise ValueError('no valid GT pixels in this image')
    pred, ratio = scale_and_clip(gt, pred_depth[mask], min_depth, max_depth, median_scaling)
    return mask, gt, pred, ratio


def scale_and_clip(gt: np.ndarray, pred: np.ndarray, min_depth: float, max_depth: float,
                   median_scaling: bool):
    """Return ``(prediction, ratio)``: median-scaled to ``gt`` if asked, clipped to the range.

    ``gt`` and ``pred`` are the valid pixels (1-D, metres); ``ratio`` is 1 without scaling.
    """
    ratio = 1.0
    if median_scaling:
        med_pred = float(np.median(pred))
        if not med_pred > 0:
            raise ValueError('median of the prediction over valid pixels is not positive')
        ratio = float(np.median(gt)) / med_pred
        pred = pred * ratio
    return np.clip(pred, min_depth, max_depth), ratio


@dataclass(frozen=True)
class DepthEvalResult:
    """Dataset-level depth metrics.

    Attributes:
        metrics: mean over images of each of :data:`METRIC_NAMES`.
        per_image: ``{name: (num_images,) array}``.
        ratios: the per-image median-scaling ratios (all 1 without scaling).
    """

    metrics: Dict[str, float]
    per_image: Dict[str, np.ndarray] = field(repr=False)
    ratios: np.ndarray = field(repr=False)

    def scale_stats(self) -> Dict[str, float]:
        """Return monodepth2's ratio summary: median and std of ``ratios / median``."""
        med = float(np.median(self.ratios))
        return {'median': med, 'std': float(np.std(self.ratios / med)),
                'mean': float(np.mean(self.ratios)), 'min': float(np.min(self.ratios)),
                'max': float(np.max(self.ratios))}


def evaluate_depth_dataset(pairs: Iterable[Tuple[np.ndarray, np.ndarray]],
                           **kwargs) -> DepthEvalResult:
    """Evaluate ``(gt_depth, pred_depth)`` pairs and average the per-image metrics.

    Keyword arguments go to :func:`evaluate_depth`.
    """
    rows = []
    ratios = []
    for gt_depth, pred_depth in pairs:
        metrics, ratio = evaluate_depth(gt_depth, pred_depth, **kwargs)
        rows.append([metrics[name] for name in METRIC_NAMES])
        ratios.append(ratio)
    if not rows:
        raise ValueError('no images to evaluate')
    table = np.asarray(rows)
    per_image = {name: table[:, k] for k, name in enumerate(METRIC_NAMES)}
    return DepthEvalResult({name: float(np.mean(v)) for name, v in per_image.items()},
                           per_image, np.asarray(ratios))


@dataclass(frozen=True)
class RowBandErrors:
    """Where in the image the depth error is: pooled over the valid pixels of each row band.

    Band ``k`` of ``n`` covers the image rows ``[k H / n, (k + 1) H / n)`` (top to bottom).
    Every image is scaled exactly as :func:`evaluate_depth` scales it (the whole image's median
    ratio), then every valid pixel of every image in a band counts once.

    Attributes:
        row_edges: ``[n + 1]`` band edges as fractions of the image height.
        pixels: ``[n]`` valid pixels per band (all images).
        abs_rel: ``[n]`` mean ``|gt - pred| / gt`` of the band's pixels (NaN where none).
        mean_log_ratio: ``[n]`` mean ``log(pred / gt)``: > 0 where the prediction is too far,
            < 0 too near (NaN where none).
    """

    row_edges: np.ndarray
    pixels: np.ndarray
    abs_rel: np.ndarray
    mean_log_ratio: np.ndarray

    def as_dict(self) -> Dict[str, list]:
        """Return the figures as plain lists (NaN as None)."""
        def plain(values):
            return [None if not np.isfinite(v) else float(v) for v in values]
        return {'row_edges': [float(v) for v in self.row_edges],
                'pixels': [int(v) for v in self.pixels], 'abs_rel': plain(self.abs_rel),
                'mean_log_ratio': plain(self.mean_log_ratio)}


def depth_error_by_row_band(pairs: Iterable[Tuple[np.ndarray, np.ndarray]], bands: int = 6,
                            min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH,
                            crop: Optional[str] = None,
                            median_scaling: bool = True) -> RowBandErrors:
    """Split the depth error of ``(gt_depth, pred_depth)`` pairs into horizontal row bands.

    Args:
        pairs: ``(H, W)`` GT depth (m, 0 = none) and prediction (m) at the GT's size; images
            may differ in size (bands are fractions of each image's height).
        bands: number of bands, >= 1.
        min_depth, max_depth, crop, median_scaling: as for :func:`evaluate_depth`.

    Returns:
        :class:`RowBandErrors`.
    """
    if not (isinstance(bands, int) and bands >= 1):
        raise ValueError(f'bands must be an integer >= 1, got {bands!r}')
    pixels = np.zeros(bands, dtype=np.int64)
    abs_rel_sum = np.zeros(bands)
    log_sum = np.zeros(bands)
    images = 0
    for gt_depth, pred_depth in pairs:
        mask, gt, pred, _ = scored_pixels(gt_depth, pred_depth, min_depth, max_depth, crop,
                                          median_scaling)
        rows = np.nonzero(mask)[0]
        band = np.minimum(rows * bands // mask.shape[0], bands - 1)
        pixels += np.bincount(band, minlength=bands)
        abs_rel_sum += np.bincount(band, np.abs(gt - pred) / gt, minlength=bands)
        log_sum += np.bincount(band, np.log(pred / gt), minlength=bands)
        images += 1
    if images == 0:
        raise ValueError('no images to evaluate')
    with np.errstate(invalid='ignore', divide='ignore'):
        return RowBandErrors(np.linspace(0.0, 1.0, bands + 1), pixels,
                             np.where(pixels > 0, abs_rel_sum / pixels, np.nan),
                             np.where(pixels > 0, log_sum / pixels, np.nan))


def post_process_disparity(disp, disp_of_flipped) -> np.ndarray:
    """Blend a disparity with the prediction for the mirrored image (monodepth's flip trick).

    The numpy form of :func:`tcsfm_ros.core.networks.depth.flip_post_process` (which the
    tracker runs with ``input.flip_post_process``): ``disp_of_flipped`` is the network's
    output for the horizontally flipped input, still in the flipped frame, and is flipped back;
    the flipped-back prediction is taken near the left border (first 5 % of columns, ramping
    over the next 5 %), the original near the right border, their average elsewhere.

    Args:
        disp: ``(H, W)`` or ``(B, H, W)`` disparity of the original image.
        disp_of_flipped: disparity predicted for the flipped image, same shape.

    Returns:
        The blended disparity, same shape, float64.
    """
    disp = np.asarray(disp, dtype=np.float64)
    other = np.asarray(disp_of_flipped, dtype=np.float64)
    if disp.shape != other.shape or disp.ndim not in (2, 3):
        raise ValueError(f'need two (H, W) or (B, H, W) arrays of one shape: '
                         f'{disp.shape} vs {other.shape}')
    return flip_post_process(torch.from_numpy(np.ascontiguousarray(disp)),
                             torch.from_numpy(np.ascontiguousarray(other))).numpy()
