"""A procedural town along one road: centreline, road ribbon, buildings, poles, parked cars.

Town frame: x, y horizontal, z up (metres); the road starts at the origin heading along +x.
The road's centreline is the path of the ego camera (the centre of its lane); it is built from
straights and turns (arcs entered and left through clothoid ramps, curvature linear in arc
length), with a smooth height profile (a sum of two sinusoids whose steepest grade is bounded).
``s`` is the horizontal arc length along it (m), ``lateral`` the offset to its left (m).

Everything solid is triangles (:mod:`tcsfm_ros.data.raycast` casts them): the road ribbon is a
strip of sections across the centreline (verge, pavement, kerb, carriageway, kerb, pavement,
verge), two triangles per band between consecutive sections, so it is watertight and exactly
planar piecewise; buildings and cars are boxes oriented with the road where they stand; poles
are 8-sided prisms. Each triangle carries the id of the object it belongs to (its material),
per-vertex texture coordinates in metres and an outward normal.
"""

from dataclasses import dataclass, field
import math
from typing import List, Tuple

import numpy as np

from tcsfm_ros.data.synthetic.shading import Material, MaterialTable

_GRID_M = 0.25  # spacing (m) of the centreline samples


@dataclass(frozen=True)
class TownConfig:
    """Ranges the town's layout is drawn from (lengths in m, angles in degrees)."""

    lane_width_m: Tuple[float, float] = (3.0, 3.6)
    parking_width_m: float = 2.0
    pavement_width_m: Tuple[float, float] = (2.0, 4.0)
    kerb_height_m: float = 0.12
    verge_m: float = 60.0             # how far the ground reaches beside the road
    straight_m: Tuple[float, float] = (30.0, 140.0)
    turn_deg: Tuple[float, float] = (25.0, 90.0)
    turn_radius_m: Tuple[float, float] = (20.0, 70.0)
    clothoid_m: float = 12.0          # length of the curvature ramps into and out of turns
    max_grade: float = 0.06           # steepest slope (rise / run) of the height profile
    hill_amplitude_m: Tuple[float, float] = (1.0, 6.0)
    building_width_m: Tuple[float, float] = (8.0, 28.0)
    building_depth_m: Tuple[float, float] = (8.0, 18.0)
    building_height_m: Tuple[float, float] = (5.0, 24.0)
    building_gap_m: Tuple[float, float] = (0.0, 9.0)
    setback_m: Tuple[float, float] = (0.0, 3.0)
    pole_spacing_m: Tuple[float, float] = (14.0, 35.0)
    parked_car_probability: float = 0.55


class Road:
    """The centreline and height profile, sampled every 0.25 m of ``s`` from 0 to ``length``."""

    def __init__(self, length_m: float, config: TownConfig, rng: np.random.Generator):
        """Draw the straights, turns and hills of a road at least ``length_m`` long."""
        self.s = np.arange(0.0, length_m + 1.0, _GRID_M)
        self._windowed = {}
        curvature = np.zeros_like(self.s)
        position, heading = 0.0, 0.0
        position += rng.uniform(60.0, 120.0)  # the sequence starts on a straight
        while position < self.s[-1]:
            angle = math.radians(rng.uniform(*config.turn_deg))
            # Turn back towards the initial heading when far from it, so the road never loops.
            sign = -np.sign(heading) if abs(heading) > math.radians(50) else rng.choice([-1, 1])
            radius = rng.uniform(*config.turn_radius_m)
            kappa = sign / radius
            ramp = config.clothoid_m
            arc = max(angle * radius - ramp, 0.0)
            # Curvature: ramp up, hold, ramp down (turning angle = kappa * (arc + ramp)).
            knots = np.array([position, position + ramp, position + ramp + arc,
                              position + 2 * ramp + arc])
            curvature += np.interp(self.s, knots, [0.0, kappa, kappa, 0.0], left=0.0, right=0.0)
            heading += kappa * (arc + ramp)
            position = knots[-1] + rng.uniform(*config.straight_m)
        self.curvature = curvature
        self.heading = _cumulative(curvature)
        self.x = _cumulative(np.cos(self.heading))
        self.y = _cumulative(np.sin(self.heading))
        # Height: two sinusoids, scaled so the steepest grade is at most max_grade.
        amplitude = rng.uniform(*config.hill_amplitude_m) * np.array([1.0, rng.uniform(0, 0.4)])
        wavelength = np.array([rng.uniform(250, 600), rng.uniform(80, 200)])
        phase = rng.uniform(0, 2 * math.pi, 2)
        omega = 2 * math.pi / wavelength
        steepest = float((amplitude * omega).sum())
        amplitude *= min(1.0, config.max_grade / steepest)
        angle = omega[None] * self.s[:, None] + phase[None]
        self.z = (amplitude * (np.sin(angle) - np.sin(phase))).sum(1)
        self.grade = (amplitude * omega * np.cos(angle)).sum(1)

    @property
    def length(self) -> float:
        """Return how long (m) the road is."""
        return float(self.s[-1])

    def at(self, s):
        """Return ``(x, y, heading (rad), z, grade, curvature (1/m))`` at arc length(s) ``s``."""
        return tuple(np.interp(s, self.s, values) for values in
                     (self.x, self.y, self.heading, self.z, self.grade, self.curvature))

    def max_curvature(self, s, window_m: float):
        """Return the largest ``|curvature|`` within ``window_m`` of arc length(s) ``s``."""
        radius = int(round(window_m / _GRID_M))
        windows = self._windowed.get(radius)
        if windows is None:
            padded = np.pad(np.abs(self.curvature), radius, mode='edge')
            windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1).max(1)
            self._windowed[radius] = windows
        return np.interp(s, self.s, windows)

    def nearest_distance(self, x: np.ndarray, y: np.ndarray, s_hint: float,
                         window_m: float = 120.0) -> np.ndarray:
        """Return the horizontal distance (m) of points to the centreline near ``s_hint``."""
        mask = np.abs(self.s - s_hint) < window_m
        dx = x.reshape(-1, 1) - self.x[mask][None]
        dy = y.reshape(-1, 1) - self.y[mask][None]
        return np.sqrt((dx * dx + dy * dy).min(1)).reshape(x.shape)


def _cumulative(values: np.ndarray) -> np.ndarray:
    """Return the trapezoidal running integral over the 0.25 m grid, starting at 0."""
    return np.concatenate([[0.0], np.cumsum((values[1:] + values[:-1]) * 0.5 * _GRID_M)])


@dataclass
class Mesh:
    """Triangles with their attributes (town frame, m)."""

    triangles: List[np.ndarray] = field(default_factory=list)  # [n,3,3]
    uv: List[np.ndarray] = field(default_factory=list)         # [n,3,2] texture coordinates
    objects: List[np.ndarray] = field(default_factory=list)    # [n] object (material) ids
    normals: List[np.ndarray] = field(default_factory=list)    # [n,3] outward unit normals

    def add(self, triangles, uv, obj, normals):
        """Append triangles ``[n,3,3]``, uv ``[n,3,2]``, one object id, normals ``[n,3]``."""
        triangles = np.asarray(triangles, dtype=np.float64)
        self.triangles.append(triangles)
        self.uv.append(np.asarray(uv, dtype=np.float64))
        self.objects.append(np.full(len(triangles), obj, dtype=np.int64))
        self.normals.append(np.asarray(normals, dtype=np.float64).reshape(-1, 3))

    def arrays(self):
        """Return ``(triangles, uv, objects, normals)`` concatenated."""
        if not self.triangles:
            return (np.zeros((0, 3, 3)), np.zeros((0, 3, 2)), np.zeros(0, np.int64),
                    np.zeros((0, 3)))
        return (np.concatenate(self.triangles), np.concatenate(self.uv),
                np.concatenate(self.objects), np.concatenate(self.normals))


def box_mesh(centre, heading: float, size, z_reference: float):
    """Return ``(triangles [10,3,3], uv [10,3,2], normals [10,3])`` of a box without a floor.

    ``centre`` is ``(x, y, z_bottom)``, ``size`` ``(length along heading, width, height)``.
    Side faces are textured by (distance along the face, height above ``z_reference``), the
    roof by its own horizontal coordinates.
    """
    length, width, height = size
    forward = np.array([math.cos(heading), math.sin(heading), 0.0])
    left = np.array([-math.sin(heading), math.cos(heading), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    base = np.asarray(centre, dtype=np.float64)
    corner = base - 0.5 * length * forward - 0.5 * width * left  # rear right, bottom
    rear_left = corner + width * left
    front_right = corner + length * forward
    front_left = front_right + width * left
    faces = [  # (origin, along, extent along, normal)
        (front_right, left, width, forward),
        (front_left, -forward, length, left),
        (rear_left, -left, width, -forward),
        (corner, forward, length, -left),
    ]
    triangles, uv, normals = [], [], []
    drop = base[2] - z_reference
    for origin, along, extent, normal in faces:
        quad_points = [origin, origin + extent * along, origin + extent * along + height * up,
                       origin + height * up]
        quad_uv = [(0.0, drop), (extent, drop), (extent, drop + height), (0.0, drop + height)]
        for a, b, c in ((0, 1, 2), (0, 2, 3)):
            triangles.append([quad_points[a], quad_points[b], quad_points[c]])
            uv.append([quad_uv[a], quad_uv[b], quad_uv[c]])
            normals.append(normal)
    roof = [corner + height * up, front_right + height * up, front_left + height * up,
            rear_left + height * up]
    roof_uv = [(0.0, 0.0), (length, 0.0), (length, width), (0.0, width)]
    for a, b, c in ((0, 1, 2), (0, 2, 3)):
        triangles.append([roof[a], roof[b], roof[c]])
        uv.append([roof_uv[a], roof_uv[b], roof_uv[c]])
        normals.append(up)
    return np.array(triangles), np.array(uv), np.array(normals)


def pole_mesh(x: float, y: float, z_bottom: float, radius: float, height: float, sides=8):
    """Return ``(triangles, uv, normals)`` of a vertical ``sides``-sided prism (no caps)."""
    angles = np.linspace(0.0, 2 * math.pi, sides + 1)
    triangles, uv, normals = [], [], []
    for i in range(sides):
        a0, a1 = angles[i], angles[i + 1]
        p0 = np.array([x + radius * math.cos(a0), y + radius * math.sin(a0), z_bottom])
        p1 = np.array([x + radius * math.cos(a1), y + radius * math.sin(a1), z_bottom])
        top = np.array([0.0, 0.0, height])
        u0, u1 = radius * a0, radius * a1
        mid = 0.5 * (a0 + a1)
        normal = np.array([math.cos(mid), math.sin(mid), 0.0])
        triangles += [[p0, p1, p1 + top], [p0, p1 + top, p0 + top]]
        uv += [[(u0, 0.0), (u1, 0.0), (u1, height)], [(u0, 0.0), (u1, height), (u0, height)]]
        normals += [normal, normal]
    return np.array(triangles), np.array(uv), np.array(normals)


class Town:
    """The static world of one seed: the road, its ribbon mesh and the objects along it.

    Attributes:
        road: the :class:`Road`.
        materials: the :class:`MaterialTable` (object id -> material).
        triangles, uv, objects, normals: the static mesh (see :class:`Mesh`), numpy arrays.
        noise_uv: ``[T,3,2]`` noise-lattice coordinates of the vertices.
        road_half_width_m: lateral extent of the carriageway either side of the centreline.
        lane_width_m: width of the ego lane (and of the lanes beside it).

    """

    ROAD, KERB, PAVEMENT, VERGE = 0, 1, 2, 3

    def __init__(self, length_m: float, config: TownConfig, rng: np.random.Generator,
                 materials: MaterialTable):
        """Build the road ribbon and place buildings, poles and parked cars along ``length_m``."""
        self.config = config
        self.materials = materials
        self.road = Road(length_m, config, rng)
        self.lane_width_m = float(rng.uniform(*config.lane_width_m))
        self.road_half_width_m = 1.5 * self.lane_width_m + config.parking_width_m
        self.pavement_width_m = float(rng.uniform(*config.pavement_width_m))
        if len(materials):
            raise ValueError('a town needs an empty material table')
        for kind in ('road', 'kerb', 'pavement', 'verge'):  # ids ROAD, KERB, PAVEMENT, VERGE
            materials.add(Material.draw(kind, rng, lane_width_m=self.lane_width_m,
                                        road_half_width_m=self.road_half_width_m))
        mesh = Mesh()
        self._sections = self._ribbon(mesh)
        self._buildings(mesh, rng)
        self._street_furniture(mesh, rng)
        self.triangles, self.uv, self.objects, self.normals = mesh.arrays()
        self.noise_uv = materials.noise_coordinates(self.uv, self.objects)
        self.centroids = self.triangles.mean(1)
        self.radii = np.linalg.norm(self.triangles - self.centroids[:, None], axis=2).max(1)

    # The road ribbon -------------------------------------------------------------------------

    def _ribbon(self, mesh: Mesh):
        """Add the ribbon's triangles; return the section arc lengths and carriageway corners."""
        config, road = self.config, self.road
        half, kerb = self.road_half_width_m, config.kerb_height_m
        outer = half + self.pavement_width_m
        sections = [0.0]
        while sections[-1] < road.length - 1.0:
            kappa = float(road.max_curvature(sections[-1], 6.0))
            sections.append(min(sections[-1] + float(np.clip(0.04 / max(kappa, 1e-9), 0.5, 6.0)),
                                road.length))
        s = np.array(sections)
        x, y, heading, z, _, _ = road.at(s)
        kappa = road.max_curvature(s, 15.0)
        # The verge on the inside of a turn stops short of the turn's centre, so neighbouring
        # sections never cross.
        reach = np.minimum(config.verge_m, np.maximum(0.8 / np.maximum(kappa, 1e-9), outer + 1))
        signed = np.interp(s, road.s, road.curvature)
        left_reach = np.where(signed > 0, reach, config.verge_m)
        right_reach = np.where(signed < 0, reach, config.verge_m)
        count = len(s)
        lateral = np.stack([left_reach, np.full(count, outer), np.full(count, half),
                            np.full(count, half), np.full(count, -half), np.full(count, -half),
                            np.full(count, -outer), -right_reach], 1)  # [K,8]
        lift = np.array([kerb, kerb, kerb, 0.0, 0.0, kerb, kerb, kerb])
        # Texture coordinate across the ribbon: lateral offset, plus the kerb's height outward.
        across = lateral + np.sign(lateral) * np.where(np.abs(lateral) > half, kerb, 0.0)
        across[:, 2] = half + kerb
        across[:, 5] = -half - kerb
        left = np.stack([-np.sin(heading), np.cos(heading)], 1)
        points = np.empty((count, 8, 3))
        points[..., 0] = x[:, None] + lateral * left[:, None, 0]
        points[..., 1] = y[:, None] + lateral * left[:, None, 1]
        points[..., 2] = z[:, None] + lift[None]
        objects = [self.VERGE, self.PAVEMENT, self.KERB, self.ROAD, self.KERB, self.PAVEMENT,
                   self.VERGE]
        for band, obj in enumerate(objects):
            a, b = points[:-1, band], points[:-1, band + 1]
            c, d = points[1:, band + 1], points[1:, band]
            uv_a = np.stack([across[:-1, band], s[:-1]], 1)
            uv_b = np.stack([across[:-1, band + 1], s[:-1]], 1)
            uv_c = np.stack([across[1:, band + 1], s[1:]], 1)
            uv_d = np.stack([across[1:, band], s[1:]], 1)
            triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
            uv = np.concatenate([np.stack([uv_a, uv_b, uv_c], 1), np.stack([uv_a, uv_c, uv_d], 1)])
            normals = np.cross(triangles[:, 1] - triangles[:, 0],
                               triangles[:, 2] - triangles[:, 0])
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            if obj == self.KERB:  # kerb faces point towards the carriageway
                towards = np.sign(-lateral[:-1, band])
                facing = np.concatenate([towards, towards])
                horizontal = (normals[:, 0] * np.concatenate([left[:-1, 0], left[:-1, 0]])
                              + normals[:, 1] * np.concatenate([left[:-1, 1], left[:-1, 1]]))
                normals *= np.where(horizontal * facing < 0, -1.0, 1.0)[:, None]
            else:
                normals *= np.where(normals[:, 2] < 0, -1.0, 1.0)[:, None]
            mesh.add(triangles, uv, obj, normals)
        return s, points[:, 3], points[:, 4]

    def road_height(self, x: float, y: float, s: float) -> float:
        """Return the z (m) of the carriageway mesh at horizontal point ``(x, y)`` near ``s``."""
        sections, left_points, right_points = self._sections
        k = int(np.clip(np.searchsorted(sections, s, side='right') - 1, 0, len(sections) - 2))
        best = None
        for index in (k, k - 1, k + 1):
            if not 0 <= index < len(sections) - 1:
                continue
            a, b = left_points[index], right_points[index]
            c, d = right_points[index + 1], left_points[index + 1]
            for p, q, r in ((a, b, c), (a, c, d)):
                weights = _barycentric_2d(np.array([x, y]), p[:2], q[:2], r[:2])
                score = weights.min()
                if best is None or score > best[0]:
                    best = (score, float(weights @ np.array([p[2], q[2], r[2]])))
        return best[1]

    # Objects ---------------------------------------------------------------------------------

    def _clear_of_road(self, footprint_xy: np.ndarray, s: float, clearance: float) -> bool:
        """Whether every footprint point is at least ``clearance`` (m) from the centreline."""
        distance = self.road.nearest_distance(footprint_xy[:, 0], footprint_xy[:, 1], s)
        return bool(distance.min() >= clearance)

    def _buildings(self, mesh: Mesh, rng: np.random.Generator):
        """Place facades (boxes) along both sides, in rows with gaps, clear of the pavement."""
        config, road = self.config, self.road
        front = self.road_half_width_m + self.pavement_width_m
        for side in (1.0, -1.0):
            for row, (offset, tall) in enumerate(((0.0, 1.0), (22.0, 1.6))):
                s = float(rng.uniform(0.0, 10.0))
                while s < road.length - 30.0:
                    width = float(rng.uniform(*config.building_width_m))
                    depth = float(rng.uniform(*config.building_depth_m))
                    height = float(rng.uniform(*config.building_height_m)) * tall
                    setback = float(rng.uniform(*config.setback_m)) + offset
                    centre_s = s + 0.5 * width
                    x, y, heading, z, _, _ = road.at(centre_s)
                    lateral = side * (front + setback + 0.5 * depth)
                    cx = float(x - math.sin(heading) * lateral)
                    cy = float(y + math.cos(heading) * lateral)
                    outline = _rectangle_outline(cx, cy, float(heading), width, depth)
                    keep = row == 0 or rng.uniform() < 0.7
                    if keep and self._clear_of_road(outline, centre_s, front + 0.3):
                        obj = self.materials.add(Material.draw('facade', rng))
                        triangles, uv, normals = box_mesh(
                            (cx, cy, float(z) - 3.0), float(heading),
                            (width, depth, height + 3.0), float(z))
                        mesh.add(triangles, uv, obj, normals)
                    s += width + float(rng.uniform(*config.building_gap_m))

    def _street_furniture(self, mesh: Mesh, rng: np.random.Generator):
        """Place poles on the pavements and parked cars (boxes) in the parking lanes."""
        config, road = self.config, self.road
        half = self.road_half_width_m
        pole_material = self.materials.add(Material.draw('pole', rng))
        for side in (1.0, -1.0):
            s = float(rng.uniform(0.0, 20.0))
            while s < road.length:
                x, y, heading, z, _, _ = road.at(s)
                lateral = side * (half + 0.5)
                px = float(x - math.sin(heading) * lateral)
                py = float(y + math.cos(heading) * lateral)
                radius, height = float(rng.uniform(0.08, 0.16)), float(rng.uniform(5.0, 9.0))
                if self._clear_of_road(np.array([[px, py]]), s, half + 0.2):
                    triangles, uv, normals = pole_mesh(px, py, float(z), radius, height)
                    mesh.add(triangles, uv, pole_material, normals)
                s += float(rng.uniform(*config.pole_spacing_m))
            s = float(rng.uniform(0.0, 8.0))
            while s < road.length:
                length = float(rng.uniform(3.8, 4.9))
                centre = s + 0.5 * length
                if (rng.uniform() < config.parked_car_probability
                        and road.max_curvature(centre, 8.0) < 1.0 / 120.0):
                    width = float(rng.uniform(1.65, 1.9))
                    x, y, heading, z, _, _ = road.at(centre)
                    lateral = side * (half - 0.5 * config.parking_width_m)
                    cx = float(x - math.sin(heading) * lateral)
                    cy = float(y + math.cos(heading) * lateral)
                    obj = self.materials.add(Material.draw('car', rng))
                    triangles, uv, normals = box_mesh(
                        (cx, cy, float(z) - 0.1), float(heading),
                        (length, width, float(rng.uniform(1.35, 1.65)) + 0.1), float(z))
                    mesh.add(triangles, uv, obj, normals)
                s += length + float(rng.uniform(0.6, 6.0))


def _rectangle_outline(cx, cy, heading, length, width, samples=6) -> np.ndarray:
    """Return points ``[n,2]`` along the outline of an oriented rectangle."""
    t = np.linspace(-0.5, 0.5, samples)
    along = np.concatenate([t, t, np.full(samples, -0.5), np.full(samples, 0.5)]) * length
    across = np.concatenate([np.full(samples, -0.5), np.full(samples, 0.5), t, t]) * width
    c, s = math.cos(heading), math.sin(heading)
    return np.stack([cx + c * along - s * across, cy + s * along + c * across], 1)


def _barycentric_2d(point, a, b, c) -> np.ndarray:
    """Return the barycentric coordinates ``[3]`` of a 2-D point in triangle ``(a, b, c)``."""
    matrix = np.array([[a[0] - c[0], b[0] - c[0]], [a[1] - c[1], b[1] - c[1]]])
    w0, w1 = np.linalg.solve(matrix, point - c)
    return np.array([w0, w1, 1.0 - w0 - w1])
