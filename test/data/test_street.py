"""The analytic street scene: exact depth, and view synthesis with the exact pose works."""

import torch

from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.warp import inverse_warp
from tcsfm_ros.core.losses import masked_mean, photometric_error
from tcsfm_ros.data.street import StreetScene

INTRINSICS = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376).scaled(192, 64)


def test_depth_of_the_road_is_exact():
    scene = StreetScene(seed=3)
    image, depth = scene.render(INTRINSICS, torch.eye(4, dtype=torch.float64))
    assert image.shape == (3, 64, 192) and depth.shape == (1, 64, 192)
    assert image.min() >= 0 and image.max() <= 1 and image.std() > 0.05
    # The bottom row centre sees the road: depth = h fy / (v - cy).
    v = 63
    expected = scene.camera_height_m * INTRINSICS.fy / (v - INTRINSICS.cy)
    assert abs(depth[0, v, 96].item() - expected) < 1e-3
    assert depth.max().item() <= scene.backdrop_m + 1e-3


def test_deterministic_per_seed():
    a, _ = StreetScene(seed=5).render(INTRINSICS, torch.eye(4, dtype=torch.float64))
    b, _ = StreetScene(seed=5).render(INTRINSICS, torch.eye(4, dtype=torch.float64))
    c, _ = StreetScene(seed=6).render(INTRINSICS, torch.eye(4, dtype=torch.float64))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_exact_pose_synthesises_the_target_much_better_than_wrong_ones():
    scene = StreetScene(seed=1, half_width_m=3.0)
    xi = torch.tensor([0.05, 0.0, 1.0, 0.0, 0.03, 0.0], dtype=torch.float64)
    target, depth = scene.render(INTRINSICS, torch.eye(4, dtype=torch.float64))
    source, _ = scene.render(INTRINSICS, se3.exp(xi))
    k = INTRINSICS.batch_matrix(1)

    def error(twist):
        warp = inverse_warp(source[None], depth[None], se3.exp(-twist).float()[None], k)
        return masked_mean(photometric_error(target[None], warp.image), warp.valid).item()

    exact = error(xi)
    backwards = error(torch.cat([-xi[:3], xi[3:]]))
    assert exact < 0.05
    assert backwards > 4 * exact
    assert error(torch.zeros(6, dtype=torch.float64)) > 4 * exact
