"""Inverse warping: synthesise the target view from a source image, target depth and pose.

For every target pixel ``p_t`` with depth ``D_t``: ``P_t = D_t K^-1 p_t``, ``P_s = source_T_target
P_t``, ``p_s = K P_s / z_s``; the source image is sampled bilinearly at ``p_s``.

Two sampling conventions exist, and which one a model uses is recorded with its checkpoint:

* ``WarpConvention.EXACT`` (our models): pixel ``u`` (integer at pixel centres) is normalised
  as ``2u/(W-1) - 1`` and sampled with ``align_corners=True``, so the sample lands exactly on
  ``u``. A pixel is valid when it projects onto the source image's area, ``[-1/2, W-1/2] x
  [-1/2, H-1/2]``, and in front of the source camera; border padding gives the edge pixels'
  values over their outer half, so nothing outside the image leaks in.
* ``WarpConvention.AUTHORS`` (imported checkpoints of Wagstaff et al.): the same normalisation
  but sampled with ``align_corners=False``, i.e. at ``u W/(W-1) - 1/2``, a half-pixel
  inconsistency their weights were trained with. Coordinates outside ``[-1, 1]`` are pushed to
  2 (zero padding) and z is clamped to 1e-3 without a behind-camera test, exactly as their code.
"""

import enum
from typing import NamedTuple

import torch
import torch.nn.functional as F

from tcsfm_ros.core.geometry.camera import backproject, project


class WarpConvention(str, enum.Enum):
    """How projected pixel positions are turned into ``grid_sample`` coordinates."""

    EXACT = 'exact'
    AUTHORS = 'authors'

    @property
    def align_corners(self) -> bool:
        """Return the ``align_corners`` flag ``grid_sample`` is called with."""
        return self is WarpConvention.EXACT

    @property
    def padding_mode(self) -> str:
        """Return the ``padding_mode`` ``grid_sample`` is called with."""
        return 'border' if self is WarpConvention.EXACT else 'zeros'


class Warp(NamedTuple):
    """Result of :func:`inverse_warp`.

    Attributes:
        image: ``[B,C,H,W]`` source resampled into the target view (0 where invalid).
        valid: ``[B,1,H,W]`` float 0/1, target pixels that land inside the source image.
        projected_depth: ``[B,1,H,W]`` z of the target points in the source camera (same unit
            as the depth); clamped to ``>= 1e-3`` in the AUTHORS convention.
        grid: ``[B,H,W,2]`` normalised sampling grid, reusable with :func:`sample`.
        convention: the :class:`WarpConvention` the grid is meant for.

    """

    image: torch.Tensor
    valid: torch.Tensor
    projected_depth: torch.Tensor
    grid: torch.Tensor
    convention: WarpConvention


def sample(values: torch.Tensor, grid: torch.Tensor, convention: WarpConvention) -> torch.Tensor:
    """Bilinearly sample ``values`` ``[B,C,H,W]`` at ``grid`` ``[B,H',W',2]``."""
    return F.grid_sample(values, grid, mode='bilinear', padding_mode=convention.padding_mode,
                         align_corners=convention.align_corners)


def inverse_warp(source: torch.Tensor, target_depth: torch.Tensor,
                 source_T_target: torch.Tensor, k: torch.Tensor,
                 convention: WarpConvention = WarpConvention.EXACT,
                 min_depth: float = 1e-3) -> Warp:
    """Warp ``source`` into the target view.

    Args:
        source: ``[B,C,H,W]`` source image (or any per-pixel map) at the same resolution as
            ``target_depth``.
        target_depth: ``[B,1,H,W]`` z-depth of the target view (m or network units).
        source_T_target: ``[B,4,4]`` maps target-camera points into the source camera (the
            translation in the unit of ``target_depth``).
        k: ``[B,3,3]`` intrinsics at this resolution (shared by both views).
        convention: sampling convention (see module docstring).
        min_depth: z below which a projected point counts as behind the camera.

    Returns:
        a :class:`Warp`.

    """
    convention = WarpConvention(convention)
    batch, _, height, width = target_depth.shape
    if source.shape[0] != batch or source.shape[-2:] != target_depth.shape[-2:]:
        raise ValueError(f'source {tuple(source.shape)} and target depth '
                         f'{tuple(target_depth.shape)} must share batch size and H x W')
    points_t = backproject(target_depth, k)
    points_s = source_T_target[:, :3, :3] @ points_t + source_T_target[:, :3, 3:4]
    pixels, z = project(points_s, k, min_depth)
    u, v = pixels[:, 0], pixels[:, 1]
    x_norm = 2.0 * u / (width - 1) - 1.0
    y_norm = 2.0 * v / (height - 1) - 1.0
    if convention is WarpConvention.AUTHORS:
        x_out, y_out = x_norm.abs() > 1, y_norm.abs() > 1
        x_norm = torch.where(x_out, torch.full_like(x_norm, 2.0), x_norm)
        y_norm = torch.where(y_out, torch.full_like(y_norm, 2.0), y_norm)
        valid = ~(x_out | y_out)
        projected_depth = z.clamp_min(min_depth)
    else:
        inside_u = (u >= -0.5) & (u <= width - 0.5)
        inside_v = (v >= -0.5) & (v <= height - 0.5)
        valid = inside_u & inside_v & (z[:, 0] > min_depth)
        projected_depth = z
    grid = torch.stack([x_norm, y_norm], dim=-1).reshape(batch, height, width, 2)
    valid = valid.reshape(batch, 1, height, width).to(source.dtype)
    image = sample(source, grid, convention)
    if convention is WarpConvention.EXACT:
        image = image * valid
    return Warp(image, valid, projected_depth.reshape(batch, 1, height, width), grid, convention)
