"""The photometric loss through the warp has its basin at the true motion.

A known-answer test of warp + loss gradients together: with the exact depth of a rendered
street pair, Adam on a free 6-vector (no network) must recover the motion that rendered it.
It reconstructs the *later* view (the target, driven to from the source) from the earlier one,
as the causal tracker's forward direction does. (The reverse, reconstructing the earlier view
from the later one, has out-of-view borders that cost their identity error, and a free vector
started at zero does not find the true motion in this budget; that is what the overfit test's
known shortfall in test/training/test_overfit.py comes from.)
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


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_free_pose_descends_to_the_true_motion(seed):
    torch.manual_seed(0)
    intrinsics = KITTI_00.scaled(192, 64)
    scene = StreetScene(seed=seed, half_width_m=3.0)
    true_xi = torch.tensor(MOTION, dtype=torch.float64)
    target, depth = scene.render(intrinsics, torch.eye(4, dtype=torch.float64))
    source, _ = scene.render(intrinsics, se3.exp(true_xi))
    target, source = target[None].float(), source[None].float()
    depth = depth.reshape(1, 1, 64, 192).float()
    k = intrinsics.batch_matrix(1)
    xi = torch.zeros(1, 6, requires_grad=True)
    optimiser = torch.optim.Adam([xi], lr=1e-2)
    first = _loss(target, source, depth, xi, k).item()
    for _ in range(300):
        loss = _loss(target, source, depth, xi, k)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    rotation_error, translation_error = pose_errors(xi[0].detach(), true_xi)
    assert loss.item() < 0.2 * first
    assert rotation_error < 0.004, f'rotation error {rotation_error:.4f} rad'
    assert translation_error < 0.05, f'translation direction error {translation_error:.3f}'
    # Scale is observable here (exact metric depth): the length matches too.
    assert xi[0, :3].norm().item() == pytest.approx(true_xi[:3].norm().item(), rel=0.05)
