"""Tests for tcsfm_ros.core.losses."""

import math

import numpy as np
import pytest
import torch

from tcsfm_ros.core import losses

C1 = 0.01 ** 2
C2 = 0.03 ** 2


def _rand(*shape, seed=0, dtype=torch.float64, low=0.0, high=1.0):
    """Return a deterministic uniform random tensor."""
    gen = torch.Generator().manual_seed(seed)
    return low + (high - low) * torch.rand(*shape, generator=gen, dtype=dtype)


def _reflect(i, n):
    """Return the reflect-padded (edge not repeated) index of i in range(n)."""
    if i < 0:
        return -i
    if i >= n:
        return 2 * (n - 1) - i
    return i


def _ssim_dissimilarity_numpy(x, y):
    """Compute clamp((1 - SSIM) / 2, 0, 1) for [H,W] arrays with explicit loops."""
    h, w = x.shape
    out = np.zeros((h, w))
    for r in range(h):
        for c in range(w):
            xs, ys = [], []
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = _reflect(r + dr, h), _reflect(c + dc, w)
                    xs.append(x[rr, cc])
                    ys.append(y[rr, cc])
            xs, ys = np.array(xs), np.array(ys)
            mx, my = xs.mean(), ys.mean()
            sx = (xs ** 2).mean() - mx ** 2
            sy = (ys ** 2).mean() - my ** 2
            sxy = (xs * ys).mean() - mx * my
            ssim = ((2 * mx * my + C1) * (2 * sxy + C2)) / \
                ((mx ** 2 + my ** 2 + C1) * (sx + sy + C2))
            out[r, c] = min(max((1 - ssim) / 2, 0.0), 1.0)
    return out


# SSIM dissimilarity and photometric error.

@pytest.mark.parametrize('dtype', [torch.float32, torch.float64])
def test_identical_images_give_zero(dtype):
    img = _rand(2, 3, 7, 9, dtype=dtype)
    ssim = losses.ssim_dissimilarity(img, img)
    photo = losses.photometric_error(img, img)
    assert ssim.shape == (2, 3, 7, 9) and ssim.dtype == dtype
    assert photo.shape == (2, 1, 7, 9) and photo.dtype == dtype
    assert torch.allclose(ssim, torch.zeros_like(ssim), atol=1e-6)
    assert torch.allclose(photo, torch.zeros_like(photo), atol=1e-6)


def test_ssim_constant_images_exact():
    a, b = 0.3, 0.7
    x = torch.full((1, 1, 4, 5), a, dtype=torch.float64)
    y = torch.full((1, 1, 4, 5), b, dtype=torch.float64)
    ssim = (2 * a * b + C1) / (a ** 2 + b ** 2 + C1)
    expected = (1 - ssim) / 2
    out = losses.ssim_dissimilarity(x, y)
    assert torch.allclose(out, torch.full_like(out, expected), rtol=0, atol=1e-12)
    assert expected > 0.05  # the check is not vacuous


def test_photometric_constant_offset():
    a, b = 0.2, 0.5
    x = torch.full((1, 3, 4, 4), a, dtype=torch.float64)
    y = torch.full((1, 3, 4, 4), b, dtype=torch.float64)
    ssim = (2 * a * b + C1) / (a ** 2 + b ** 2 + C1)
    expected = 0.15 * abs(a - b) + 0.85 * (1 - ssim) / 2
    out = losses.photometric_error(x, y)
    assert torch.allclose(out, torch.full_like(out, expected), rtol=0, atol=1e-12)
    # Weights are honoured: L1 only.
    l1_only = losses.photometric_error(x, y, l1_weight=1.0, ssim_weight=0.0)
    assert torch.allclose(l1_only, torch.full_like(out, 0.3), rtol=0, atol=1e-12)


def test_ssim_matches_brute_force_reflect_padding():
    x = _rand(2, 3, 5, 6, seed=1)
    y = _rand(2, 3, 5, 6, seed=2)
    out = losses.ssim_dissimilarity(x, y).numpy()
    for b in range(2):
        for c in range(3):
            ref = _ssim_dissimilarity_numpy(x[b, c].numpy(), y[b, c].numpy())
            np.testing.assert_allclose(out[b, c], ref, rtol=0, atol=1e-12)


def test_ssim_symmetric_and_in_range():
    x = _rand(1, 3, 6, 6, seed=3, low=-1.0, high=2.0)
    y = _rand(1, 3, 6, 6, seed=4, low=-1.0, high=2.0)
    a = losses.ssim_dissimilarity(x, y)
    assert torch.equal(a, losses.ssim_dissimilarity(y, x))
    assert a.min() >= 0 and a.max() <= 1


def test_ssim_clamps_rounding_below_zero():
    # Nearly identical float32 images: the unclamped (1 - SSIM) / 2 rounds below 0 at some
    # pixels; the clamp must return exactly 0 there and leave the other pixels unchanged.
    gen = torch.Generator().manual_seed(1)
    x = torch.rand(1, 1, 8, 8, generator=gen)
    y = x + 1e-7 * torch.randn(1, 1, 8, 8, generator=gen)
    unclamped = torch.from_numpy(
        _ssim_dissimilarity_numpy(x[0, 0].double().numpy(), y[0, 0].double().numpy()))
    pool = torch.nn.functional.avg_pool2d
    pad = torch.nn.functional.pad

    def mean(t):
        return pool(pad(t, (1, 1, 1, 1), mode='reflect'), 3, 1)

    mx, my = mean(x), mean(y)
    sx, sy = mean(x ** 2) - mx ** 2, mean(y ** 2) - my ** 2
    ssim = (2 * mx * my + C1) * (2 * (mean(x * y) - mx * my) + C2) / \
        ((mx ** 2 + my ** 2 + C1) * (sx + sy + C2))
    raw = (1 - ssim) / 2
    assert (raw < 0).any()  # the unclamped float32 formula really goes negative here
    out = losses.ssim_dissimilarity(x, y)
    assert out.min() == 0.0  # never negative
    assert torch.allclose(out, torch.clamp(raw, 0, 1), rtol=0, atol=1e-6)
    assert torch.allclose(out[0, 0].double(), unclamped, atol=1e-5)


def test_ssim_anticorrelated_near_one_and_bounded():
    x = torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 1.0]],
                     dtype=torch.float64).reshape(1, 1, 3, 3)
    out = losses.ssim_dissimilarity(x, 1 - x)
    assert out.min() > 0.95 and out.max() <= 1.0


def test_photometric_l1_term_clamped():
    x = torch.zeros(1, 3, 4, 4, dtype=torch.float64)
    y = torch.full((1, 3, 4, 4), 3.0, dtype=torch.float64)  # |diff| = 3 > 1
    out = losses.photometric_error(x, y, l1_weight=1.0, ssim_weight=0.0)
    assert torch.allclose(out, torch.ones_like(out))
    # l1_error is not clamped.
    expected = torch.full((1, 1, 4, 4), 3.0, dtype=torch.float64)
    assert torch.allclose(losses.l1_error(x, y), expected)


def test_photometric_is_channel_mean():
    x = _rand(1, 3, 5, 6, seed=5)
    y = _rand(1, 3, 5, 6, seed=6)
    per_channel = 0.15 * torch.clamp((x - y).abs(), 0, 1) + \
        0.85 * torch.from_numpy(np.stack(
            [_ssim_dissimilarity_numpy(x[0, c].numpy(), y[0, c].numpy()) for c in range(3)]))
    expected = per_channel.mean(dim=1, keepdim=True)
    assert torch.allclose(losses.photometric_error(x, y), expected, rtol=0, atol=1e-12)


def test_l1_error_known():
    x = torch.zeros(1, 3, 2, 2, dtype=torch.float64)
    y = torch.zeros(1, 3, 2, 2, dtype=torch.float64)
    y[:, 0] = 0.3
    y[:, 1] = -0.6
    out = losses.l1_error(x, y)
    assert out.shape == (1, 1, 2, 2)
    assert torch.allclose(out, torch.full_like(out, 0.3))


def test_photometric_gradcheck():
    # Values well inside [0, 1] and small differences keep away from both clamps.
    x = _rand(1, 3, 4, 5, seed=7, low=0.3, high=0.7)
    y = (x + _rand(1, 3, 4, 5, seed=8, low=0.05, high=0.2)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r: losses.photometric_error(x, r), (y,))


@pytest.mark.parametrize('fn', [losses.photometric_error, losses.ssim_dissimilarity,
                                losses.l1_error])
def test_batch_independence_images(fn):
    x = _rand(3, 3, 5, 7, seed=9)
    y = _rand(3, 3, 5, 7, seed=10)
    batched = fn(x, y)
    singles = torch.cat([fn(x[i:i + 1], y[i:i + 1]) for i in range(3)])
    assert torch.allclose(batched, singles, rtol=0, atol=1e-14)


def test_float32_matches_float64():
    x = _rand(2, 3, 6, 8, seed=11)
    y = _rand(2, 3, 6, 8, seed=12)
    e64 = losses.photometric_error(x, y)
    e32 = losses.photometric_error(x.float(), y.float())
    assert e32.dtype == torch.float32
    assert torch.allclose(e32.double(), e64, atol=1e-5)


def test_shape_mismatch_raises():
    with pytest.raises(ValueError):
        losses.photometric_error(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 5))


# masked_mean.

def test_masked_mean_value():
    values = torch.arange(8, dtype=torch.float64).reshape(2, 1, 2, 2)
    mask = torch.tensor([1, 0, 1, 0, 0, 0, 0, 1], dtype=torch.float64).reshape(2, 1, 2, 2)
    out = losses.masked_mean(values, mask)
    assert out.dim() == 0
    assert out.item() == pytest.approx((0 + 2 + 7) / 3)
    assert losses.masked_mean(values, mask.bool()).item() == pytest.approx(3.0)


def test_masked_mean_min_pixels_threshold():
    values = torch.full((1, 1, 4, 4), 2.0, dtype=torch.float64)
    mask = torch.zeros(1, 1, 4, 4, dtype=torch.float64)
    mask.view(-1)[:5] = 1  # 5 pixels survive
    assert losses.masked_mean(values, mask, min_pixels=4).item() == 2.0   # 5 > 4
    assert losses.masked_mean(values, mask, min_pixels=5).item() == 0.0   # 5 <= 5: zero
    assert losses.masked_mean(values, mask, min_pixels=6).item() == 0.0   # 5 <= 6


def test_masked_mean_authors_rule_exact_10000():
    values = torch.ones(1, 1, 100, 101)
    mask = torch.zeros(1, 1, 100, 101)
    mask.view(-1)[:10000] = 1
    assert losses.masked_mean(values, mask, min_pixels=10000).item() == 0.0
    mask.view(-1)[10000] = 1
    assert losses.masked_mean(values, mask, min_pixels=10000).item() == 1.0


def test_masked_mean_empty_mask_is_zero_and_keeps_graph():
    values = _rand(2, 1, 3, 3, seed=13).requires_grad_(True)
    mask = torch.zeros(2, 1, 3, 3, dtype=torch.bool)
    out = losses.masked_mean(values, mask)
    assert out.item() == 0.0 and not torch.isnan(out)
    assert out.requires_grad
    out.backward()
    assert torch.equal(values.grad, torch.zeros_like(values))


def test_masked_mean_gradient():
    values = _rand(1, 1, 2, 3, seed=14).requires_grad_(True)
    mask = torch.tensor([[1, 0, 1], [1, 0, 0]], dtype=torch.float64).reshape(1, 1, 2, 3)
    losses.masked_mean(values, mask).backward()
    assert torch.allclose(values.grad, mask / 3)


# Automask and minimum reprojection.

def test_identity_automask_strict():
    rep = torch.tensor([0.1, 0.5, 0.3, 0.2]).reshape(1, 1, 2, 2)
    idt = torch.tensor([0.2, 0.4, 0.3, 0.9]).reshape(1, 1, 2, 2)
    mask = losses.identity_automask(rep, idt)
    assert mask.dtype == torch.float32
    assert mask.flatten().tolist() == [1.0, 0.0, 0.0, 1.0]  # the tie (0.3, 0.3) is masked


def test_min_reprojection():
    e0 = torch.tensor([0.1, 0.5, 0.3, 0.7]).reshape(1, 1, 2, 2)
    e1 = torch.tensor([0.2, 0.4, 0.3, 0.6]).reshape(1, 1, 2, 2)
    e2 = torch.tensor([0.3, 0.6, 0.3, 0.1]).reshape(1, 1, 2, 2)
    value, index = losses.min_reprojection([e0, e1, e2])
    assert value.shape == (1, 1, 2, 2) and index.shape == (1, 1, 2, 2)
    assert index.dtype == torch.long
    assert torch.allclose(value.flatten(), torch.tensor([0.1, 0.4, 0.3, 0.1]))
    assert index.flatten().tolist() == [0, 1, 0, 2]


def test_min_reprojection_gradient_to_winner():
    e0 = torch.tensor([0.1, 0.5]).reshape(1, 1, 1, 2).requires_grad_(True)
    e1 = torch.tensor([0.2, 0.4]).reshape(1, 1, 1, 2).requires_grad_(True)
    value, _ = losses.min_reprojection([e0, e1])
    value.sum().backward()
    assert e0.grad.flatten().tolist() == [1.0, 0.0]
    assert e1.grad.flatten().tolist() == [0.0, 1.0]


def test_min_reprojection_with_automask():
    rep = [torch.tensor([0.1, 0.5, 0.3, 0.7]).reshape(1, 1, 2, 2),
           torch.tensor([0.4, 0.6, 0.35, 0.2]).reshape(1, 1, 2, 2)]
    idt = [torch.tensor([0.2, 0.4, 0.3, 0.9]).reshape(1, 1, 2, 2),
           torch.tensor([0.3, 0.45, 0.8, 0.9]).reshape(1, 1, 2, 2)]
    loss, mask = losses.min_reprojection_with_automask(rep, idt)
    assert torch.allclose(loss.flatten(), torch.tensor([0.1, 0.4, 0.3, 0.2]))
    # pixel 2 is a tie (0.3 vs 0.3): the identity wins, deterministically.
    assert mask.flatten().tolist() == [1.0, 0.0, 0.0, 1.0]
    loss2, mask2 = losses.min_reprojection_with_automask(rep, idt)
    assert torch.equal(loss, loss2) and torch.equal(mask, mask2)


def test_min_reprojection_with_automask_matches_automask_for_one_source():
    rep = _rand(2, 1, 4, 4, seed=15)
    idt = _rand(2, 1, 4, 4, seed=16)
    loss, mask = losses.min_reprojection_with_automask([rep], [idt])
    assert torch.equal(mask, losses.identity_automask(rep, idt))
    assert torch.equal(loss, torch.minimum(rep, idt))


# Smoothness.

def test_smoothness_zero_for_constant_disparity():
    disp = torch.full((2, 1, 5, 6), 0.4, dtype=torch.float64)
    img = _rand(2, 3, 5, 6, seed=17)
    out = losses.edge_aware_smoothness(disp, img)
    assert out.dim() == 0 and out.item() == pytest.approx(0.0, abs=1e-12)


def test_smoothness_scale_invariant():
    disp = _rand(2, 1, 5, 6, seed=18, low=0.1, high=1.0)
    img = _rand(2, 3, 5, 6, seed=19)
    a = losses.edge_aware_smoothness(disp, img)
    b = losses.edge_aware_smoothness(7.5 * disp, img)
    assert a.item() > 0.1
    assert b.item() == pytest.approx(a.item(), rel=1e-6)


def test_smoothness_known_value_and_edge_awareness():
    # Disparity step at column 3 of a 4x6 map: one x-edge per row, no y-edges.
    disp = torch.ones(1, 1, 4, 6, dtype=torch.float64)
    disp[..., 3:] = 3.0
    mean = disp.mean().item()
    flat = torch.zeros(1, 3, 4, 6, dtype=torch.float64)
    edge = flat.clone()
    edge[..., 3:] = 1.0  # image edge exactly at the disparity edge
    off_edge = flat.clone()
    off_edge[..., 1:] = 1.0  # image edge elsewhere
    step = 2.0 / (mean + 1e-7)
    expected_flat = 4 * step / (4 * 5)
    assert losses.edge_aware_smoothness(disp, flat).item() == pytest.approx(expected_flat)
    s_edge = losses.edge_aware_smoothness(disp, edge).item()
    assert s_edge == pytest.approx(expected_flat * math.exp(-1.0))
    s_off = losses.edge_aware_smoothness(disp, off_edge).item()
    assert s_off == pytest.approx(expected_flat)
    assert s_edge < s_off


def test_smoothness_gradcheck():
    disp = _rand(1, 1, 4, 5, seed=20, low=0.2, high=1.0)
    # Strictly increasing along x and y keeps the |.| away from 0 (differentiable).
    ramp = torch.arange(20, dtype=torch.float64).reshape(1, 1, 4, 5)
    disp = (disp * 0.01 + 0.1 * ramp + 0.5).requires_grad_(True)
    img = (_rand(1, 3, 4, 5, seed=21) * 0.01 + 0.05 * ramp).requires_grad_(True)
    assert torch.autograd.gradcheck(losses.edge_aware_smoothness, (disp, img))


def test_smoothness_batch_independence_of_normalisation():
    disp = _rand(3, 1, 5, 6, seed=22, low=0.1, high=1.0)
    img = _rand(3, 3, 5, 6, seed=23)
    batched = losses.edge_aware_smoothness(disp, img)
    singles = torch.stack([losses.edge_aware_smoothness(disp[i:i + 1], img[i:i + 1])
                           for i in range(3)]).mean()
    assert batched.item() == pytest.approx(singles.item(), rel=1e-12)
    # Per-sample normalisation: scaling one sample leaves the result unchanged.
    scaled = disp.clone()
    scaled[1] *= 10
    assert losses.edge_aware_smoothness(scaled, img).item() == pytest.approx(
        batched.item(), rel=1e-6)


# Geometric consistency.

def test_geometric_consistency_values():
    a = torch.tensor([1.0, 2.0, 5.0, 3.0], dtype=torch.float64).reshape(1, 1, 2, 2)
    b = torch.tensor([1.0, 1.0, 10.0, 3.0], dtype=torch.float64).reshape(1, 1, 2, 2)
    diff = losses.geometric_consistency(a, b)
    assert torch.allclose(diff.flatten(), torch.tensor([0.0, 1 / 3, 1 / 3, 0.0],
                                                       dtype=torch.float64))
    assert torch.equal(diff, losses.geometric_consistency(b, a))
    mask = losses.self_discovered_mask(diff)
    assert torch.allclose(mask.flatten(), torch.tensor([1.0, 2 / 3, 2 / 3, 1.0],
                                                       dtype=torch.float64))


def test_geometric_consistency_range_and_batch():
    a = _rand(3, 1, 4, 4, seed=24, low=0.01, high=50.0)
    b = _rand(3, 1, 4, 4, seed=25, low=0.01, high=50.0)
    diff = losses.geometric_consistency(a, b)
    assert diff.min() >= 0 and diff.max() < 1
    singles = torch.cat([losses.geometric_consistency(a[i:i + 1], b[i:i + 1])
                         for i in range(3)])
    assert torch.equal(diff, singles)
    # Scale invariant.
    assert torch.allclose(losses.geometric_consistency(4 * a, 4 * b), diff)


# Pose consistency and depth prior.

def test_pose_consistency():
    xi = _rand(4, 6, seed=26, low=-1.0, high=1.0)
    assert losses.pose_consistency(xi, -xi).item() == 0.0
    offset = torch.zeros(4, 6, dtype=torch.float64)
    offset[0, 2] = 0.6
    assert losses.pose_consistency(xi, -xi + offset).item() == pytest.approx(0.6 / 24)
    with pytest.raises(ValueError):
        losses.pose_consistency(torch.zeros(2, 3), torch.zeros(2, 3))


def test_depth_prior_dissimilarity():
    disp = _rand(2, 1, 5, 6, seed=27)
    init = _rand(2, 1, 5, 6, seed=28)
    assert losses.depth_prior_dissimilarity(disp, disp).item() == pytest.approx(0.0, abs=1e-9)
    out = losses.depth_prior_dissimilarity(disp, init)
    assert out.dim() == 0
    assert out.item() == pytest.approx(losses.ssim_dissimilarity(disp, init).mean().item())
    assert out.item() > 0.05
    # Not detached inside: gradients reach both inputs unless the caller detaches.
    d = disp.clone().requires_grad_(True)
    i = init.clone().requires_grad_(True)
    losses.depth_prior_dissimilarity(d, i).backward()
    assert d.grad.abs().sum() > 0 and i.grad.abs().sum() > 0
