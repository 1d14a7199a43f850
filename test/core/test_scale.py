"""Camera-height scale recovery on analytically rendered ground."""

import math

import torch

from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.scale import estimate_camera_height, LEVEL_CAMERA_UP
from tcsfm_ros.data.street import StreetScene

INTRINSICS = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376).scaled(320, 96)
K = INTRINSICS.batch_matrix(1)


def _render(pitch_rad=0.0):
    world_T_camera = se3.exp(torch.tensor([0, 0, 0, pitch_rad, 0, 0], dtype=torch.float64))
    _, depth = StreetScene(seed=2).render(INTRINSICS, world_T_camera)
    return depth[None], world_T_camera


def test_level_camera_height_is_recovered():
    depth, _ = _render()
    estimate = estimate_camera_height(depth, K, torch.tensor(LEVEL_CAMERA_UP))
    assert estimate.valid.all()
    assert abs(estimate.height.item() - 1.65) < 0.02 * 1.65
    assert estimate.ground_pixels.item() > 1000
    # Ground pixels are in the lower half of the image only.
    assert estimate.ground_mask[..., :40, :].sum() == 0


def test_scale_follows_the_depth_scale():
    depth, _ = _render()
    estimate = estimate_camera_height(0.5 * depth, K, torch.tensor(LEVEL_CAMERA_UP))
    assert abs(1.65 / estimate.height.item() - 2.0) < 0.04


def test_tilted_camera_uses_the_extrinsic_up_vector():
    pitch = math.radians(-8.0)  # camera pitched down by 8 degrees (rotation about optical x)
    depth, world_T_camera = _render(pitch)
    up_world = torch.tensor(LEVEL_CAMERA_UP, dtype=torch.float64)
    up_camera = (world_T_camera[:3, :3].T @ up_world).float()
    tilted = estimate_camera_height(depth, K, up_camera)
    assert tilted.valid.all() and abs(tilted.height.item() - 1.65) < 0.02 * 1.65
    # Assuming a level camera finds (almost) no ground: the normals are 8 degrees off.
    level = estimate_camera_height(depth, K, torch.tensor(LEVEL_CAMERA_UP))
    assert level.ground_pixels.item() < 0.05 * tilted.ground_pixels.item()


def test_no_ground_is_reported_not_guessed():
    wall = torch.full((2, 1, 96, 320), 7.0)
    estimate = estimate_camera_height(wall, INTRINSICS.batch_matrix(2),
                                      torch.tensor(LEVEL_CAMERA_UP))
    assert not estimate.valid.any()
    assert (estimate.height == 0).all() and (estimate.ground_pixels == 0).all()
