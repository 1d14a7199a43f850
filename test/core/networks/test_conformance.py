"""Golden conformance with the authors' code (``shared/reference``, fill B).

Networks filled with fill B and fed the reference inputs must reproduce the golden outputs of
the authors' unmodified code: in float64 to 1e-9 (counts exact), in float32 within the
tolerances recorded next to the golden numbers.
"""

from pathlib import Path
import sys

import numpy as np
import pytest
import torch

from tcsfm_ros.core.config import LossConfig, ModelConfig, Parameterisation
from tcsfm_ros.core.coupling import forward_inverse_egomotion
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.warp import WarpConvention
from tcsfm_ros.core.losses import l1_error, masked_mean, photometric_error
from tcsfm_ros.core.networks.depth import DepthNetwork, disparity_to_depth
from tcsfm_ros.core.networks.egomotion import EgomotionNetwork
from tcsfm_ros.core.objective import self_supervised_objective

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from reference import (fill_b_state_dict, load_json, reference_images,  # noqa: E402,I100
                       reference_kernels)

LAYOUT = load_json('tcsfm_checkpoint_layout.json')
GOLDEN = load_json('tcsfm_golden_outputs.json')
MIN_DEPTH, MAX_DEPTH = 0.06, 2.67
SIZES = ['64x192', pytest.param('192x640', marks=pytest.mark.slow)]


def _networks(dtype):
    depth = DepthNetwork()
    depth.load_state_dict(fill_b_state_dict(LAYOUT['networks']['depth']['state_dict']))
    pose = EgomotionNetwork()
    pose.load_state_dict(fill_b_state_dict(LAYOUT['networks']['pose']['state_dict']))
    return depth.to(dtype).eval(), pose.to(dtype).eval()


@pytest.fixture(scope='module', params=[torch.float64, torch.float32], ids=['f64', 'f32'])
def dtype(request):
    return request.param


class Case:
    """Run our implementation once per (size, dtype) and keep what the checks need."""

    _cache = {}

    @classmethod
    def get(cls, size, dtype):
        key = (size, dtype)
        if key not in cls._cache:
            cls._cache[key] = cls(size, dtype)
        return cls._cache[key]

    def __init__(self, size, dtype):
        height, width = map(int, size.split('x'))
        self.golden = GOLDEN['cases'][f'fillB_{size}']
        self.tolerances = GOLDEN['tolerances'][f'fillB_{size}']
        self.pixels = GOLDEN['inputs']['sizes'][size]['pixels_yx']
        self.dtype = dtype
        depth_net, pose_net = _networks(dtype)
        target, source = reference_images(height, width, dtype)
        k = torch.tensor(GOLDEN['inputs']['sizes'][size]['K'], dtype=dtype)[None]
        with torch.no_grad(), reference_kernels():  # reference.reference_kernels: why
            self.sigma_t = depth_net(target)
            _, self.depth_t = disparity_to_depth(self.sigma_t, MIN_DEPTH, MAX_DEPTH)
            self.sigma_s = depth_net(source)
            _, self.depth_s = disparity_to_depth(self.sigma_s, MIN_DEPTH, MAX_DEPTH)
            self.runs = {}
            for n in range(1, 5):
                self.runs[n] = forward_inverse_egomotion(
                    pose_net, target, source, self.depth_t, self.depth_s, k, n,
                    Parameterisation.EULER_ADDITIVE, WarpConvention.AUTHORS)
        self.target, self.source = target, source

    def tol(self, group):
        if self.dtype == torch.float64:
            return 0.0 if 'count' in group else 1e-9
        return self.tolerances[group]['recommended_abs_tolerance_float32']

    def at_pixels(self, tensor):
        return np.array([tensor[0, :, y, x].double().numpy() for y, x in self.pixels]).squeeze()


def _close(actual, expected, tol, what):
    actual, expected = np.asarray(actual, dtype=np.float64), np.asarray(expected, np.float64)
    error = np.abs(actual - expected).max()
    assert error <= tol, f'{what}: max |error| {error:.3g} > tolerance {tol:.3g}'


def _stats(tensor):
    t = tensor.double()
    return [t.mean().item(), t.min().item(), t.max().item()]


@pytest.mark.parametrize('size', SIZES)
def test_depth(size, dtype):
    case = Case.get(size, dtype)
    golden = case.golden['depth_network']
    disparity_group = 'depth: sigmoid disparity (pixels, mean/min/max)'
    depth_group = 'depth: depth in network units (pixels, mean/min/max)'
    for name, ours, group in [('sigmoid_disp_target', case.sigma_t, disparity_group),
                              ('sigmoid_disp_source', case.sigma_s, disparity_group),
                              ('depth_target_network_units', case.depth_t, depth_group),
                              ('depth_source_network_units', case.depth_s, depth_group)]:
        ref = golden[name]
        _close(case.at_pixels(ours), ref['pixels'], case.tol(group), f'{name} pixels')
        _close(_stats(ours), [ref['stats'][s] for s in ('mean', 'min', 'max')],
               case.tol(group), f'{name} stats')


@pytest.mark.parametrize('size', SIZES)
def test_first_pass(size, dtype):
    case = Case.get(size, dtype)
    golden = case.golden['pose_network_first_iteration']
    forward, inverse = case.runs[1]
    group = 'pose: first-iteration xi (fwd and inv)'
    _close(forward.xi[0], golden['xi_fwd'], case.tol(group), 'xi_fwd')
    _close(inverse.xi[0], golden['xi_inv'], case.tol(group), 'xi_inv')


@pytest.mark.parametrize('size', SIZES)
@pytest.mark.parametrize('passes', [1, 2, 3, 4])
def test_iterative_egomotion(size, passes, dtype):
    case = Case.get(size, dtype)
    golden = case.golden['iterative_egomotion'][f'iterations_{passes}']
    forward, inverse = case.runs[passes]
    plural = 'iteration' if passes == 1 else 'iterations'
    group = f'iterative: accumulated xi after {passes} {plural}'
    _close(forward.xi[0], golden['xi_fwd_accumulated'], case.tol(group), 'xi_fwd')
    _close(inverse.xi[0], golden['xi_inv_accumulated'], case.tol(group), 'xi_inv')
    for index, xi in enumerate(forward.xi_per_pass):
        _close(xi[0], golden['xi_fwd_after_each_iteration'][index], 1.0, 'per-pass shape')
    _close(torch.stack(forward.xi_per_pass)[:, 0], golden['xi_fwd_after_each_iteration'],
           case.tol(group) if passes == 1 else case.tol(
               'iterative: accumulated xi after 4 iterations'), 'xi_fwd after each pass')

    matrix_group = 'iterative: 4x4 of pose_vec2mat(xi), 4 iterations'
    _close(se3.euler_vec2mat(forward.xi[0]), golden['pose_vec2mat_xi_fwd_4x4'],
           case.tol(matrix_group), 'pose_vec2mat(xi)')
    _close(se3.euler_vec2mat(-forward.xi[0]),
           golden['pose_vec2mat_minus_xi_fwd_4x4_used_for_warp'], case.tol(matrix_group),
           'pose_vec2mat(-xi)')

    stage = '1 iteration' if passes == 1 else '4 iterations'
    _close(case.at_pixels(forward.warp.image), golden['warped_source_fwd']['pixels'],
           case.tol(f'warp: warped source values at the 10 pixels, {stage}'), 'warped pixels')
    count_tol = case.tol(f'warp: valid-mask pixel count, {stage} (pixels)')
    _close(forward.warp.valid.sum().item(), golden['valid_mask_fwd_count'], count_tol,
           'forward valid count')
    _close(inverse.warp.valid.sum().item(), golden['valid_mask_inv_count'], count_tol,
           'inverse valid count')
    if dtype == torch.float64:
        _close(case.at_pixels(forward.warp.valid), golden['valid_mask_fwd_pixels'], 0,
               'valid mask at probe pixels')
        _close(_stats(forward.warp.projected_depth),
               [golden['computed_depth_fwd']['stats'][s] for s in ('mean', 'min', 'max')],
               1e-9, 'projected depth')

    photometric = golden['photometric']
    error = photometric_error(case.target, forward.warp.image)
    valid = forward.warp.valid
    loss_group = f'photometric: loss_mean_all_pixels / loss_mean_valid_pixels, {stage}'
    _close(error.mean().item(), photometric['loss_mean_all_pixels'], case.tol(loss_group),
           'loss over all pixels')
    _close(masked_mean(error, valid).item(), photometric['loss_mean_valid_pixels'],
           case.tol(loss_group), 'loss over valid pixels')
    automask = valid * (l1_error(case.target, forward.warp.image)
                        < l1_error(case.target, case.source)).to(dtype)
    automask_group = ('photometric: loss_mean_automask_and_valid (with and without the '
                      '10000-pixel rule), 4 iterations')
    automask_tol = case.tol(automask_group) if passes == 4 or dtype == torch.float64 else 1e-2
    _close(masked_mean(error, automask, 10000).item(), photometric['loss_mean_automask_and_valid'],
           automask_tol, 'automasked loss (10000-pixel rule)')
    _close(masked_mean(error, automask).item(),
           photometric['loss_mean_automask_and_valid_without_10000_rule'], automask_tol,
           'automasked loss without the rule')
    if dtype == torch.float64:
        assert automask.sum().item() == photometric['automask_and_valid_count']
        _close(photometric_error(case.target, case.source).mean().item(),
               photometric['identity_error_mean_all_pixels'], 1e-9, 'identity error')


@pytest.mark.parametrize('size', SIZES)
def test_authors_code_training_loss(size, dtype):
    """The ``authors_code`` objective reproduces their one-source 4-pass training loss."""
    golden = GOLDEN['cases'][f'fillB_{size}']['extra_training_loss_4_iterations_one_source']
    height, width = map(int, size.split('x'))
    depth_net, pose_net = _networks(dtype)
    target, source = reference_images(height, width, dtype)
    k = torch.tensor(GOLDEN['inputs']['sizes'][size]['K'], dtype=dtype)[None]
    with torch.no_grad():
        out = self_supervised_objective(depth_net, pose_net, target, [source], k,
                                        ModelConfig.authors_kitti(), LossConfig.authors_code(),
                                        iterations=4)
    tol = 1e-9 if dtype == torch.float64 else GOLDEN['tolerances'][f'fillB_{size}'][
        'extra training loss total (4 iterations)']['recommended_abs_tolerance_float32']
    _close(out.terms['photometric_forward'].item(), golden['l_reconstruct_forward'], tol,
           'forward reconstruction')
    _close(out.terms['photometric_inverse'].item(), golden['l_reconstruct_inverse_x0.3'], tol,
           'inverse reconstruction x0.3')
    _close(out.terms['smoothness'].item(), golden['l_smooth_x0.05_target_plus_source'], tol,
           'smoothness x0.05')
    _close(out.terms['pose_consistency'].item(), golden['l_pose_consist_x5'], tol,
           'pose consistency x5')
    _close(out.total.item(), golden['total'], tol, 'total')
