"""Pinhole intrinsics, back-projection and projection.

Pixel convention: pixel ``(u, v)`` = (column, row) is the *centre* of the pixel in column u and
row v, with integer values at pixel centres (OpenCV / ROS CameraInfo convention). The optical
frame is x right, y down, z forward (REP-103 ``*_optical_frame``). Depth is the z coordinate.
"""

from dataclasses import dataclass
from typing import Optional, Sequence

import torch


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels (focal lengths in px)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self):
        """Reject values no camera has, naming the offending field."""
        for name in ('fx', 'fy'):
            value = getattr(self, name)
            if not (value > 0.0 and value < float('inf')):
                raise ValueError(f'Intrinsics.{name} must be a positive finite focal length '
                                 f'in pixels, got {value!r}')
        for name in ('width', 'height'):
            value = getattr(self, name)
            if int(value) != value or value <= 0:
                raise ValueError(f'Intrinsics.{name} must be a positive integer, got {value!r}')
        for name in ('cx', 'cy'):
            value = getattr(self, name)
            if value != value or abs(value) == float('inf'):
                raise ValueError(f'Intrinsics.{name} must be finite, got {value!r}')

    @classmethod
    def from_matrix(cls, k: Sequence, width: int, height: int) -> 'Intrinsics':
        """Build from a 3x3 camera matrix (nested sequence, array or tensor; row-major)."""
        k = torch.as_tensor(k, dtype=torch.float64).reshape(3, 3)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                   int(width), int(height))

    @classmethod
    def from_camera_info(cls, k: Sequence[float], p: Optional[Sequence[float]],
                         width: int, height: int) -> 'Intrinsics':
        """Build from a CameraInfo-like row-major K (9 values) and P (12 values).

        K is used unless it is all zero (an unset K, as some drivers publish), in which case the
        left 3x3 block of P is used; if neither is usable a ``ValueError`` names both.
        """
        k_values = [float(x) for x in (k if k is not None else [])]
        if len(k_values) == 9 and any(v != 0.0 for v in k_values):
            return cls.from_matrix(k_values, width, height)
        p_values = [float(x) for x in (p if p is not None else [])]
        if len(p_values) == 12 and any(v != 0.0 for v in p_values):
            rows = [p_values[0:3], p_values[4:7], p_values[8:11]]
            return cls.from_matrix(rows, width, height)
        raise ValueError('camera info has neither a usable K (9 values, not all zero) nor a '
                         f'usable P (12 values, not all zero): K={k_values}, P={p_values}')

    def scaled(self, width: int, height: int) -> 'Intrinsics':
        """Intrinsics of the same camera after resizing the full image to ``width`` x ``height``.

        Pixel-centre correct: ``cx' = (cx + 0.5) * sx - 0.5``.
        """
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                          (self.cy + 0.5) * sy - 0.5, int(width), int(height))

    def scaled_plain(self, width: int, height: int) -> 'Intrinsics':
        """Scale rows 0 and 1 of K by the resize factors, with no half-pixel shift.

        This is how the authors' KITTI preprocessing scales K; their checkpoints expect it.
        """
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy,
                          int(width), int(height))

    def cropped(self, left: int, top: int, width: int, height: int) -> 'Intrinsics':
        """Intrinsics of the sub-image whose top-left pixel is ``(left, top)``."""
        return Intrinsics(self.fx, self.fy, self.cx - left, self.cy - top, int(width), int(height))

    def flipped_horizontally(self) -> 'Intrinsics':
        """Intrinsics of the left-right mirrored image: ``cx -> W - 1 - cx``."""
        return Intrinsics(self.fx, self.fy, self.width - 1 - self.cx, self.cy,
                          self.width, self.height)

    def matrix(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """Return K as a ``[3,3]`` tensor."""
        return torch.tensor([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]],
                            dtype=dtype, device=device)

    def batch_matrix(self, batch: int, dtype=torch.float32, device=None) -> torch.Tensor:
        """Return K repeated as a ``[B,3,3]`` tensor."""
        return self.matrix(dtype, device).expand(batch, 3, 3).clone()


_GRID_CACHE: dict = {}


def pixel_grid(height: int, width: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Homogeneous pixel-centre coordinates ``[3,H*W]`` (rows u, v, 1), row-major over (v, u).

    Cached per (H, W, dtype, device): the grid is constant and rebuilding it each frame is waste.
    The returned tensor must not be modified in place.
    """
    key = (height, width, dtype, str(device))
    grid = _GRID_CACHE.get(key)
    if grid is None:
        v, u = torch.meshgrid(torch.arange(height, dtype=dtype, device=device),
                              torch.arange(width, dtype=dtype, device=device), indexing='ij')
        grid = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)])
        if len(_GRID_CACHE) > 32:
            _GRID_CACHE.clear()
        _GRID_CACHE[key] = grid
    return grid


def clear_pixel_grids() -> None:
    """Forget the grids :func:`pixel_grid` cached: the next call of each size builds its own."""
    _GRID_CACHE.clear()


def backproject(depth: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Lift every pixel to a 3-D point in the camera frame.

    Args:
        depth: ``[B,1,H,W]`` z-depth (any length unit).
        k: ``[B,3,3]`` intrinsics.

    Returns:
        ``[B,3,H*W]`` points ``depth * K^-1 [u, v, 1]^T`` in the same unit as ``depth``.

    """
    batch, _, height, width = depth.shape
    grid = pixel_grid(height, width, depth.dtype, depth.device)
    rays = torch.linalg.inv(k) @ grid
    return rays * depth.reshape(batch, 1, height * width)


def project(points: torch.Tensor, k: torch.Tensor, min_depth: float = 1e-3):
    """Project camera-frame points ``[B,3,N]`` with ``[B,3,3]`` K.

    Returns:
        ``(pixels [B,2,N], z [B,1,N])``: pixel coordinates (u, v) and the points' z, where the
        division uses ``max(z, min_depth)`` so points behind the camera stay finite (callers
        mask them with ``z``).

    """
    projected = k @ points
    z = projected[:, 2:3]
    pixels = projected[:, :2] / z.clamp_min(min_depth)
    return pixels, z
