"""A small analytic street scene: ground, two facades and a backdrop, ray cast exactly.

This is the fixture for exact tests and the overfit demo: every pixel's depth and every
camera pose are known exactly. Frames: the world frame is the first camera's optical frame
(x right, y down, z forward); the road is the plane ``y = camera_height_m``, the facades are
``x = -/+ half_width_m`` and the backdrop is ``z = backdrop_m`` (the depth cap). Textures are
seeded sums of sinusoids on each surface's own coordinates (metres), so they move with the
surfaces and are the same from every viewpoint. Each sinusoid is analytically prefiltered with
a Gaussian as wide as the pixel's footprint on the surface (``exp(-2 pi^2 sigma^2 / lambda^2)``),
so detail a pixel cannot resolve fades out instead of aliasing: that keeps the rendering
consistent between viewpoints, which exact view-synthesis tests need.
"""

from dataclasses import dataclass
import math
from typing import Tuple

import torch

from tcsfm_ros.core.geometry.camera import backproject, Intrinsics


@dataclass(frozen=True)
class StreetScene:
    """Geometry (metres) and texture seed of the street."""

    camera_height_m: float = 1.65
    half_width_m: float = 6.0
    backdrop_m: float = 80.0
    seed: int = 0
    texture_components: int = 5

    def _texture(self, surface: int, a: torch.Tensor, b: torch.Tensor,
                 footprint: torch.Tensor) -> torch.Tensor:
        """Return RGB ``[3,N]`` in [0,1] of a surface at coordinates a, b ``[N]`` (m).

        Value noise: per octave, pseudo-random lattice values (cell sizes 2 m down to 2^-(n-2)
        m) blended with a smoothstep. Unlike sums of sinusoids it has no periodic structure, so
        a match along an epipolar line is unique. ``footprint`` ``[N]`` is the pixel's size on
        the surface (m): octaves finer than it fade out (``exp(-2 pi^2 (sigma / cell)^2)``).
        """
        generator = torch.Generator().manual_seed(self.seed * 1000 + surface)
        base = 0.3 + 0.4 * torch.rand(3, generator=generator, dtype=torch.float64)
        tint = 0.6 + 0.8 * torch.rand(self.texture_components, 3, generator=generator,
                                      dtype=torch.float64)
        salt = torch.randint(0, 2 ** 20, (self.texture_components,), generator=generator)
        a, b = a.to(torch.float64), b.to(torch.float64)
        out = base[:, None].expand(3, a.numel()).clone()
        for octave in range(self.texture_components):
            cell = 2.0 * 0.5 ** octave
            attenuation = torch.exp(-2.0 * math.pi ** 2 * (footprint / (2.0 * cell)) ** 2)
            noise = _value_noise(a / cell, b / cell, int(salt[octave])) - 0.5
            amplitude = 0.45 * 0.8 ** octave
            out += (amplitude * attenuation * noise)[None, :] * tint[octave][:, None]
        return out.clamp(0.0, 1.0)

    def render(self, intrinsics: Intrinsics,
               world_T_camera: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Render the view of a camera at ``world_T_camera`` ``[4,4]`` (m).

        Returns:
            ``(image [3,H,W] float32 RGB in [0,1], depth [1,H,W] float32 z-depth in m)``.
            Depth is capped by the backdrop plane, so every pixel has a finite depth.

        """
        world_T_camera = world_T_camera.to(torch.float64)
        k = intrinsics.batch_matrix(1, torch.float64)
        ones = torch.ones(1, 1, intrinsics.height, intrinsics.width, dtype=torch.float64)
        rays_camera = backproject(ones, k)[0]  # [3,N], z = 1: ray parameter = camera depth
        rotation, origin = world_T_camera[:3, :3], world_T_camera[:3, 3]
        rays = rotation @ rays_camera
        inf = torch.full_like(rays[0], float('inf'))
        # (axis, plane offset) of the ground, left facade, right facade and backdrop.
        planes = [(1, self.camera_height_m), (0, -self.half_width_m), (0, self.half_width_m),
                  (2, self.backdrop_m)]
        hits = []
        for axis, offset in planes:
            direction = rays[axis]
            safe = torch.where(direction.abs() > 1e-12, direction, torch.ones_like(direction))
            t = (offset - origin[axis]) / safe
            hits.append(torch.where((direction.abs() > 1e-12) & (t > 1e-6), t, inf))
        hits = torch.stack(hits)
        depth, surface = hits.min(dim=0)
        points = origin[:, None] + depth[None] * rays
        image = torch.zeros(3, depth.numel(), dtype=torch.float64)
        # Pixel footprint on the surface: distance / focal length, stretched by the incidence.
        normal_axis = torch.tensor([1, 0, 0, 2])[surface]
        ray_norm = rays.norm(dim=0)
        cos_incidence = (rays.gather(0, normal_axis[None])[0].abs() / ray_norm).clamp_min(0.05)
        focal = math.sqrt(intrinsics.fx * intrinsics.fy)
        footprint = depth * ray_norm / focal / cos_incidence
        coordinates = {0: (0, 2), 1: (2, 1), 2: (2, 1), 3: (0, 1)}
        for index, (first, second) in coordinates.items():
            mask = surface == index
            if mask.any():
                image[:, mask] = self._texture(index, points[first, mask], points[second, mask],
                                               footprint[mask])
        shape = (intrinsics.height, intrinsics.width)
        return image.reshape(3, *shape).float(), depth.reshape(1, *shape).float()


def _lattice(i: torch.Tensor, j: torch.Tensor, salt: int) -> torch.Tensor:
    """Return pseudo-random values in [0,1) for integer lattice points (i, j) (int64)."""
    h = (i * 73856093) ^ (j * 19349663) ^ (salt * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFF).to(torch.float64) / 65536.0


def _value_noise(x: torch.Tensor, y: torch.Tensor, salt: int) -> torch.Tensor:
    """Return smooth value noise in [0,1] at continuous lattice coordinates x, y ``[N]``."""
    i, j = torch.floor(x), torch.floor(y)
    fx, fy = x - i, y - j
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    i, j = i.to(torch.int64), j.to(torch.int64)
    top = _lattice(i, j, salt) * (1 - sx) + _lattice(i + 1, j, salt) * sx
    bottom = _lattice(i, j + 1, salt) * (1 - sx) + _lattice(i + 1, j + 1, salt) * sx
    return top * (1 - sy) + bottom * sy
