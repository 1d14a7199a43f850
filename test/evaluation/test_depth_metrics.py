"""Eigen-split depth metrics: known answers, the Garg crop, flip post-processing, KITTI LiDAR."""

import math
from pathlib import Path
import sys

import cv2
import numpy as np
import pytest

from tcsfm_ros.evaluation import depth

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from reference import shared_dir  # noqa: E402,I100


def test_compute_depth_errors_known_answer():
    gt = np.array([1.0, 2.0, 4.0, 2.0, 1.0])
    pred = np.array([2.0, 2.0, 2.0, 2.6, 1.8])
    # Per pixel: |gt - pred| = 1, 0, 2, 0.6, 0.8; max(gt/pred, pred/gt) = 2, 1, 2, 1.3, 1.8.
    errors = depth.compute_depth_errors(gt, pred)
    assert errors['abs_rel'] == pytest.approx((1 / 1 + 0 + 2 / 4 + 0.6 / 2 + 0.8 / 1) / 5)
    assert errors['sq_rel'] == pytest.approx((1 / 1 + 0 + 4 / 4 + 0.36 / 2 + 0.64 / 1) / 5)
    assert errors['rmse'] == pytest.approx(math.sqrt((1 + 0 + 4 + 0.36 + 0.64) / 5))
    logs = [math.log(2), 0, math.log(2), math.log(1.3), math.log(1.8)]
    assert errors['rmse_log'] == pytest.approx(math.sqrt(sum(v * v for v in logs) / 5))
    assert errors['a1'] == pytest.approx(1 / 5)  # only 1 < 1.25
    assert errors['a2'] == pytest.approx(2 / 5)  # 1, 1.3 < 1.5625
    assert errors['a3'] == pytest.approx(3 / 5)  # 1, 1.3, 1.8 < 1.953125
    assert tuple(errors) == depth.METRIC_NAMES


def test_garg_crop_on_kitti_size():
    mask = depth.garg_crop_mask(375, 1242)
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    # monodepth2's crop for 375 x 1242: [153, 371) x [44, 1197).
    assert (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1) == (153, 371, 44, 1197)
    assert mask.sum() == (371 - 153) * (1197 - 44)


def test_evaluate_depth_mask_cap_scaling_and_clip():
    gt = np.zeros((4, 5))
    gt[0, 0], gt[1, 1], gt[2, 2], gt[3, 3] = 2.0, 4.0, 90.0, 6.0  # 90 m is beyond the cap
    pred = np.full((4, 5), 0.5)
    pred[1, 1] = 1.0
    pred[3, 3] = 1.5
    metrics, ratio = depth.evaluate_depth(gt, pred, crop=None)
    # Valid: 2, 4, 6 with predictions 0.5, 1, 1.5 -> ratio median(gt) / median(pred) = 4.
    assert ratio == pytest.approx(4.0)
    assert metrics['abs_rel'] == pytest.approx(0.0)
    unscaled, one = depth.evaluate_depth(gt, pred, crop=None, median_scaling=False)
    assert one == 1.0
    assert unscaled['abs_rel'] == pytest.approx(0.75)
    # The prediction is clipped to the cap after scaling.
    big = np.where(gt > 0, 1000.0, 1.0)
    capped, _ = depth.evaluate_depth(gt, big, crop=None, median_scaling=False)
    assert capped['abs_rel'] == pytest.approx(np.mean([78 / 2, 76 / 4, 74 / 6]))
    with pytest.raises(ValueError, match='resize'):
        depth.evaluate_depth(gt, pred[:, :4])
    with pytest.raises(ValueError, match='no valid'):
        depth.evaluate_depth(np.zeros((4, 5)), pred)


def test_post_process_disparity():
    h, w = 6, 40
    disp = np.full((h, w), 2.0)
    flipped_pred = np.full((h, w), 4.0)
    out = depth.post_process_disparity(disp, flipped_pred)
    ramp = np.linspace(0, 1, w)
    left = 1 - np.clip(20 * (ramp - 0.05), 0, 1)
    right = left[::-1]
    expected = right * 2 + left * 4 + (1 - left - right) * 3
    np.testing.assert_allclose(out, np.broadcast_to(expected, (h, w)))
    assert out[0, 0] == 4.0 and out[0, -1] == 2.0 and out[0, w // 2] == 3.0
    # A flip-equivariant network (prediction of the flip = flip of the prediction) is unchanged.
    rng = np.random.default_rng(0)
    batch = rng.uniform(0.01, 0.3, size=(3, h, w))
    np.testing.assert_allclose(depth.post_process_disparity(batch, batch[..., ::-1]), batch)
    with pytest.raises(ValueError):
        depth.post_process_disparity(batch, batch[0])


@pytest.fixture(scope='module')
def lidar_depths():
    folder = shared_dir() / 'data' / 'kitti_raw_depth' / 'proj_depth' / 'groundtruth' / 'image_02'
    paths = sorted(folder.glob('*.png'))
    assert len(paths) == 30
    maps = []
    for path in paths:
        png = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == (375, 1242)
        maps.append(png.astype(np.float64) / 256.0)
    return maps


def test_kitti_lidar_constant_prediction_floor(lidar_depths):
    pairs = [(gt, np.ones_like(gt)) for gt in lidar_depths]
    # The data README's sanity floor: 80 m cap, no crop, per-frame median scaling.
    result = depth.evaluate_depth_dataset(pairs, crop=None)
    assert round(result.metrics['abs_rel'], 3) == 0.403
    assert result.per_image['abs_rel'].shape == (30,)
    # A constant 1 scaled by median(gt): the ratios are the frames' median depths.
    expected = [np.median(gt[(gt > 1e-3) & (gt < 80)]) for gt in lidar_depths]
    np.testing.assert_allclose(result.ratios, expected)
    stats = result.scale_stats()
    assert stats['median'] == pytest.approx(np.median(expected))
    assert stats['std'] == pytest.approx(np.std(np.array(expected) / np.median(expected)))
    # With the Garg crop (this implementation's figure, kept as a regression value).
    cropped = depth.evaluate_depth_dataset(pairs, crop='garg')
    assert cropped.metrics['abs_rel'] == pytest.approx(0.3648, abs=1e-4)


def test_kitti_lidar_perfect_prediction(lidar_depths):
    for crop in (None, 'garg'):
        for median_scaling, factor in ((True, 0.02), (False, 1.0)):
            pairs = [(gt, factor * np.where(gt > 0, gt, 1.0)) for gt in lidar_depths]
            result = depth.evaluate_depth_dataset(pairs, crop=crop,
                                                  median_scaling=median_scaling)
            for name in ('abs_rel', 'sq_rel', 'rmse', 'rmse_log'):
                assert result.metrics[name] == pytest.approx(0.0, abs=1e-12), name
            for name in ('a1', 'a2', 'a3'):
                assert result.metrics[name] == 1.0
            np.testing.assert_allclose(result.ratios, 1 / factor)


def test_depth_error_by_row_band_known_answer():
    # 4 rows: GT 10 m everywhere; the prediction 20 m in the top half, exact below, and row 1
    # has no GT. Without scaling: Abs Rel 1 and log 2 up top, 0 below.
    gt = np.full((4, 3), 10.0)
    gt[1] = 0.0
    pred = np.full((4, 3), 10.0)
    pred[:2] = 20.0
    bands = depth.depth_error_by_row_band([(gt, pred)], bands=2, median_scaling=False)
    assert bands.pixels.tolist() == [3, 6]
    assert bands.abs_rel == pytest.approx([1.0, 0.0])
    assert bands.mean_log_ratio == pytest.approx([math.log(2.0), 0.0])
    assert bands.row_edges.tolist() == [0.0, 0.5, 1.0]
    # Median scaling as evaluate_depth does it: the median of the prediction over the 9 valid
    # pixels is 10 m, so nothing changes; with a 4-band split row 1 is empty (NaN, None).
    bands = depth.depth_error_by_row_band([(gt, pred)], bands=4)
    assert bands.pixels.tolist() == [3, 0, 3, 3]
    assert math.isnan(bands.abs_rel[1]) and bands.as_dict()['abs_rel'][1] is None
    assert bands.abs_rel[[0, 2, 3]] == pytest.approx([1.0, 0.0, 0.0])
    # A prediction 3x too far everywhere is only wrong in scale: median scaling removes it.
    bands = depth.depth_error_by_row_band([(gt, 3.0 * gt + (gt == 0))], bands=2)
    assert bands.abs_rel == pytest.approx([0.0, 0.0], abs=1e-12)
    # Pixels of every image count once: a second image with the error in the bottom half.
    flipped = pred[::-1].copy()
    gt_full = np.full((4, 3), 10.0)
    bands = depth.depth_error_by_row_band([(gt, pred), (gt_full, flipped)], bands=2,
                                          median_scaling=False)
    assert bands.pixels.tolist() == [3 + 6, 6 + 6]
    assert bands.abs_rel == pytest.approx([3 / 9, 6 / 12])


def test_depth_error_by_row_band_refuses_bad_input():
    gt = np.full((4, 3), 10.0)
    with pytest.raises(ValueError, match='bands must be an integer >= 1'):
        depth.depth_error_by_row_band([(gt, gt)], bands=0)
    with pytest.raises(ValueError, match='must match GT'):
        depth.depth_error_by_row_band([(gt, gt[:2])])
    with pytest.raises(ValueError, match='no valid GT pixels'):
        depth.depth_error_by_row_band([(np.zeros((4, 3)), gt)])
    with pytest.raises(ValueError, match='no images'):
        depth.depth_error_by_row_band([])
