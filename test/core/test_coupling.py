"""Feedback-coupled egomotion: depth coupling through the passes, batching, parameterisations."""

import pytest
import torch

from tcsfm_ros.core.config import Parameterisation
from tcsfm_ros.core.coupling import (combine_forward_inverse, forward_inverse_egomotion,
                                     iterative_egomotion, source_T_target_from_vector,
                                     target_T_source_from_vector)
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention
from tcsfm_ros.core.networks.egomotion import EgomotionNetwork

K = Intrinsics(60.0, 60.0, 47.5, 15.5, 96, 32)


def _inputs(batch=2, seed=0):
    generator = torch.Generator().manual_seed(seed)
    target = torch.rand(batch, 3, 32, 96, generator=generator, dtype=torch.float64)
    source = torch.rand(batch, 3, 32, 96, generator=generator, dtype=torch.float64)
    depth = 5 + 10 * torch.rand(batch, 1, 32, 96, generator=generator, dtype=torch.float64)
    return target, source, depth, K.batch_matrix(batch, torch.float64)


def _network():
    torch.manual_seed(0)
    network = EgomotionNetwork((16,) * 7, translation_scale=0.3, rotation_scale=0.01).double()
    torch.nn.init.normal_(network.pose_pred.weight, std=0.1)  # visible motion for the tests
    return network


@pytest.mark.parametrize('parameterisation', list(Parameterisation))
def test_depth_reaches_the_pose_only_through_feedback(parameterisation):
    network = _network()
    target, source, depth, k = _inputs()
    gradients = {}
    for passes in (1, 3):
        depth_leaf = depth.clone().requires_grad_(True)
        estimate = iterative_egomotion(network, target, source, depth_leaf, k, passes,
                                       parameterisation, WarpConvention.EXACT, final_warp=False)
        estimate.xi.sum().backward()
        gradients[passes] = depth_leaf.grad
        assert len(estimate.xi_per_pass) == passes
    # A 1-pass model has no D->E coupling; with feedback the pose is a function of the depth.
    assert gradients[1] is None or gradients[1].abs().max() == 0
    assert gradients[3].abs().max() > 0


def test_corrections_accumulate_additively():
    network = _network()
    target, source, depth, k = _inputs()
    estimate = iterative_egomotion(network, target, source, depth, k, 3,
                                   Parameterisation.SE3_EXP, WarpConvention.EXACT)
    first = network(torch.cat([target, source], 1))
    assert torch.allclose(estimate.xi_per_pass[0], first)
    warp = source_T_target_from_vector(estimate.xi_per_pass[1], Parameterisation.SE3_EXP)
    resynthesised = inverse_warp(source, depth, warp, k, WarpConvention.EXACT)
    correction = network(torch.cat([target * resynthesised.valid, resynthesised.image], 1))
    assert torch.allclose(estimate.xi, estimate.xi_per_pass[1] + correction)


def test_forward_inverse_batching_equals_separate_calls():
    network = _network()
    target, source, depth_t, k = _inputs(seed=1)
    depth_s = depth_t.flip(-1)
    forward, inverse = forward_inverse_egomotion(network, target, source, depth_t, depth_s, k, 2,
                                                 Parameterisation.SE3_EXP, WarpConvention.EXACT)
    alone_fwd = iterative_egomotion(network, target, source, depth_t, k, 2,
                                    Parameterisation.SE3_EXP, WarpConvention.EXACT)
    alone_inv = iterative_egomotion(network, source, target, depth_s, k, 2,
                                    Parameterisation.SE3_EXP, WarpConvention.EXACT)
    assert torch.allclose(forward.xi, alone_fwd.xi, atol=1e-12)
    assert torch.allclose(inverse.xi, alone_inv.xi, atol=1e-12)
    assert torch.allclose(forward.warp.image, alone_fwd.warp.image, atol=1e-12)


@pytest.mark.parametrize('parameterisation', list(Parameterisation))
def test_relative_pose_is_the_inverse_of_the_warp(parameterisation):
    xi = torch.tensor([[0.1, -0.05, 0.9, 0.02, -0.03, 0.01]], dtype=torch.float64)
    relative = target_T_source_from_vector(xi, parameterisation)
    warp = source_T_target_from_vector(xi, parameterisation)
    assert torch.allclose(relative @ warp, se3.identity((1,), torch.float64), atol=1e-12)
    if parameterisation is Parameterisation.SE3_EXP:
        assert torch.allclose(relative, se3.exp(xi), atol=1e-12)


@pytest.mark.parametrize('parameterisation', list(Parameterisation))
def test_combine_forward_inverse_averages_transforms(parameterisation):
    truth = se3.exp(torch.tensor([[0.1, -0.02, 1.0, 0.01, 0.05, -0.02]], dtype=torch.float64))
    if parameterisation is Parameterisation.SE3_EXP:
        forward, inverse = se3.log(truth), se3.log(se3.inverse(truth))
    else:
        forward = -se3.euler_mat2vec(se3.inverse(truth))
        inverse = -se3.euler_mat2vec(truth)
    combined = combine_forward_inverse(forward, inverse, parameterisation)
    assert torch.allclose(combined, truth, atol=1e-10)
    # se3_exp: the average of exact opposites is the vector average (xi_f - xi_i) / 2.
    noisy_forward = se3.log(truth) + 0.01
    noisy_inverse = se3.log(se3.inverse(truth)) + 0.01
    assert torch.allclose(
        se3.log(combine_forward_inverse(noisy_forward, noisy_inverse, Parameterisation.SE3_EXP)),
        0.5 * (noisy_forward - noisy_inverse), atol=1e-10)


def test_zero_passes_is_refused():
    target, source, depth, k = _inputs()
    with pytest.raises(ValueError, match='iterations'):
        iterative_egomotion(_network(), target, source, depth, k, 0, Parameterisation.SE3_EXP,
                            WarpConvention.EXACT)


@pytest.mark.parametrize('passes', [1, 3])
def test_a_zero_initial_pose_matches_the_default_start(passes):
    network = _network()
    target, source, depth, k = _inputs()
    default = iterative_egomotion(network, target, source, depth, k, passes,
                                  Parameterisation.SE3_EXP, WarpConvention.EXACT)
    zero = iterative_egomotion(network, target, source, depth, k, passes,
                               Parameterisation.SE3_EXP, WarpConvention.EXACT,
                               initial_xi=torch.zeros(2, 6, dtype=torch.float64))
    assert len(zero.xi_per_pass) == passes
    for a, b in zip(default.xi_per_pass, zero.xi_per_pass):
        assert torch.allclose(a, b, atol=1e-10)
    assert torch.allclose(default.warp.image, zero.warp.image, atol=1e-10)


def test_an_initial_pose_is_corrected_by_a_feedback_pass():
    network = _network()
    target, source, depth, k = _inputs()
    initial = torch.tensor([[0.0, 0.0, -0.5, 0.0, 0.03, 0.0]] * 2, dtype=torch.float64)
    estimate = iterative_egomotion(network, target, source, depth, k, 2,
                                   Parameterisation.SE3_EXP, WarpConvention.EXACT,
                                   initial_xi=initial)
    warp = inverse_warp(source, depth, source_T_target_from_vector(initial,
                                                                   Parameterisation.SE3_EXP),
                        k, WarpConvention.EXACT)
    first = initial + network(torch.cat([target * warp.valid, warp.image], 1))
    assert torch.allclose(estimate.xi_per_pass[0], first)
    assert len(estimate.xi_per_pass) == 2
    with pytest.raises(ValueError, match='initial_xi'):
        iterative_egomotion(network, target, source, depth, k, 2, Parameterisation.SE3_EXP,
                            WarpConvention.EXACT, initial_xi=initial[:1])
