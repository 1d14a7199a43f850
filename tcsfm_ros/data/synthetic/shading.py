"""Materials of the procedural town: prefiltered value noise and stripe/grid patterns.

A surface point is shaded from its object's material, its texture coordinates ``(u, v)`` (m,
fixed to the surface, so texture moves with the surface and is the same from every viewpoint)
and the pixel's footprint on the surface (m). Everything a pixel cannot resolve fades out
instead of aliasing, as in :mod:`tcsfm_ros.data.street`:

* value noise, ``OCTAVES`` octaves from the material's cell size down by halves; octave cell
  ``c`` is attenuated by ``exp(-2 pi^2 (footprint / (2 c))^2)``. The lattice values come from
  one seeded ``257 x 257`` table (wrapped), each object reading it at its own random offset
  (folded into per-vertex noise coordinates ``uv / cell + offset``), and are blended with a
  smoothstep (the table is bilinearly sampled at smoothstep-warped coordinates, which is
  exactly smoothstep value noise). Even and odd octaves get their own colour tint.
* up to two pattern layers (lane markings, paving joints, windows, floor bands): the product
  of two periodic boxes, in u and in v, each convolved in closed form with a Gaussian of
  standard deviation ``footprint / 2`` (a difference of two erfs) and faded to its duty cycle
  as that width approaches the period.

The shade is Lambertian under the town's sun (no cast shadows): it depends only on the surface
normal, so it too is the same from every viewpoint. The sky is a function of the viewing
direction only (it is infinitely far).
"""

from dataclasses import dataclass, field
import math
from typing import List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F

OCTAVES = 5
_TABLE = 256
_LAYER_FIELDS = 11  # period_u, centre_u, width_u, period_v, centre_v, width_v, rgb, strength,
#                     invert
_SOLID = (1.0, 0.0, 1.0)  # a box as wide as its period: always inside
# Where each octave reads the noise table (lattice cells), so octaves are unrelated.
_SHIFTS = torch.tensor([[0.0, 0.0], [71.3, 13.9], [29.7, 181.1], [143.9, 97.3], [211.1, 47.9]])


@dataclass(frozen=True)
class Layer:
    """A pattern: where ``box_u(u) * box_v(v)`` (or its complement) is 1, mix in ``colour``.

    Each box is ``(period, centre, width)`` in m: boxes of ``width`` centred on ``centre +
    k * period``; a width equal to the period is always inside.
    """

    box_u: Tuple[float, float, float]
    box_v: Tuple[float, float, float]
    colour: Tuple[float, float, float]
    strength: float = 1.0
    invert: bool = False

    def packed(self) -> List[float]:
        """Return the layer as its 11 packed numbers."""
        return [*self.box_u, *self.box_v, *self.colour, self.strength, float(self.invert)]


@dataclass(frozen=True)
class Material:
    """Colour (RGB in [0,1]), noise amplitude and coarsest cell (m), tints, offsets, layers."""

    base: Tuple[float, float, float]
    noise_amplitude: float
    cell_m: float
    tint: np.ndarray = field(repr=False)      # [2,3] colour of the even and odd octaves
    offset: np.ndarray = field(repr=False)    # [2] where the object reads the noise table
    layers: Tuple[Layer, ...] = ()

    @staticmethod
    def draw(kind: str, rng: np.random.Generator, lane_width_m: float = 3.5,
             road_half_width_m: float = 7.0) -> 'Material':
        """Draw a material of ``kind`` (road, kerb, pavement, verge, facade, pole, car)."""
        tint = rng.uniform(0.6, 1.4, (2, 3))
        offset = rng.uniform(0, _TABLE, 2)
        grey = float(rng.uniform(0.25, 0.36))
        layers: Tuple[Layer, ...] = ()
        if kind == 'road':
            base = (grey, grey, grey * 1.05)
            amplitude, cell = 0.6, 1.0
            white = (0.88, 0.88, 0.85)
            dash = float(rng.uniform(8.0, 12.0))
            edge = road_half_width_m - 0.3
            layers = (Layer((lane_width_m, 0.5 * lane_width_m, 0.13), (dash, 0.0, 3.0), white),
                      Layer((2.0 * edge, edge, 0.16), _SOLID, white))
        elif kind == 'kerb':
            level = float(rng.uniform(0.55, 0.7))
            base, amplitude, cell = (level, level, level * 0.97), 0.3, 0.5
            layers = (Layer(_SOLID, (1.0, 0.5, 0.96), (0.25, 0.25, 0.25), 0.8, True),)
        elif kind == 'pavement':
            level = float(rng.uniform(0.45, 0.65))
            base = (level, level * float(rng.uniform(0.92, 1.0)), level * 0.9)
            amplitude, cell = 0.4, 1.0
            size = float(rng.uniform(0.4, 0.9))
            joint = (size, 0.5 * size, size - 0.04)
            layers = (Layer(joint, joint, (0.3, 0.3, 0.3), 0.7, True),)
        elif kind == 'verge':
            grass = rng.uniform() < 0.6
            base = ((0.28, 0.42, 0.18) if grass else (0.45, 0.38, 0.28))
            base = tuple(float(c * rng.uniform(0.85, 1.15)) for c in base)
            amplitude, cell = 0.9, 2.0
        elif kind == 'facade':
            palette = [(0.62, 0.30, 0.22), (0.80, 0.72, 0.58), (0.62, 0.62, 0.60),
                       (0.88, 0.86, 0.80), (0.50, 0.55, 0.62), (0.70, 0.55, 0.40),
                       (0.45, 0.40, 0.38)]
            base = tuple(float(c * rng.uniform(0.85, 1.1))
                         for c in palette[rng.integers(len(palette))])
            amplitude, cell = float(rng.uniform(0.3, 0.8)), float(rng.uniform(1.0, 3.0))
            period, floor = float(rng.uniform(2.4, 4.2)), float(rng.uniform(2.8, 3.6))
            glass = tuple(float(c * rng.uniform(0.6, 1.2)) for c in (0.16, 0.2, 0.26))
            window = Layer((period, 0.5 * period, period * float(rng.uniform(0.35, 0.65))),
                           (floor, float(rng.uniform(1.4, 1.8)), float(rng.uniform(1.1, 1.7))),
                           glass, 0.92)
            band = tuple(float(c * rng.uniform(0.7, 0.9)) for c in base)
            layers = (window, Layer(_SOLID, (floor, 0.0, 0.3), band, 0.6)) \
                if rng.uniform() < 0.5 else (window,)
        elif kind == 'pole':
            level = float(rng.uniform(0.2, 0.4))
            base, amplitude, cell = (level, level * 1.05, level), 0.2, 0.5
        elif kind == 'car':
            hue = rng.uniform(0.05, 0.9, 3)
            base = tuple(float(c) for c in hue)
            amplitude, cell = 0.15, 0.5
            layers = (Layer(_SOLID, (100.0, 1.2, 0.45), (0.1, 0.12, 0.15), 0.9),)
        else:
            raise ValueError(f'unknown material kind {kind!r}')
        return Material(base, amplitude, cell, tint, offset, layers)


class MaterialTable:
    """The materials of a town, indexed by object id, packed into tensors for the shader."""

    def __init__(self, seed: int):
        """Start an empty table whose noise lattice is drawn from ``seed``."""
        generator = torch.Generator().manual_seed(int(seed))
        table = torch.rand(_TABLE, _TABLE, generator=generator)
        self.noise = F.pad(table[None, None], (0, 1, 0, 1), mode='circular')  # [1,1,257,257]
        self._materials: List[Material] = []
        self._packed: Optional[dict] = None

    def __len__(self) -> int:
        """Return the number of materials."""
        return len(self._materials)

    def add(self, material: Material) -> int:
        """Append a material and return its object id."""
        self._materials.append(material)
        self._packed = None
        return len(self._materials) - 1

    def packed(self) -> torch.Tensor:
        """Return one float32 row per object (built once, rebuilt after an ``add``).

        Columns: base RGB (0:3), even and odd octave tints (3:9), noise amplitude (9), cell
        (10), the two pattern layers (11:22, 22:33; see :meth:`Layer.packed`).
        """
        if self._packed is None:
            rows = np.zeros((len(self), 11 + 2 * _LAYER_FIELDS), dtype=np.float32)
            for i, material in enumerate(self._materials):
                rows[i, 0:3] = material.base
                rows[i, 3:9] = material.tint.reshape(-1)
                rows[i, 9] = material.noise_amplitude
                rows[i, 10] = material.cell_m
                for j, layer in enumerate(material.layers):
                    rows[i, 11 + j * _LAYER_FIELDS:11 + (j + 1) * _LAYER_FIELDS] = layer.packed()
            self._packed = torch.from_numpy(rows)
        return self._packed

    def noise_coordinates(self, uv: np.ndarray, objects: np.ndarray) -> np.ndarray:
        """Return the noise-lattice coordinates ``[T,3,2]`` of vertices with ``uv`` (m)."""
        cell = np.array([m.cell_m for m in self._materials])[objects]
        offset = np.stack([m.offset for m in self._materials])[objects]
        return uv / cell[:, None, None] + offset[:, None]

    def value_noise(self, coordinates: torch.Tensor) -> torch.Tensor:
        """Return smoothstep value noise in [0,1] at lattice coordinates ``[..., N, 2]``."""
        wrapped = torch.remainder(coordinates, float(_TABLE))
        cell = torch.floor(wrapped)
        fraction = wrapped - cell
        warped = cell + fraction * fraction * (3.0 - 2.0 * fraction)
        grid = (warped * (2.0 / _TABLE) - 1.0).reshape(1, -1, coordinates.shape[-2], 2)
        noise = F.grid_sample(self.noise, grid, mode='bilinear', align_corners=True)
        return noise.reshape(coordinates.shape[:-1])

    def shade(self, row: torch.Tensor, uv: torch.Tensor, noise_uv: torch.Tensor,
              footprint: torch.Tensor, light: torch.Tensor) -> torch.Tensor:
        """Return RGB ``[3,N]`` in [0,1] of surface points.

        Every argument is laid out attribute-first, so each attribute is contiguous.

        Args:
            row: ``[33,N]`` the points' materials (the rows of :meth:`packed`, transposed).
            uv: ``[2,N]`` float32 texture coordinates (m).
            noise_uv: ``[2,N]`` float32 noise-lattice coordinates (see
                :meth:`noise_coordinates`).
            footprint: ``[N]`` the pixel's size on the surface (m).
            light: ``[N]`` Lambertian shade factor.

        """
        octave = torch.arange(OCTAVES, dtype=torch.float32)
        coordinates = noise_uv.T[None] * (2.0 ** octave)[:, None, None] + _SHIFTS[:, None]
        noise = self.value_noise(coordinates) - 0.5  # [O,N]
        relative = (footprint / row[10]) ** 2
        attenuation = torch.exp((-0.5 * math.pi ** 2 * 4.0 ** octave)[:, None] * relative[None])
        weighted = (0.9 * 0.8 ** octave)[:, None] * attenuation * noise
        even, odd = weighted[0::2].sum(0), weighted[1::2].sum(0)
        colour = row[0:3] * (1.0 + row[9] * (even * row[3:6] + odd * row[6:9]))  # [3,N]
        sigma = (0.5 * footprint).clamp_min(1e-4)
        for j in range(2):
            layer = row[11 + j * _LAYER_FIELDS:11 + (j + 1) * _LAYER_FIELDS]
            strength = layer[9]
            if not bool((strength > 0).any()):
                continue
            inside = _box(uv[0], layer[0], layer[1], layer[2], sigma) \
                * _box(uv[1], layer[3], layer[4], layer[5], sigma)
            inside = torch.where(layer[10] > 0.5, 1.0 - inside, inside)
            mix = strength * inside
            colour = colour * (1.0 - mix) + layer[6:9] * mix
        return (colour * light).clamp(0.0, 1.0)

    def sky(self, directions: torch.Tensor, horizon: torch.Tensor,
            zenith: torch.Tensor) -> torch.Tensor:
        """Return RGB ``[3,N]`` of the sky seen along town-frame ``directions`` ``[3,N]``."""
        unit = directions / (directions * directions).sum(0, keepdim=True).sqrt()
        height = ((unit[2] + 0.02) / 0.45).clamp(0.0, 1.0)
        colour = horizon[:, None] * (1.0 - height) + zenith[:, None] * height
        clouds = (unit[:2] / (unit[2].abs() + 0.25) * 2.0).T
        noise = self.value_noise(torch.stack([clouds, 2.0 * clouds + 37.0])) - 0.5  # [2,N]
        cover = noise[0] + 0.5 * noise[1]
        return (colour + 0.35 * height * cover.clamp_min(0.0)).clamp(0.0, 1.0)


def _box(x: torch.Tensor, period: torch.Tensor, centre: torch.Tensor, width: torch.Tensor,
         sigma: torch.Tensor) -> torch.Tensor:
    """Return periodic boxes evaluated at ``x``, prefiltered by a Gaussian of std ``sigma``."""
    period = period.clamp_min(1e-3)
    solid = width >= period
    offset = torch.remainder(x - centre + 0.5 * period, period) - 0.5 * period
    scale = 1.0 / (sigma * math.sqrt(2.0))
    value = 0.5 * (torch.erf((offset + 0.5 * width) * scale)
                   - torch.erf((offset - 0.5 * width) * scale))
    duty = (width / period).clamp(0.0, 1.0)
    fade = torch.exp(-2.0 * math.pi ** 2 * (sigma / period) ** 2)
    return torch.where(solid, torch.ones_like(value), duty + fade * (value - duty))
