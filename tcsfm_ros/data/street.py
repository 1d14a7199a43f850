"""A small analytic street scene: ground, two facades and a backdrop, ray cast exactly.

This is the fixture for exact tests and the overfit demo: every pixel's depth and every
camera pose are known exactly. Frames: the world frame is the first camera's optical frame
(x right, y down, z forward); the road is the plane ``y = camera_height_m``, the facades are
``x = -/+ half_width_m`` and the backdrop is ``z = backdrop_m`` (the depth cap); they are
triangles cast by :mod:`tcsfm_ros.data.raycast`, the ray caster of every rendered scene.
Textures are seeded value noise on each surface's own coordinates (metres), so they move with
the surfaces and are the same from every viewpoint. Each octave is analytically prefiltered
with a Gaussian as wide as the pixel's footprint on the surface (``exp(-2 pi^2 sigma^2 /
cell^2)``), so detail a pixel cannot resolve fades out instead of aliasing: that keeps the
rendering consistent between viewpoints, which exact view-synthesis tests need.
"""

from dataclasses import dataclass
import math
from typing import Tuple

import torch

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.raycast import cast, quad

_FAR = 1e4  # m: how far the ground and facades reach behind and above the camera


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

    def triangles(self) -> torch.Tensor:
        """Return the scene's surfaces as triangles ``[8,3,3]`` in the world frame (m).

        Two per surface, in the order ground, left facade, right facade, backdrop (surface
        ``i`` is triangles ``2i, 2i+1``). The ground and the facades reach ``_FAR`` behind and
        above the camera, which is as good as the unbounded planes for any camera in the street.
        """
        h, w, b = self.camera_height_m, self.half_width_m, self.backdrop_m

        def vector(x, y, z):
            return torch.tensor([x, y, z], dtype=torch.float64)

        return torch.cat([
            quad(vector(-w, h, -_FAR), vector(2 * w, 0, 0), vector(0, 0, b + _FAR)),
            quad(vector(-w, -_FAR, -_FAR), vector(0, h + _FAR, 0), vector(0, 0, b + _FAR)),
            quad(vector(w, -_FAR, -_FAR), vector(0, h + _FAR, 0), vector(0, 0, b + _FAR)),
            quad(vector(-w, -_FAR, b), vector(2 * w, 0, 0), vector(0, h + _FAR, 0))])

    def render(self, intrinsics: Intrinsics,
               world_T_camera: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Render the view of a camera at ``world_T_camera`` ``[4,4]`` (m).

        Returns:
            ``(image [3,H,W] float32 RGB in [0,1], depth [1,H,W] float32 z-depth in m)``.
            Depth is capped by the backdrop plane, so every pixel has a finite depth.

        """
        world_T_camera = world_T_camera.to(torch.float64)
        rotation, origin = world_T_camera[:3, :3], world_T_camera[:3, 3]
        triangles = (self.triangles() - origin) @ rotation  # camera frame: R^T (p - o)
        hits = cast(triangles, intrinsics, near=1e-6)
        missed = hits.triangle < 0
        surface = torch.where(missed, 3, hits.triangle // 2)
        depth = torch.where(missed, self.backdrop_m, hits.depth)
        rays = rotation @ hits.rays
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
