"""Intrinsics value object, back-projection and projection."""

import pytest
import torch

from tcsfm_ros.core.geometry.camera import backproject, Intrinsics, project

KITTI = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376)


def test_from_camera_info_uses_p_when_k_is_zero():
    p = [700.0, 0.0, 600.0, 45.0, 0.0, 710.0, 180.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    intrinsics = Intrinsics.from_camera_info([0.0] * 9, p, 1241, 376)
    assert (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy) == (700, 710, 600, 180)
    k = [718.856, 0, 607.1928, 0, 718.856, 185.2157, 0, 0, 1]
    assert Intrinsics.from_camera_info(k, p, 1241, 376) == KITTI
    with pytest.raises(ValueError, match='neither a usable K'):
        Intrinsics.from_camera_info([0.0] * 9, [0.0] * 12, 640, 480)


@pytest.mark.parametrize('field,value', [('fx', 0.0), ('fy', -1.0), ('width', 0),
                                         ('cx', float('nan'))])
def test_invalid_values_name_the_field(field, value):
    values = {'fx': 1.0, 'fy': 1.0, 'cx': 0.0, 'cy': 0.0, 'width': 4, 'height': 4}
    values[field] = value
    with pytest.raises(ValueError, match=f'Intrinsics.{field}'):
        Intrinsics(**values)


def test_scaled_is_pixel_centre_correct():
    # The centre of the image stays the centre; a ray through a scene point keeps hitting it.
    scaled = KITTI.scaled(640, 192)
    assert scaled.width == 640 and scaled.height == 192
    centre_before = ((KITTI.width - 1) / 2, (KITTI.height - 1) / 2)
    centred = Intrinsics(500.0, 500.0, *centre_before, KITTI.width, KITTI.height).scaled(640, 192)
    assert centred.cx == pytest.approx(319.5) and centred.cy == pytest.approx(95.5)
    assert scaled.fx == pytest.approx(718.856 * 640 / 1241)
    # The authors' plain scaling (no half-pixel shift), which their checkpoints expect.
    plain = KITTI.scaled_plain(640, 192)
    assert plain.cx == pytest.approx(313.13730217566)
    assert plain.cy == pytest.approx(94.57822978723)


def test_crop_and_flip():
    cropped = KITTI.cropped(10, 20, 600, 300)
    assert (cropped.cx, cropped.cy, cropped.width) == (597.1928, 165.2157, 600)
    flipped = KITTI.flipped_horizontally()
    assert flipped.cx == pytest.approx(1240 - 607.1928)
    assert flipped.flipped_horizontally().cx == pytest.approx(KITTI.cx)


@pytest.mark.parametrize('batch', [1, 3])
def test_backproject_project_roundtrip(batch):
    intrinsics = KITTI.scaled(96, 32)
    k = intrinsics.batch_matrix(batch, torch.float64)
    depth = 1.0 + torch.rand(batch, 1, 32, 96, dtype=torch.float64) * 20
    points = backproject(depth, k)
    assert points.shape == (batch, 3, 32 * 96)
    assert torch.allclose(points[:, 2], depth.reshape(batch, -1))
    pixels, z = project(points, k)
    v, u = torch.meshgrid(torch.arange(32.0, dtype=torch.float64),
                          torch.arange(96.0, dtype=torch.float64), indexing='ij')
    assert torch.allclose(pixels[:, 0], u.reshape(-1).expand(batch, -1), atol=1e-9)
    assert torch.allclose(pixels[:, 1], v.reshape(-1).expand(batch, -1), atol=1e-9)
    assert torch.allclose(z[:, 0], depth.reshape(batch, -1))


def test_principal_point_ray_is_the_optical_axis():
    intrinsics = Intrinsics(100.0, 100.0, 2.0, 1.0, 5, 3)
    depth = torch.full((1, 1, 3, 5), 4.0, dtype=torch.float64)
    points = backproject(depth, intrinsics.batch_matrix(1, torch.float64))
    # Pixel (u=2, v=1) is index 1*5 + 2 = 7.
    assert torch.allclose(points[0, :, 7], torch.tensor([0.0, 0.0, 4.0], dtype=torch.float64))
    # Pixel (u=3, v=1) is 1/100 of the depth to the right (x right, y down, z forward).
    assert torch.allclose(points[0, :, 8], torch.tensor([0.04, 0.0, 4.0], dtype=torch.float64))
