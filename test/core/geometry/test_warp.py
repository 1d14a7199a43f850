"""Known-answer tests of the inverse warp on an analytically rendered textured plane."""

import math

import pytest
import torch

from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import backproject, Intrinsics
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention

DTYPE = torch.float64
KITTI = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376)
NORMAL = torch.tensor([0.0, -0.3, 1.0], dtype=DTYPE) / math.sqrt(1.09)  # tilted towards the ground
OFFSET_M = 8.0  # plane: NORMAL . X = 8 m in the target camera frame
AXIS_A = torch.tensor([1.0, 0.0, 0.0], dtype=DTYPE)
AXIS_B = torch.linalg.cross(NORMAL, AXIS_A)
DETAIL_AMPLITUDE = 0.02
MOTIONS = [[0.05, -0.02, 0.6, 0.01, 0.03, 0.005],    # target_T_source twists [t (m), r (rad)]
           [-0.3, 0.01, 1.2, -0.02, -0.05, 0.0],
           [0.2, 0.05, 0.4, 0.0, 0.08, -0.01]]


def _texture(a, b, period_m):
    """RGB texture on the plane at in-plane coordinates (a, b) [m].

    A coarse pattern (amplitude 0.15, i.e. a contrast of 0.3) plus fine detail with a period of
    8 px at the plane's reference depth. The fine detail has the small amplitude: bilinear
    resampling errs by ~3 % of a component's amplitude at 8 px per cycle (the error falls with
    the square of the period), so a 0.15-amplitude 8-px pattern alone would give ~5e-3.
    """
    two_pi = 2.0 * math.pi
    channels = []
    for channel in range(3):
        coarse = 0.15 * torch.sin(two_pi * a / (6 * period_m) + channel) \
            * torch.cos(two_pi * b / (5 * period_m))
        detail = DETAIL_AMPLITUDE * torch.sin(two_pi * (a + 0.5 * b) / period_m + channel)
        channels.append(0.5 + coarse + detail)
    return torch.stack(channels)


def render_plane(intrinsics, target_T_camera):
    """Render the plane seen by a camera at ``target_T_camera``: image [3,H,W], depth [1,H,W]."""
    k = intrinsics.batch_matrix(1, DTYPE)
    rays = backproject(torch.ones(1, 1, intrinsics.height, intrinsics.width, dtype=DTYPE), k)[0]
    rotation, origin = target_T_camera[:3, :3], target_T_camera[:3, 3]
    directions = rotation @ rays
    depth = (OFFSET_M - NORMAL @ origin) / (NORMAL @ directions)
    points = origin[:, None] + depth * directions
    period_m = 8.0 * OFFSET_M / intrinsics.fx
    image = _texture(AXIS_A @ points, AXIS_B @ points, period_m)
    shape = (intrinsics.height, intrinsics.width)
    return image.reshape(3, *shape), depth.reshape(1, *shape)


def _scene(width, height, batch):
    intrinsics = KITTI.scaled(width, height)
    targets, sources, depths, transforms = [], [], [], []
    for twist in MOTIONS[:batch]:
        target_T_source = se3.exp(torch.tensor(twist, dtype=DTYPE))
        target, depth = render_plane(intrinsics, torch.eye(4, dtype=DTYPE))
        source, _ = render_plane(intrinsics, target_T_source)
        targets.append(target)
        sources.append(source)
        depths.append(depth)
        transforms.append(target_T_source)
    return (torch.stack(targets), torch.stack(sources), torch.stack(depths),
            torch.stack(transforms), intrinsics.batch_matrix(batch, DTYPE))


def _mean_abs_error(warp, target):
    return ((warp.image - target).abs() * warp.valid).sum() / (3 * warp.valid.sum())


def test_texture_has_contrast_and_fine_detail():
    target, *_ = _scene(192, 64, 1)
    assert target.max() - target.min() >= 0.3
    # A period of 8 px along the image rows shows up in the spectrum of every row.
    spectrum = torch.fft.rfft(target[0, 0] - target[0, 0].mean(dim=-1, keepdim=True)).abs()
    frequencies = torch.fft.rfftfreq(192)
    fine = spectrum[:, frequencies >= 1 / 10].amax(dim=-1)
    assert (fine > 0.25 * DETAIL_AMPLITUDE * 192 / 2).float().mean() > 0.9


@pytest.mark.parametrize('width,height', [(192, 64), (640, 192)])
@pytest.mark.parametrize('batch', [1, 3])
def test_exact_depth_and_pose_reproduce_the_target(width, height, batch):
    target, source, depth, target_T_source, k = _scene(width, height, batch)
    warp = inverse_warp(source, depth, se3.inverse(target_T_source), k, WarpConvention.EXACT)
    assert warp.image.shape == target.shape and warp.valid.shape == depth.shape
    assert warp.valid.mean() > 0.5
    for index in range(batch):
        error = ((warp.image[index] - target[index]).abs() * warp.valid[index]).sum() \
            / (3 * warp.valid[index].sum())
        assert error < 1e-3, f'sample {index}: mean abs error {error:.2e}'
        wrong = inverse_warp(source[index:index + 1], depth[index:index + 1],
                             target_T_source[index:index + 1], k[index:index + 1])
        wrong_error = _mean_abs_error(wrong, target[index:index + 1])
        assert wrong_error >= 10 * 1e-3, f'inverted pose only gives {wrong_error:.2e}'
        assert wrong_error >= 10 * error


def test_batch_entries_are_independent():
    target, source, depth, target_T_source, k = _scene(192, 64, 3)
    batched = inverse_warp(source, depth, se3.inverse(target_T_source), k)
    for index in range(3):
        single = inverse_warp(source[index:index + 1], depth[index:index + 1],
                              se3.inverse(target_T_source[index:index + 1]), k[index:index + 1])
        assert torch.allclose(batched.image[index], single.image[0], atol=1e-12)
        assert torch.equal(batched.valid[index], single.valid[0])


def test_identity_pose_is_the_identity_map():
    image = torch.rand(2, 3, 8, 12, dtype=DTYPE)
    depth = torch.full((2, 1, 8, 12), 5.0, dtype=DTYPE)
    k = Intrinsics(10.0, 10.0, 5.5, 3.5, 12, 8).batch_matrix(2, DTYPE)
    warp = inverse_warp(image, depth, se3.identity((2,), DTYPE), k, WarpConvention.EXACT)
    assert torch.allclose(warp.image, image, atol=1e-12)
    assert warp.valid.min() == 1.0
    assert torch.allclose(warp.projected_depth, depth)


def test_one_pixel_shift_known_answer():
    # A lateral translation of depth/fx moves the content by exactly one pixel.
    fx, depth_m = 10.0, 5.0
    k = Intrinsics(fx, fx, 5.5, 3.5, 12, 8).batch_matrix(1, DTYPE)
    image = torch.rand(1, 3, 8, 12, dtype=DTYPE)
    source_T_target = se3.identity((1,), DTYPE)
    source_T_target[0, 0, 3] = depth_m / fx
    warp = inverse_warp(image, torch.full((1, 1, 8, 12), depth_m, dtype=DTYPE), source_T_target, k)
    # Target pixel u samples the source at u + 1; the last column falls outside.
    assert torch.allclose(warp.image[..., :-1], image[..., 1:], atol=1e-12)
    assert warp.valid[..., -1].sum() == 0 and warp.valid[..., :-1].min() == 1
    assert warp.image[..., -1].abs().max() == 0


def test_points_behind_the_source_camera_are_invalid():
    k = Intrinsics(10.0, 10.0, 5.5, 3.5, 12, 8).batch_matrix(1, DTYPE)
    source_T_target = se3.identity((1,), DTYPE)
    source_T_target[0, 2, 3] = -6.0  # the source camera is 6 m ahead of 5 m deep points
    warp = inverse_warp(torch.rand(1, 3, 8, 12, dtype=DTYPE),
                        torch.full((1, 1, 8, 12), 5.0, dtype=DTYPE), source_T_target, k)
    assert warp.valid.sum() == 0
    assert (warp.projected_depth < 0).all()


def test_authors_convention_samples_half_a_pixel_off():
    # Identity pose: the exact convention returns the image; the authors' one samples at
    # u W/(W-1) - 1/2, which is the documented half-pixel quirk of their checkpoints.
    image = torch.arange(12, dtype=DTYPE).reshape(1, 1, 1, 12).expand(1, 3, 4, 12).contiguous()
    depth = torch.full((1, 1, 4, 12), 5.0, dtype=DTYPE)
    k = Intrinsics(10.0, 10.0, 5.5, 1.5, 12, 4).batch_matrix(1, DTYPE)
    warp = inverse_warp(image, depth, se3.identity((1,), DTYPE), k, WarpConvention.AUTHORS)
    u = torch.arange(12, dtype=DTYPE)
    expected = (u * 12 / 11 - 0.5).clamp(0, 11)
    assert torch.allclose(warp.image[0, 0, 1, 1:-1], expected[1:-1], atol=1e-12)


def test_gradcheck_through_the_warp():
    k = Intrinsics(10.0, 10.0, 3.5, 2.5, 8, 6).batch_matrix(1, DTYPE)
    image = torch.rand(1, 3, 6, 8, dtype=DTYPE)
    depth = (4.0 + torch.rand(1, 1, 6, 8, dtype=DTYPE)).requires_grad_(True)
    twist = torch.tensor([[0.01, 0.02, 0.03, 0.001, 0.002, 0.003]], dtype=DTYPE,
                         requires_grad=True)

    def warped(depth, twist):
        return inverse_warp(image, depth, se3.exp(twist), k).image

    assert torch.autograd.gradcheck(warped, (depth, twist))
