"""Test-time pose refinement (issue 22): known answers, monotone cost, Jacobians, discard path.

Pairs are rendered from the street scene with exact depth (as test_photometric_landscape); the
refinement starts from the true motion perturbed by 0.02 rad of yaw and 0.2 m along the optical
axis and must land within 1 mrad / 1 cm of it.
"""

import dataclasses
import math
from pathlib import Path
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tcsfm_ros.core import losses
from tcsfm_ros.core import tracker as tracker_module
from tcsfm_ros.core.checkpoint import build_networks
from tcsfm_ros.core.config import (Config, ConfigError, EgomotionConfig, ModelConfig,
                                   Parameterisation, PFTConfig, ScaleConfig)
from tcsfm_ros.core.coupling import source_T_target_from_vector
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention
from tcsfm_ros.core.refine import (build_pyramid, pose_jacobian, refine_pose, RefineSettings,
                                   residual_and_jacobian, vector_from_source_T_target)
from tcsfm_ros.core.tracker import Tracker
from tcsfm_ros.data.street import StreetScene

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle import (HEIGHT, INTRINSICS, MAX_DEPTH, MIN_DEPTH, oracle_networks,  # noqa: E402,I100
                    render_sequence, WIDTH)

KITTI_00 = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376)
# log(target_T_source): the source is 0.5 m behind the target and yawed by 0.015 rad.
MOTION = (-0.025, 0.0, -0.5, 0.0, -0.015, 0.0)


def _vector(target_T_source, parameterisation):
    """Return the 6-vector of ``target_T_source`` ``[4,4]`` in ``parameterisation``."""
    return vector_from_source_T_target(se3.inverse(target_T_source)[None], parameterisation)[0]


def _pair(width, height, seed=0, dtype=torch.float32):
    """Render (target, source, target depth, k, true target_T_source [4,4] float64)."""
    intrinsics = KITTI_00.scaled(width, height)
    scene = StreetScene(seed=seed, half_width_m=3.0)
    target_T_source = se3.exp(torch.tensor(MOTION, dtype=torch.float64))
    target, depth = scene.render(intrinsics, torch.eye(4, dtype=torch.float64))
    source, _ = scene.render(intrinsics, target_T_source)
    return (target[None].to(dtype), source[None].to(dtype),
            depth.reshape(1, 1, height, width).to(dtype), intrinsics.batch_matrix(1).to(dtype),
            target_T_source)


def _perturbed_start(target_T_source, parameterisation, dtype=torch.float32):
    """Return the 6-vector of the true motion with 0.02 rad more yaw and 0.2 m more forward."""
    wrong = target_T_source @ se3.exp(torch.tensor([0.0, 0.0, 0.2, 0.0, 0.02, 0.0],
                                                   dtype=torch.float64))
    return _vector(wrong, parameterisation)[None].to(dtype)


def _errors(xi, target_T_source, parameterisation):
    """Return (rotation error mrad, translation error cm) of ``xi`` against the truth."""
    estimate = se3.inverse(source_T_target_from_vector(xi.double()[None], parameterisation)[0])
    error = se3.log(se3.inverse(estimate) @ target_T_source)
    return 1e3 * error[3:].norm().item(), 1e2 * error[:3].norm().item()


@pytest.mark.parametrize('parameterisation', list(Parameterisation))
@pytest.mark.parametrize('size', [(288, 96), pytest.param((384, 128), marks=pytest.mark.slow)])
def test_known_answer_converges_to_the_true_motion(size, parameterisation):
    target, source, depth, k, truth = _pair(*size)
    start = _perturbed_start(truth, parameterisation)
    history = []
    result = refine_pose(target, source, depth, k, start, parameterisation,
                         WarpConvention.EXACT, history=history)
    rotation_before, translation_before = _errors(start[0], truth, parameterisation)
    assert rotation_before > 19 and translation_before > 19
    rotation, translation = _errors(result.xi[0], truth, parameterisation)
    assert rotation < 1.0, f'rotation error {rotation:.3f} mrad'
    assert translation < 1.0, f'translation error {translation:.3f} cm'
    assert bool(result.applied[0]) and result.iterations > 0
    assert result.error_after[0] < 0.2 * result.error_before[0]
    # Coarse to fine: every level of the pyramid ran, the last at the input resolution.
    assert [shape for shape, _ in history][-1] == (size[1], size[0])
    assert len(history) == 3


def test_the_cost_never_rises():
    target, source, depth, k, truth = _pair(192, 64)
    start = _perturbed_start(truth, Parameterisation.SE3_EXP)
    history = []
    result = refine_pose(target, source, depth, k, start, Parameterisation.SE3_EXP,
                         WarpConvention.EXACT, RefineSettings(iterations=6), history=history)
    for shape, costs in history:
        steps = torch.stack(costs)[:, 0]
        assert (steps[1:] <= steps[:-1]).all(), f'level {shape}: {steps.tolist()}'
        assert steps[-1] < steps[0], f'level {shape} made no progress'
    assert result.error_after[0] <= result.error_before[0]
    assert result.error_refined[0] < result.error_before[0]


def _smooth_image(batch, height, width, seed, dtype=torch.float64):
    """Return a smooth random ``[B,1,H,W]`` image in about [0.2, 0.8]."""
    generator = torch.Generator().manual_seed(seed)
    noise = torch.rand(batch, 1, height // 6 + 2, width // 6 + 2, generator=generator,
                       dtype=dtype)
    image = F.interpolate(noise, size=(height, width), mode='bicubic', align_corners=True)
    return 0.2 + 0.6 * image.clamp(0, 1)


def bilinear_gradients(image, grid, convention):
    """Return the exact derivative ``[B,2,h,w]`` (d/du, d/dv) of bilinear sampling at ``grid``.

    What autograd computes through ``grid_sample`` (inside the image; at the outermost half
    pixel the clamped border makes it differ): the reference the analytic Jacobian is checked
    against; the optimiser uses the smoother central differences (``refine.image_gradients``).
    """
    convention = WarpConvention(convention)
    height, width = image.shape[-2:]
    x, y = grid[..., 0], grid[..., 1]
    if convention is WarpConvention.EXACT:
        x_pix, y_pix = (x + 1) * (width - 1) / 2, (y + 1) * (height - 1) / 2
        du_factor, dv_factor = 1.0, 1.0
    else:
        x_pix, y_pix = ((x + 1) * width - 1) / 2, ((y + 1) * height - 1) / 2
        du_factor, dv_factor = width / (width - 1), height / (height - 1)
    zero_column = torch.zeros_like(image[..., :1])
    zero_row = torch.zeros_like(image[..., :1, :])
    forward_u = torch.cat([image[..., 1:] - image[..., :-1], zero_column], dim=-1)
    forward_v = torch.cat([image[..., 1:, :] - image[..., :-1, :], zero_row], dim=-2)

    def at(values, xs, ys):
        grid_pix = torch.stack([2 * xs / (width - 1) - 1, 2 * ys / (height - 1) - 1], dim=-1)
        padding = 'border' if convention is WarpConvention.EXACT else 'zeros'
        return F.grid_sample(values, grid_pix, mode='bilinear', padding_mode=padding,
                             align_corners=True)

    du = at(forward_u, torch.floor(x_pix), y_pix) * du_factor
    dv = at(forward_v, x_pix, torch.floor(y_pix)) * dv_factor
    return torch.cat([du, dv], dim=1)


def exact_residual_and_jacobian(target, source, depth, transform, k, convention):
    """Return :func:`residual_and_jacobian` with the exact derivative of bilinear sampling."""
    warp = inverse_warp(source, depth, transform, k, convention)
    gradient = bilinear_gradients(source, warp.grid, convention).flatten(2)
    residual = warp.image.flatten(2)[:, 0] - target.flatten(1)
    return residual, pose_jacobian(gradient, warp, k), warp.valid.flatten(1) > 0


@pytest.mark.parametrize('convention', list(WarpConvention))
def test_analytic_jacobian_matches_autograd_in_float64(convention):
    torch.manual_seed(0)
    batch, height, width = 2, 24, 40
    target = _smooth_image(batch, height, width, 1)
    source = _smooth_image(batch, height, width, 2)
    depth = 4.0 + 4.0 * _smooth_image(batch, height, width, 3)
    k = Intrinsics(30.0, 32.0, 19.3, 11.6, width, height).batch_matrix(batch, torch.float64)
    transform = se3.exp(torch.tensor([[0.05, -0.02, 0.1, 0.01, -0.02, 0.005],
                                      [-0.03, 0.01, -0.2, -0.01, 0.015, 0.0]],
                                     dtype=torch.float64))
    residual, jacobian, valid = exact_residual_and_jacobian(target, source, depth, transform,
                                                            k, convention)

    def residual_at(delta):
        warp = inverse_warp(source, depth, se3.exp(delta) @ transform, k, convention)
        return (warp.image - target).flatten(1)

    delta = torch.zeros(batch, 6, dtype=torch.float64)
    numeric = torch.autograd.functional.jacobian(residual_at, delta)  # [B,N,B,6]
    numeric = torch.stack([numeric[b, :, b] for b in range(batch)])
    assert torch.allclose(residual_at(delta), residual, atol=1e-12)
    # Inside the image, away from the outermost pixel (the clamped border).
    warp = inverse_warp(source, depth, transform, k, convention)
    u = (warp.grid[..., 0].flatten(1) + 1) * (width - 1) / 2
    v = (warp.grid[..., 1].flatten(1) + 1) * (height - 1) / 2
    inside = valid & (u > 1) & (u < width - 2) & (v > 1) & (v < height - 2)
    assert inside.sum() > 0.5 * inside.numel()
    difference = (jacobian - numeric)[inside].abs().max().item()
    assert difference < 1e-9 * max(1.0, numeric.abs().max().item()), difference
    # The sampled central differences (what the optimiser uses) are the smooth version of it:
    # the exact derivative of bilinear sampling is constant across each pixel cell.
    _, smooth, _ = residual_and_jacobian(target, source, depth, transform, k, convention)
    relative = (smooth - numeric)[inside].norm() / numeric[inside].norm()
    assert relative < 0.2, relative.item()


def test_jacobian_matches_finite_differences_and_the_pyramid_holds_the_ic_jacobian():
    batch, height, width = 1, 32, 48
    image = _smooth_image(batch, height, width, 5)
    depth = 5.0 + 3.0 * _smooth_image(batch, height, width, 6)
    k = Intrinsics(40.0, 40.0, 23.5, 15.5, width, height).batch_matrix(batch, torch.float64)
    # Off the pixel grid (bilinear sampling is not differentiable exactly on it).
    transform = se3.exp(torch.tensor([[0.013, -0.021, 0.05, 0.003, -0.004, 0.002]],
                                     dtype=torch.float64))
    _, jacobian, valid = exact_residual_and_jacobian(image, image, depth, transform, k,
                                                     WarpConvention.EXACT)
    for axis in range(6):
        step = torch.zeros(batch, 6, dtype=torch.float64)
        step[0, axis] = 1e-7
        plus = inverse_warp(image, depth, se3.exp(step) @ transform, k).image.flatten(1)
        minus = inverse_warp(image, depth, se3.exp(-step) @ transform, k).image.flatten(1)
        central = (plus - minus) / 2e-7
        inner = valid.reshape(batch, height, width).clone()
        inner[:, :2], inner[:, -2:], inner[:, :, :2], inner[:, :, -2:] = False, False, False, False
        inner = inner.flatten(1)
        assert torch.allclose(jacobian[..., axis][inner], central[inner], atol=1e-5)
    pyramid = build_pyramid(image.expand(-1, 3, -1, -1), image.expand(-1, 3, -1, -1), depth, k,
                            1, WarpConvention.EXACT)
    identity = se3.identity((batch,), torch.float64)
    _, smooth, _ = residual_and_jacobian(image, image, depth, identity, k, WarpConvention.EXACT)
    assert torch.allclose(pyramid[-1].jacobian, smooth)


def test_batch_samples_are_independent():
    target, source, depth, k, truth = _pair(192, 64)
    other = _pair(192, 64, seed=1)
    start = _perturbed_start(truth, Parameterisation.SE3_EXP)
    start_other = _perturbed_start(other[4], Parameterisation.SE3_EXP) * 0.5
    batch = refine_pose(torch.cat([target, other[0]]), torch.cat([source, other[1]]),
                        torch.cat([depth, other[2]]), torch.cat([k, other[3]]),
                        torch.cat([start, start_other]), Parameterisation.SE3_EXP,
                        WarpConvention.EXACT)
    settings = RefineSettings()
    one = refine_pose(target, source, depth, k, start, Parameterisation.SE3_EXP,
                      WarpConvention.EXACT, settings)
    assert batch.xi.shape == (2, 6) and batch.applied.shape == (2,)
    # The batch runs together (the early stop waits for every sample), so sample 0 may take
    # more iterations than alone; it converges to the same pose.
    assert torch.allclose(batch.xi[0], one.xi[0], atol=2e-4)
    for index, pair in enumerate([(None, truth), (None, other[4])]):
        rotation, translation = _errors(batch.xi[index], pair[1], Parameterisation.SE3_EXP)
        assert rotation < 2.0 and translation < 2.0, (index, rotation, translation)


@pytest.mark.parametrize('parameterisation', list(Parameterisation))
@pytest.mark.parametrize('convention', list(WarpConvention))
def test_every_parameterisation_and_convention_runs(parameterisation, convention):
    target, source, depth, k, truth = _pair(192, 64)
    start = _perturbed_start(truth, parameterisation).repeat(2, 1)
    start[1] *= 0.9
    result = refine_pose(target.repeat(2, 1, 1, 1), source.repeat(2, 1, 1, 1),
                         depth.repeat(2, 1, 1, 1), k.repeat(2, 1, 1), start,
                         parameterisation, convention)
    assert torch.isfinite(result.xi).all() and result.applied.all()
    assert (result.error_after < 0.5 * result.error_before).all()
    # The refined pose reproduces the error the refinement measured, through the model's warp.
    warp = inverse_warp(source, depth, source_T_target_from_vector(result.xi[:1],
                                                                   parameterisation), k,
                        convention)
    error = losses.masked_mean(losses.photometric_error(target, warp.image), warp.valid)
    # (float32: the 6-vector round trip moves the pose by ~1e-7, the error by ~1e-5 relative)
    assert error.item() == pytest.approx(result.error_after[0].item(), rel=1e-3)
    # In the exact convention the minimum is the true motion (the authors' half-pixel warp
    # moves it: their weights were trained with it).
    if convention is WarpConvention.EXACT:
        rotation, translation = _errors(result.xi[0], truth, parameterisation)
        assert rotation < 1.5 and translation < 1.5


def test_a_refinement_that_raises_the_error_is_discarded():
    # The red channel says "shifted by 2 px", green and blue say "not moved", with opposite
    # signs so that they cancel in the grey image: the grey residual pulls the pose to the
    # shift, where the photometric error of the two other channels is higher.
    height, width = 48, 64
    red = _smooth_image(1, height, width + 4, 7, torch.float32)
    green = _smooth_image(1, height, width, 8, torch.float32)
    target = torch.cat([red[..., 2:-2], green, 1 - green], dim=1)
    source = torch.cat([red[..., 4:], green, 1 - green], dim=1)
    depth = torch.full((1, 1, height, width), 10.0)
    k = Intrinsics(50.0, 50.0, 31.5, 23.5, width, height).batch_matrix(1)
    start = torch.zeros(1, 6)
    result = refine_pose(target, source, depth, k, start, Parameterisation.SE3_EXP,
                         WarpConvention.EXACT)
    assert result.iterations > 0
    assert result.error_refined[0] > result.error_before[0]
    assert not bool(result.applied[0])
    assert torch.equal(result.xi, start)
    assert result.error_after[0] == result.error_before[0]


@pytest.mark.parametrize('dtype', [torch.float32, torch.float64])
def test_the_fast_box_mean_is_avg_pool2d_bit_for_bit(dtype):
    # The SSIM's 3x3 box mean sums the window in avg_pool2d's order: the same numbers, so the
    # photometric error (and each keep/discard decision) is what it was with avg_pool2d.
    x = torch.rand(2, 15, 17, 23, generator=torch.Generator().manual_seed(3), dtype=dtype)
    reference = F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode='reflect'), kernel_size=3, stride=1)
    assert torch.equal(losses._box_mean_3x3(x), reference)


def test_the_ssim_is_the_same_with_and_without_autograd_and_trains_through_avg_pool2d():
    # Inference takes the fast box mean, autograd avg_pool2d (its gradient summation order is
    # the one the training results were made with): the same forward numbers either way.
    generator = torch.Generator().manual_seed(5)
    x, y = (torch.rand(2, 3, 16, 24, generator=generator) for _ in range(2))
    with torch.no_grad():
        fast = losses.ssim_dissimilarity(x, y)
    x_grad = x.clone().requires_grad_(True)
    recorded = losses.ssim_dissimilarity(x_grad, y)
    assert torch.equal(fast, recorded.detach())
    recorded.sum().backward()

    # The reference: the SSIM as it was written before the fast path (the same operations in
    # the same order, so autograd adds the gradients in the same order).
    x_ref = x.clone().requires_grad_(True)

    def box(t):
        return F.avg_pool2d(F.pad(t, (1, 1, 1, 1), mode='reflect'), kernel_size=3, stride=1)

    mu_x, mu_y = box(x_ref), box(y)
    sigma_x = box(x_ref ** 2) - mu_x ** 2
    sigma_y = box(y ** 2) - mu_y ** 2
    sigma_xy = box(x_ref * y) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + losses.SSIM_C1) * (2 * sigma_xy + losses.SSIM_C2)
    denominator = (mu_x ** 2 + mu_y ** 2 + losses.SSIM_C1) * (sigma_x + sigma_y + losses.SSIM_C2)
    torch.clamp((1 - numerator / denominator) / 2, 0, 1).sum().backward()
    assert torch.equal(x_grad.grad, x_ref.grad)


def test_the_decision_errors_are_those_of_each_pose_alone():
    # error_before and error_refined (the keep/discard decision) are the tracker's quality
    # figure of the start and of the refined pose: the masked mean of the photometric error.
    target, source, depth, k, target_T_source = _pair(192, 64)
    start = _perturbed_start(target_T_source, Parameterisation.SE3_EXP)
    result = refine_pose(target, source, depth, k, start, Parameterisation.SE3_EXP,
                         WarpConvention.EXACT)
    for xi, error in [(start, result.error_before), (result.xi, result.error_refined)]:
        transform = source_T_target_from_vector(xi, Parameterisation.SE3_EXP)
        warp = inverse_warp(source, depth, transform, k)
        alone = losses.masked_mean(losses.photometric_error(target, warp.image), warp.valid)
        assert torch.allclose(error[0], alone, rtol=1e-6, atol=1e-7)
    assert bool(result.applied[0])


def test_config_validates_the_refine_fields():
    assert EgomotionConfig().refine == 'off'
    assert Config(model=ModelConfig.authors_kitti()).egomotion.refine == 'off'
    config = Config().with_overrides({'egomotion.refine': 'photometric',
                                      'egomotion.refine_iterations': 3})
    assert config.egomotion.refine == 'photometric'
    assert RefineSettings.from_config(config.egomotion).iterations == 3
    # A bare `off` in YAML 1.1 (egomotion.refine=off on a command line) is the boolean false.
    assert Config().with_overrides({'egomotion.refine': False}).egomotion.refine == 'off'
    for name, value in [('refine', 'always'), ('refine_iterations', 0), ('refine_levels', 7),
                        ('refine_huber', 0.0), ('refine_damping', -1.0),
                        ('refine_min_step', float('inf'))]:
        with pytest.raises(ConfigError, match=f'egomotion.{name}'):
            Config().with_overrides({f'egomotion.{name}': value})


def _tracker(images, depths, poses, refine, bias=None):
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, min_depth=MIN_DEPTH,
                        max_depth=MAX_DEPTH)
    depth_network, egomotion_network = oracle_networks(images, depths, poses,
                                                       Parameterisation.SE3_EXP)
    if bias is not None:
        exact, find = egomotion_network.forward, egomotion_network.lookup.find

        def biased(stacked):
            out = exact(stacked)
            # The first pass (the oracle's feedback passes return zero) is biased by +bias
            # forward (later frame as target) and -bias inverse, so the average keeps it.
            signs = [0.0 if o.abs().sum() == 0 else (1.0 if find(s[:3]) > find(s[3:]) else -1.0)
                     for o, s in zip(out, stacked)]
            return out + torch.tensor(signs)[:, None] * bias
        egomotion_network.forward = biased
    config = Config(model=model, egomotion=EgomotionConfig(refine=refine),
                    scale=ScaleConfig(mode='network'))
    return Tracker(config, (depth_network, egomotion_network), 'cpu')


def test_the_tracker_refines_a_biased_egomotion_and_reports_it():
    images, depths, poses = render_sequence(4)
    # An egomotion network that under-rotates the turn and misjudges the step, as on real
    # images.
    bias = torch.tensor([0.0, 0.0, 0.1, 0.0, 0.01, 0.0])
    runs = {}
    for refine in ('off', 'photometric'):
        tracker = _tracker(images, depths, poses, refine, bias)
        runs[refine] = [tracker.track(i + 1, image, INTRINSICS)
                        for i, image in enumerate(images)]
    off, on = runs['off'], runs['photometric']
    assert not off[1].refine_applied and math.isnan(off[1].refine_error_before)
    assert off[1].refine_iterations == 0 and 'refine' not in off[1].timings_ms
    assert not on[0].refine_applied and 'refine' not in on[0].timings_ms
    for estimate in on[1:]:
        assert estimate.refine_applied and estimate.refine_iterations > 0
        assert estimate.refine_error_after < estimate.refine_error_before
        assert estimate.timings_ms['refine'] > 0 and estimate.timings_ms['egomotion'] > 0
        assert 0 < estimate.quality < 0.1
    base_T_camera = off[0].odom_T_camera
    expected = base_T_camera @ poses[-1].numpy()

    def position_error(estimates):
        return np.linalg.norm(estimates[-1].odom_T_camera[:3, 3] - expected[:3, 3])
    assert position_error(on) < 0.2 * position_error(off)
    assert on[-1].quality < off[-1].quality


def _tiny_model(**fields):
    return dataclasses.replace(ModelConfig(image_height=HEIGHT, image_width=WIDTH,
                                           encoder_width=16,
                                           egomotion_channels=(16, 16, 32, 32, 64, 64, 64)),
                               **fields)


def test_refine_runs_after_pft_on_the_refined_depth(monkeypatch):
    images, _, _ = render_sequence(2)
    model = _tiny_model()
    config = Config(model=model, egomotion=EgomotionConfig(refine='photometric'),
                    pft=PFTConfig(mode='per_frame', epochs=2, average_last=1))
    torch.manual_seed(0)
    tracker = Tracker(config, build_networks(model), 'cpu')
    seen = []

    def recording(target, source, target_depth, *args, **kwargs):
        seen.append(target_depth.clone())
        return refine_pose(target, source, target_depth, *args, **kwargs)
    monkeypatch.setattr(tracker_module, 'refine_pose', recording)
    tracker.track(1, images[0], INTRINSICS)
    second = tracker.track(2, images[1], INTRINSICS)
    assert second.timings_ms['pft'] > 0 and second.timings_ms['refine'] > 0
    assert len(seen) == 1 and seen[0].shape[0] == 2  # forward and inverse in one batch
    # The forward direction's depth is the frame's depth after PFT (the one the tracker keeps).
    assert torch.equal(seen[0][:1], tracker._previous.depth)
    assert second.refine_iterations > 0 and np.isfinite(second.refine_error_before)
    assert second.refine_error_after <= second.refine_error_before


def test_the_authors_convention_runs_through_the_tracker():
    images, _, _ = render_sequence(3)
    authors = ModelConfig.authors_kitti()
    model = _tiny_model(min_depth=authors.min_depth, max_depth=authors.max_depth,
                        depth_unit_m=authors.depth_unit_m,
                        translation_scale=authors.translation_scale,
                        parameterisation=authors.parameterisation,
                        warp_convention=authors.warp_convention)
    config = Config(model=model, egomotion=EgomotionConfig(refine='photometric',
                                                           average_forward_inverse=False))
    torch.manual_seed(0)
    tracker = Tracker(config, build_networks(model), 'cpu')
    estimates = [tracker.track(i + 1, image, INTRINSICS) for i, image in enumerate(images)]
    for estimate in estimates[1:]:
        assert estimate.refine_iterations > 0
        assert estimate.refine_error_after <= estimate.refine_error_before
        assert np.isfinite(estimate.odom_T_base).all()
        if estimate.refine_applied:  # forward only: the quality is the refined error
            assert estimate.quality == pytest.approx(estimate.refine_error_after)
