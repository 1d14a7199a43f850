"""Metric scale from the camera's known height above the ground (DNet-style).

Back-project the depth, estimate a surface normal per pixel from neighbouring points, take as
ground the pixels whose normal is within a few degrees of the expected ground normal and that
lie below the camera, and measure the camera's height as the median point-to-plane distance
``|n . P|`` over them. ``scale = known height / estimated height`` turns the depth (and the
translation) of a scale-ambiguous monocular model into metres.

The expected ground normal comes from the base->camera extrinsic (``up`` in the camera frame),
so a tilted camera works; for a level camera in the optical frame it is ``(0, -1, 0)``.
"""

import math
from typing import NamedTuple

import torch

from tcsfm_ros.core.geometry.camera import backproject

LEVEL_CAMERA_UP = (0.0, -1.0, 0.0)  # optical frame: y points down, so up is -y


class GroundEstimate(NamedTuple):
    """Result of :func:`estimate_camera_height`.

    Attributes:
        height: ``[B]`` camera height above the ground plane, in the depth's unit (0 where
            not ``valid``).
        valid: ``[B]`` bool, enough ground pixels were found.
        ground_mask: ``[B,1,H,W]`` bool, the pixels taken as ground.
        ground_pixels: ``[B]`` number of ground pixels.

    """

    height: torch.Tensor
    valid: torch.Tensor
    ground_mask: torch.Tensor
    ground_pixels: torch.Tensor


def surface_normals(points: torch.Tensor) -> torch.Tensor:
    """Return unit normals ``[B,3,H,W]`` of a point map ``[B,3,H,W]`` (central differences).

    Border pixels use one-sided differences (replicate padding). The sign is arbitrary; callers
    orient the normals. Degenerate neighbourhoods give a zero vector.
    """
    padded = torch.nn.functional.pad(points, (1, 1, 1, 1), mode='replicate')
    along_u = padded[..., 1:-1, 2:] - padded[..., 1:-1, :-2]
    along_v = padded[..., 2:, 1:-1] - padded[..., :-2, 1:-1]
    normal = torch.linalg.cross(along_u, along_v, dim=1)
    return normal / normal.norm(dim=1, keepdim=True).clamp_min(1e-12)


def dnet_surface_normals(points: torch.Tensor) -> torch.Tensor:
    """Return unit normals ``[B,3,H,W]`` of a point map ``[B,3,H,W]`` as DNet computes them.

    DNet's ``ScaleRecovery`` (used by the authors' evaluation): at each interior pixel the
    mean of four unit cross products of neighbour offsets (left x up, right x down, the two
    left diagonals, the two right diagonals), normalised again; the one-pixel border takes
    the normals of its reflection (mirror without repeating the edge).
    """
    def unit(vector):
        return vector / vector.norm(dim=1, keepdim=True).clamp_min(1e-12)

    centre = points[..., 1:-1, 1:-1]

    def offset(rows: slice, cols: slice) -> torch.Tensor:
        return points[..., rows, cols] - centre

    top, middle, bottom = slice(0, -2), slice(1, -1), slice(2, None)
    left, right = slice(0, -2), slice(2, None)
    pairs = ((offset(middle, left), offset(top, middle)),
             (offset(middle, right), offset(bottom, middle)),
             (offset(top, left), offset(bottom, left)),
             (offset(top, right), offset(bottom, right)))
    normal = torch.stack([unit(torch.linalg.cross(a, b, dim=1)) for a, b in pairs]).mean(0)
    return torch.nn.functional.pad(unit(normal), (1, 1, 1, 1), mode='reflect')


def estimate_camera_height(depth: torch.Tensor, k: torch.Tensor, up: torch.Tensor,
                           max_angle_deg: float = 5.0, min_pixels: int = 50,
                           normals: str = 'central') -> GroundEstimate:
    """Estimate the camera height above the ground seen in ``depth``.

    Args:
        depth: ``[B,1,H,W]`` z-depth (any unit; the height comes out in the same unit).
        k: ``[B,3,3]`` intrinsics at the depth's resolution.
        up: ``[3]`` or ``[B,3]`` unit vector pointing away from the ground, in the camera frame.
        max_angle_deg: a pixel is ground when its normal is within this angle of ``up``.
        min_pixels: fewer ground pixels than this makes the estimate invalid.
        normals: ``central`` (:func:`surface_normals`) or ``dnet``
            (:func:`dnet_surface_normals`, ``scale.ground_normals``).

    The height is ``torch.median`` (the lower of the two middle values for an even count) of
    ``|n . P|`` over the ground pixels, as DNet takes it.
    """
    batch, _, height, width = depth.shape
    up = torch.as_tensor(up, dtype=depth.dtype, device=depth.device).reshape(-1, 3)
    up = (up / up.norm(dim=1, keepdim=True)).expand(batch, 3)[:, :, None, None]
    points = backproject(depth, k).reshape(batch, 3, height, width)
    if normals not in ('central', 'dnet'):
        raise ValueError(f"normals must be 'central' or 'dnet', got {normals!r}")
    normal = dnet_surface_normals(points) if normals == 'dnet' else surface_normals(points)
    cos_angle = (normal * up).sum(dim=1, keepdim=True)
    # Orient each normal towards ``up`` (the cross product's sign depends on the pixel order).
    aligned = cos_angle.abs() > math.cos(math.radians(max_angle_deg))
    below = (points * up).sum(dim=1, keepdim=True) < 0
    ground = aligned & below & (depth > 0)
    distance = (points * normal).sum(dim=1, keepdim=True).abs()
    heights, valid, counts = [], [], []
    for b in range(batch):
        values = distance[b][ground[b]]
        counts.append(values.numel())
        ok = values.numel() >= max(int(min_pixels), 1)
        valid.append(ok)
        heights.append(values.median() if ok else depth.new_zeros(()))
    return GroundEstimate(torch.stack(heights), torch.tensor(valid, device=depth.device), ground,
                          torch.tensor(counts, device=depth.device))


def up_in_camera(camera_R_base: torch.Tensor) -> torch.Tensor:
    """Return the base frame's up axis (+z, REP-103) in the camera frame, ``[3]``.

    ``camera_R_base`` ``[3,3]`` rotates base-frame vectors into the camera frame.
    """
    return camera_R_base[:, 2]
