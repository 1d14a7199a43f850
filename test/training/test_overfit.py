"""The full objective learns: an overfit to one rendered pair, from fresh or trained weights."""

import dataclasses
from pathlib import Path
import sys

import pytest
import torch

from tcsfm_ros.core import losses
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import Config
from tcsfm_ros.core.coupling import source_T_target_from_vector
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention
from tcsfm_ros.data.street import StreetScene
from tcsfm_ros.shipped_model import find_shipped_model
from tcsfm_ros.training.overfit import (CAUSAL_MOTION, ExactDisparity, KITTI_00, overfit_pair,
                                        OverfitSettings, pose_errors)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from reference import reference_kernels  # noqa: E402,I100


@pytest.fixture(scope='module')
def result():
    return overfit_pair(OverfitSettings(steps=200, seed=0))


@pytest.mark.slow
def test_photometric_loss_falls_by_a_third(result):
    first, last = result.history[0], result.history[-1]
    assert last.photometric <= 0.7 * first.photometric, \
        f'photometric {first.photometric:.4f} -> {last.photometric:.4f}'
    assert len(result.history) == 201


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason='known shortfall: from random weights on one pair, the '
                   'identity automask keeps the egomotion network from the motion even with '
                   'the exact depth, and without it a learned depth trades yaw for sideways '
                   'motion (test_with_the_exact_depth_..., test_photometric_landscape.py; '
                   'measured: the README, tcsfm overfit)')
def test_pose_error_halves(result):
    first, last = result.history[0], result.history[-1]
    assert last.rotation_error_rad <= 0.5 * first.rotation_error_rad
    assert last.translation_error_rel <= 0.5 * first.translation_error_rel


def test_pose_errors_known_answers():
    truth = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.05, 0.0], dtype=torch.float64)
    assert pose_errors(truth, truth) == pytest.approx((0.0, 0.0), abs=1e-9)
    # Scale is not observable: half the translation is still exact in direction.
    half = truth.clone()
    half[:3] *= 0.5
    assert pose_errors(half, truth)[1] == pytest.approx(0.0, abs=1e-6)
    # The opposite direction and zero motion both count as a total miss.
    opposite = truth.clone()
    opposite[:3] *= -1
    assert pose_errors(opposite, truth)[1] == pytest.approx(1.0, abs=1e-6)
    assert pose_errors(torch.zeros(6, dtype=torch.float64), truth)[1] == pytest.approx(1.0)
    assert pose_errors(torch.zeros(6, dtype=torch.float64), truth)[0] == pytest.approx(0.05)


def _forward_photometric_term(settings, result):
    """Return ``score(depth, xi)``: the objective's forward photometric term for the pair.

    The target rebuilt from the source with ``depth`` ``[H,W]`` (m) and ``xi ~
    log(target_T_source)``, out-of-view pixels never winning, then the per-pixel minimum with
    the identity error (the automask, ``losses.min_reprojection_with_automask``).
    """
    model, loss = settings.config.model, settings.config.loss
    intrinsics = KITTI_00.scaled(model.image_width, model.image_height)
    scene = StreetScene(seed=settings.seed, half_width_m=settings.street_half_width_m)
    source, _ = scene.render(intrinsics, se3.exp(torch.tensor(result.true_xi,
                                                              dtype=torch.float64)))
    source, target = source[None], result.target_image[None]
    identity = losses.photometric_error(target, source, loss.l1_weight, loss.ssim_weight)

    def score(depth, xi):
        warp = inverse_warp(source, depth[None, None].float(),
                            source_T_target_from_vector(torch.tensor([xi], dtype=torch.float32),
                                                        model.parameterisation),
                            intrinsics.batch_matrix(1),
                            WarpConvention(model.warp_convention.value))
        error = losses.photometric_error(target, warp.image, loss.l1_weight, loss.ssim_weight)
        error = torch.where(warp.valid > 0, error, identity)
        minimum, _ = losses.min_reprojection_with_automask([error], [identity])
        return float(minimum.mean())

    return score


@pytest.mark.slow
def test_the_exact_depth_and_motion_score_lower_than_the_overfit(result):
    # Where the overfit ends is not the objective's minimum: the exact scene scores well below
    # the learned depth with the learned forward estimate on the forward term (measured: 0.060
    # vs 0.100; the learned depth with the exact motion scores 0.097, a shade better than with
    # its own estimate, so the forward term alone would still move the pose the right way).
    score = _forward_photometric_term(OverfitSettings(steps=200, seed=0), result)
    learned = score(result.final_depth, result.final_forward_xi)
    exact = score(result.true_depth, result.true_xi)
    assert exact < 0.8 * learned, f'exact {exact:.4f}, learned {learned:.4f}'


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_with_the_exact_depth_the_egomotion_network_learns_the_motion(seed):
    # The egomotion side alone (network, 4-pass coupling with gradients through the passes,
    # forward + inverse, the paper loss without the automask): with the rendered depth in place
    # of the depth network it recovers a causal 1 m / 0.03 rad motion from random weights
    # (measured: rotation 0.030 -> <= 0.0005 rad, translation direction -> <= 0.003 on seeds
    # 0-2). With the automask, or with a learned depth, it does not (README, tcsfm overfit).
    base = OverfitSettings()
    config = dataclasses.replace(base.config, loss=dataclasses.replace(base.config.loss,
                                                                       automask=False))
    # Measured with torch's own and oneDNN's AVX2 convolutions; with oneDNN's AVX-512 kernels
    # seed 2 ends at 0.0085 rad (the threshold 0.0030): test/core/reference.reference_kernels.
    with reference_kernels():
        result = overfit_pair(OverfitSettings(seed=seed, motion=CAUSAL_MOTION, exact_depth=True,
                                              config=config))
    first, last = result.history[0], result.history[-1]
    assert last.photometric <= 0.3 * first.photometric
    assert last.rotation_error_rad <= 0.1 * first.rotation_error_rad
    assert last.translation_error_rel <= 0.1 * first.translation_error_rel
    # The depth the objective saw is the rendered one, within the model's range.
    model = config.model
    assert torch.allclose(result.final_depth,
                          result.true_depth.clamp(model.min_depth, model.max_depth), rtol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_from_the_shipped_weights_the_full_loss_halves_the_pose_error(seed):
    # The overfit with the paper's initialisation (a pre-trained checkpoint, DESIGN.md
    # section 1): both networks start from the shipped model, trained on the synthetic town,
    # never on this analytic street; 200 steps of the paper objective, automask included, no
    # ground truth. Measured on seeds 0-2: photometric -89..-92 %, rotation 0.021-0.022 ->
    # 0.0012-0.0014 rad, translation direction 0.036-0.041 -> 0.005-0.008. From random weights
    # it does not (test_pose_error_halves).
    shipped = find_shipped_model()
    assert shipped is not None, 'models/tcsfm_synthetic.pt is missing'
    result = overfit_pair(OverfitSettings(seed=seed, motion=CAUSAL_MOTION,
                                          initial_model=str(shipped)))
    first, last = result.history[0], result.history[-1]
    assert last.photometric <= 0.7 * first.photometric
    assert last.rotation_error_rad <= 0.5 * first.rotation_error_rad
    assert last.translation_error_rel <= 0.5 * first.translation_error_rel
    assert first.rotation_error_rad > 0.01, 'the start was already right: nothing was tested'


def test_an_initial_model_of_another_architecture_is_refused(tmp_path):
    settings = OverfitSettings()
    other = dataclasses.replace(settings.config.model, encoder_width=8)
    path = tmp_path / 'other.pt'
    save_checkpoint(path, Config(model=other), *build_networks(other))
    with pytest.raises(ValueError, match=r'other\.pt: its model differs .* in encoder_width'):
        overfit_pair(dataclasses.replace(settings, initial_model=str(path), steps=0))


def test_exact_disparity_refuses_other_images():
    model = OverfitSettings().config.model
    network = ExactDisparity(torch.full((2, 1, 4, 6), 10.0), model)
    assert network(torch.zeros(2, 3, 4, 6)).shape == (2, 1, 4, 6)
    with pytest.raises(ValueError, match=r'holds \(2, 1, 4, 6\), got images \(1, 3, 4, 6\)'):
        network(torch.zeros(1, 3, 4, 6))
