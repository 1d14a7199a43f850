"""The photometric loss through the warp has its basin at the true motion.

A known-answer test of warp + loss gradients together: with the exact depth of a rendered
street pair, Adam on a free 6-vector (no network) must recover the motion that rendered it.
It reconstructs the *later* view (the target, driven to from the source) from the earlier one,
as the causal tracker's forward direction does. The reverse, reconstructing the earlier view
from the later one, does not find the true 0.5 m motion from zero under the identity automask:
the per-pixel minimum with the unwarped source's error makes zero motion a ridge, where a small
move along any axis, the wrong way included, lowers the loss (so the descent from zero is a
matter of which pixels happen to match first). Without the automask the same descent converges
in that direction too, and at half the motion both directions converge with it.
"""

import pytest
import torch

from tcsfm_ros.core import losses
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention
from tcsfm_ros.data.street import StreetScene
from tcsfm_ros.training.overfit import pose_errors

KITTI_00 = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376)
# log(target_T_source): the source is 0.5 m behind the target and yawed by 0.015 rad.
MOTION = (-0.025, 0.0, -0.5, 0.0, -0.015, 0.0)


def _loss(target, source, target_depth, xi, k):
    """Photometric error of ``target`` rebuilt from ``source``, minimum with the identity error.

    As the objective's automask, except that ``torch.minimum`` splits the gradient at ties
    (``losses.min_reprojection_with_automask`` gives ties to the identity), so the descent can
    start from exactly zero motion, where every pixel ties.
    """
    warp = inverse_warp(source, target_depth, se3.exp(-xi), k, WarpConvention.EXACT)
    error = losses.photometric_error(target, warp.image, 0.15, 0.85)
    error = torch.where(warp.valid > 0, error, torch.full_like(error, 1e3))
    identity = losses.photometric_error(target, source, 0.15, 0.85)
    return torch.minimum(error, identity).mean()


def _loss_without_automask(target, source, target_depth, xi, k):
    """Return the reprojection error where a pixel is in view, else its identity error."""
    warp = inverse_warp(source, target_depth, se3.exp(-xi), k, WarpConvention.EXACT)
    error = losses.photometric_error(target, warp.image, 0.15, 0.85)
    identity = losses.photometric_error(target, source, 0.15, 0.85)
    return torch.where(warp.valid > 0, error, identity).mean()


def _descend(seed, true_xi, learning_rate, later_view_is_target=True, loss=_loss):
    """Render the pair of ``true_xi`` (log(later_T_earlier)) and run 300 Adam steps from zero.

    Returns ``(first loss, last loss, estimate [6], true twist [6] of the direction run)``.
    """
    torch.manual_seed(0)
    intrinsics = KITTI_00.scaled(192, 64)
    scene = StreetScene(seed=seed, half_width_m=3.0)
    later, later_depth = scene.render(intrinsics, torch.eye(4, dtype=torch.float64))
    earlier, earlier_depth = scene.render(intrinsics, se3.exp(true_xi))
    if later_view_is_target:
        target, source, depth = later, earlier, later_depth
    else:
        target, source, depth = earlier, later, earlier_depth
        true_xi = se3.log(torch.linalg.inv(se3.exp(true_xi)))
    target, source = target[None].float(), source[None].float()
    depth = depth.reshape(1, 1, 64, 192).float()
    k = intrinsics.batch_matrix(1)
    xi = torch.zeros(1, 6, requires_grad=True)
    optimiser = torch.optim.Adam([xi], lr=learning_rate)
    first = loss(target, source, depth, xi, k).item()
    for _ in range(300):
        value = loss(target, source, depth, xi, k)
        optimiser.zero_grad()
        value.backward()
        optimiser.step()
    return first, value.item(), xi[0].detach(), true_xi


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_free_pose_descends_to_the_true_motion(seed):
    first, last, xi, true_xi = _descend(seed, torch.tensor(MOTION, dtype=torch.float64), 1e-2)
    rotation_error, translation_error = pose_errors(xi, true_xi)
    assert last < 0.2 * first
    assert rotation_error < 0.004, f'rotation error {rotation_error:.4f} rad'
    assert translation_error < 0.05, f'translation direction error {translation_error:.3f}'
    # Scale is observable here (exact metric depth): the length matches too.
    assert xi[:3].norm().item() == pytest.approx(true_xi[:3].norm().item(), rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('later_view_is_target', [True, False])
def test_half_the_motion_converges_in_both_directions(seed, later_view_is_target):
    # 0.25 m and 0.0075 rad: facade flows of ~7 px instead of ~15 px at 64x192.
    true_xi = 0.5 * torch.tensor(MOTION, dtype=torch.float64)
    first, last, xi, true_xi = _descend(seed, true_xi, 5e-3, later_view_is_target)
    rotation_error, translation_error = pose_errors(xi, true_xi)
    assert last < 0.3 * first
    assert rotation_error < 0.003, f'rotation error {rotation_error:.4f} rad'
    assert translation_error < 0.06, f'translation direction error {translation_error:.3f}'


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_zero_motion_is_a_ridge_under_the_automask(seed):
    # The earlier view rebuilt from the later one (the reverse of the causal forward
    # direction): a 5 cm or 2 mrad move along any axis, either way, lowers the loss.
    intrinsics = KITTI_00.scaled(192, 64)
    scene = StreetScene(seed=seed, half_width_m=3.0)
    later, _ = scene.render(intrinsics, torch.eye(4, dtype=torch.float64))
    earlier, earlier_depth = scene.render(intrinsics,
                                          se3.exp(torch.tensor(MOTION, dtype=torch.float64)))
    target, source = earlier[None].float(), later[None].float()
    depth = earlier_depth.reshape(1, 1, 64, 192).float()
    k = intrinsics.batch_matrix(1)
    at_zero = _loss(target, source, depth, torch.zeros(1, 6), k).item()
    for axis in range(6):
        for sign in (1.0, -1.0):
            move = torch.zeros(1, 6)
            move[0, axis] = sign * (0.05 if axis < 3 else 0.002)
            lowered = at_zero - _loss(target, source, depth, move, k).item()
            assert lowered > 1e-3, f'axis {axis}, sign {sign:+.0f}: lowered by {lowered:.5f}'


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_without_the_automask_the_earlier_view_converges_too(seed):
    first, last, xi, true_xi = _descend(seed, torch.tensor(MOTION, dtype=torch.float64), 1e-2,
                                        later_view_is_target=False,
                                        loss=_loss_without_automask)
    rotation_error, translation_error = pose_errors(xi, true_xi)
    assert last < 0.5 * first
    assert rotation_error < 0.004, f'rotation error {rotation_error:.4f} rad'
    assert translation_error < 0.05, f'translation direction error {translation_error:.3f}'
