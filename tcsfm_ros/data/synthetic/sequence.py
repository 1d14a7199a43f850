"""A drive through a procedural town, rendered frame by frame with exact depth and poses.

The camera is KITTI-like: the KITTI odometry sequence 00 ``P0`` intrinsics (fx = fy = 718.856,
cx = 607.1928, cy = 185.2157 px on 1241 x 376) scaled to the output size with
:meth:`Intrinsics.scaled`, 10 frames per second, 1.65 m above the road. It follows the road's
centreline (the middle of the ego lane), level with the road: yaw = the road's heading, pitch =
its grade, no roll; the camera's centre is 1.65 m from the road surface along its own down axis
(so the ray straight down the optical y axis meets the road at 1.65 m). Its speed varies
between the configured bounds (0.3 to 1.5 m per frame at 10 Hz by default) with bounded
acceleration, slows for turns (lateral acceleration <= 2 m/s^2) and comes to full stops
(0 m per frame for a few frames) now and then.

Those are the defaults. Ranges (:mod:`tcsfm_ros.data.synthetic.mounting`) widen the world per
sequence, each drawn from the seed: a factor on the cruising speed (``speed_factor``), the
frame rate (``frame_rate_hz``: the drive is planned in m/s and sampled at that rate, so a lower
rate means more metres per frame), the camera's height, pitch and roll, and its horizontal field
of view (``hfov_deg``; the intrinsics follow). ``SyntheticSequence.mounting.base_T_camera``
is the camera in the vehicle base frame (REP-103, on the road under the camera).

Frames: the town frame is z up (see :mod:`tcsfm_ros.data.synthetic.town`); poses are given, as
KITTI's, as ``world_T_camera`` where the world frame is the first camera's optical frame (x
right, y down, z forward), so the first pose is the identity; ``town_T_world`` relates the two.

Depth is the exact z-depth (m) of the nearest surface. Nothing is drawn beyond the depth cap
(80 m by default): a pixel whose ray meets no surface nearer than the cap sees the sky, and its
depth is the cap. Optional independently moving objects (cars in the neighbouring lanes, with
their own speeds) are flagged per pixel by a mask.
"""

from dataclasses import dataclass, field
import math
from typing import Iterator, List, Optional, Tuple

import numpy as np
import torch

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.raycast import cast
from tcsfm_ros.data.synthetic.mounting import check_range, draw_mounting, RANGE_FIELDS
from tcsfm_ros.data.synthetic.shading import Material, MaterialTable
from tcsfm_ros.data.synthetic.town import box_mesh, Town, TownConfig

KITTI_00 = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376)
_ACCELERATION = 2.0   # m/s^2, speeding up
_BRAKING = 3.0        # m/s^2, slowing down (for turns and stops)
_LATERAL = 2.0        # m/s^2, most lateral acceleration in turns
_NEAR = 0.05          # m, nearest depth drawn


#: (length, width, height) ranges (m) of a tall moving vehicle: vans, lorries and buses, which
#: rise well above the horizon of a 1.65 m camera, unlike cars.
TALL_VEHICLE_SIZE_M = ((6.0, 12.0), (2.3, 2.55), (2.6, 4.0))


@dataclass(frozen=True)
class SyntheticConfig:
    """What to render (sizes in px, lengths in m, times in s).

    Attributes:
        frames: number of frames.
        width, height: image size; the intrinsics are KITTI 00's scaled to it.
        rate_hz: frame rate.
        speed_m_per_frame: bounds of the cruising speed; the camera is slower only while
            stopping, standing and starting again.
        stop_interval_m: distance between stops is drawn from this range.
        stop_frames: how many frames a stop lasts (at 0 m per frame) is drawn from this range.
        first_stop_m: distance driven before the first stop is drawn from this range.
        moving_objects: how many independently moving vehicles (0: none).
        tall_vehicle_share: the chance that a moving vehicle is a van, lorry or bus
            (:data:`TALL_VEHICLE_SIZE_M`) instead of a car; only drawn when above 0, so the
            scenes of a config without tall vehicles are the same as before it existed.
        camera_height_m: height of the camera above the road (m); a ``(low, high)`` pair
            is drawn per sequence, as are the other ranges below.
        speed_factor: factor on the cruising speed (m/s), a number or a pair (log-uniform).
        frame_rate_hz: the sequence's frame rate (None: ``rate_hz``); the drive keeps its
            speeds in m/s (``speed_m_per_frame`` at ``rate_hz``), so the motion per frame
            scales by ``rate_hz / frame_rate_hz``; a number or a pair (log-uniform).
        pitch_deg: the optical axis' tilt above the road (degrees, negative: looking down).
        roll_deg: the camera's turn about its optical axis (degrees, right-handed about z).
        hfov_deg: horizontal field of view (degrees) of a centred square-pixel pinhole
            camera; None: KITTI 00's intrinsics scaled to the image.
        depth_cap_m: depth of the sky; nothing farther is drawn.
        town: the town's layout ranges.

    """

    frames: int = 200
    width: int = 640
    height: int = 192
    rate_hz: float = 10.0
    speed_m_per_frame: Tuple[float, float] = (0.3, 1.5)
    stop_interval_m: Tuple[float, float] = (150.0, 450.0)
    stop_frames: Tuple[int, int] = (5, 20)
    first_stop_m: Tuple[float, float] = (60.0, 250.0)
    moving_objects: int = 0
    tall_vehicle_share: float = 0.0
    camera_height_m: float = 1.65
    depth_cap_m: float = 80.0
    town: TownConfig = field(default_factory=TownConfig)
    speed_factor: float = 1.0
    frame_rate_hz: Optional[float] = None
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    hfov_deg: Optional[float] = None

    def __post_init__(self):
        """Reject settings no sequence can have."""
        low, high = self.speed_m_per_frame
        if not 0.0 < low < high:
            raise ValueError(f'speed_m_per_frame must be 0 < low < high, got {low}, {high}')
        if self.frames < 1 or self.width < 8 or self.height < 8:
            raise ValueError('frames must be >= 1 and the image at least 8 x 8 px')
        if not self.depth_cap_m > _NEAR:
            raise ValueError(f'depth_cap_m must exceed {_NEAR} m')
        if not 0.0 <= self.tall_vehicle_share <= 1.0:
            raise ValueError(f'tall_vehicle_share must be in [0, 1], got '
                             f'{self.tall_vehicle_share}')
        if not self.rate_hz > 0.0:
            raise ValueError(f'rate_hz must be > 0, got {self.rate_hz}')
        for name in RANGE_FIELDS:
            object.__setattr__(self, name, check_range(name, getattr(self, name)))


@dataclass
class SyntheticFrame:
    """One rendered frame.

    Attributes:
        index: frame number (0-based).
        stamp: time (s) since the first frame.
        image: ``H x W x 3`` uint8 RGB.
        depth: ``H x W`` float32 z-depth (m); the sky holds the depth cap.
        moving: ``H x W`` bool, pixels that see an independently moving object.
        sky: ``H x W`` bool, pixels that see no surface nearer than the cap.
        world_T_camera: ``4 x 4`` float64 pose of the optical frame in the world frame (the
            first camera's optical frame), m.
        intrinsics: the camera.
        stopping: the camera is stopping, standing or starting (slower than the lower speed
            bound) between this frame and the next.

    """

    index: int
    stamp: float
    image: np.ndarray
    depth: np.ndarray
    moving: np.ndarray
    sky: np.ndarray
    world_T_camera: np.ndarray
    intrinsics: Intrinsics
    stopping: bool

    def as_frame(self):
        """Return the frame as the datasets' :class:`tcsfm_ros.data.frames.DatasetFrame`.

        The depth there follows the datasets' convention (0 = no measurement), so the sky
        becomes 0; the moving-object mask has no place there and is dropped.
        """
        from tcsfm_ros.data.frames import DatasetFrame
        return DatasetFrame(image=self.image, intrinsics=self.intrinsics,
                            stamp_ns=int(round(self.stamp * 1e9)),
                            world_T_camera=self.world_T_camera,
                            depth=np.where(self.sky, 0.0, self.depth).astype(np.float32),
                            name=f'{self.index:06d}')


@dataclass(frozen=True)
class MovingObject:
    """A car driving along the road at a constant speed.

    Attributes:
        obj: its object (material) id.
        s0: arc length (m) at frame 0.
        speed: m per frame along ``direction``.
        direction: +1 with the camera, -1 towards it.
        lateral: offset (m) to the left of the centreline.
        size: (length, width, height) m.

    """

    obj: int
    s0: float
    speed: float
    direction: int
    lateral: float
    size: Tuple[float, float, float]


def _pose(road, s: float, lateral: float = 0.0):
    """Return ``(x, y, heading, z, grade)`` of the centreline at ``s`` shifted by ``lateral``."""
    x, y, heading, z, grade, _ = road.at(s)
    return (float(x - math.sin(heading) * lateral), float(y + math.cos(heading) * lateral),
            float(heading), float(z), float(grade))


class SyntheticSequence:
    """A deterministic drive through the town of ``seed``; frames are rendered on demand.

    The trajectory (``town_T_camera``, ``world_T_camera``, ``stamps``, ``stopping``) is planned
    at construction and costs nothing to read; ``render(i)`` / ``seq[i]`` renders one frame and
    iterating streams them, so a long sequence never holds its frames in memory.
    """

    def __init__(self, seed: int = 0, config: SyntheticConfig = SyntheticConfig()):
        """Build the town of ``seed`` and plan the drive (no rendering yet)."""
        self.seed = int(seed)
        self.config = config
        self.mounting = draw_mounting(self.seed, config,
                                      KITTI_00.scaled(config.width, config.height))
        self.intrinsics = self.mounting.intrinsics
        rng = np.random.default_rng([self.seed, 20240611])
        self.materials = MaterialTable(self.seed)
        length = config.frames * self.mounting.speed_m_per_frame[1] + 160.0
        self.town = Town(length, config.town, rng, self.materials)
        sun_azimuth, sun_elevation = rng.uniform(0, 2 * math.pi), rng.uniform(0.5, 1.1)
        self.sun = np.array([math.cos(sun_azimuth) * math.cos(sun_elevation),
                             math.sin(sun_azimuth) * math.cos(sun_elevation),
                             math.sin(sun_elevation)])
        self.horizon = torch.tensor(rng.uniform([0.75, 0.78, 0.8], [0.9, 0.9, 0.95]),
                                    dtype=torch.float32)
        self.zenith = torch.tensor(rng.uniform([0.25, 0.4, 0.7], [0.45, 0.6, 0.9]),
                                   dtype=torch.float32)
        self._plan(rng)
        self.moving_objects = self._moving_objects(rng)
        self._static_light = self._light(self.town.normals)

    # Planning --------------------------------------------------------------------------------

    def _plan(self, rng: np.random.Generator):
        """Plan the speed along the road and the camera pose of every frame."""
        config, road, mounting = self.config, self.town.road, self.mounting
        dt = 1.0 / mounting.rate_hz
        low, high = (v * mounting.rate_hz for v in mounting.speed_m_per_frame)  # m/s
        cruise_low, cruise_high = low * 1.05, high * 0.97
        # Speed allowed by the turns, with room to brake for them.
        allowed = np.minimum(np.sqrt(_LATERAL / np.maximum(np.abs(road.curvature), 1e-9)),
                             cruise_high)
        step = road.s[1] - road.s[0]
        for i in range(len(allowed) - 2, -1, -1):
            allowed[i] = min(allowed[i], math.sqrt(allowed[i + 1] ** 2 + 2 * _BRAKING * step))
        s = 40.0
        stop = s + rng.uniform(*config.first_stop_m)
        hold = 0
        cruise = rng.uniform(cruise_low, cruise_high)
        next_change = int(rng.integers(60, 200))
        speed = min(cruise, float(np.interp(s, road.s, allowed)))
        positions, speeds = [], []
        for n in range(config.frames):
            positions.append(s)
            if n == next_change:
                cruise = rng.uniform(cruise_low, cruise_high)
                next_change += int(rng.integers(60, 200))
            if hold > 0:
                hold -= 1
                speed = 0.0
                if hold == 0:
                    stop = s + rng.uniform(*config.stop_interval_m)
            else:
                limit = min(cruise, float(np.interp(s, road.s, allowed)),
                            math.sqrt(2 * _BRAKING * max(stop - s, 0.0)))
                speed = max(min(speed + _ACCELERATION * dt, limit), 0.0)
                if s + speed * dt >= stop - 1e-9:
                    speed = (stop - s) / dt
                    hold = int(rng.integers(config.stop_frames[0], config.stop_frames[1] + 1))
            speeds.append(speed)
            s = s + speed * dt
        self.arc_length = np.array(positions)
        self.speed = np.array(speeds) * dt  # m per frame, from each frame to the next
        self.stopping = self.speed < mounting.speed_m_per_frame[0] * 1.02
        self.stamps = np.arange(config.frames) / mounting.rate_hz
        self.town_T_camera = np.stack([self._camera_pose(value) for value in self.arc_length])
        self.town_T_world = self.town_T_camera[0].copy()
        self.world_T_camera = np.linalg.inv(self.town_T_world)[None] @ self.town_T_camera
        self.world_T_camera[0] = np.eye(4)  # exactly, not up to rounding

    def _camera_pose(self, s: float) -> np.ndarray:
        """Return ``town_T_camera`` (4 x 4) of the camera at arc length ``s``."""
        x, y, heading, _, grade = _pose(self.town.road, s)
        ground = self.town.road_height(x, y, s)
        pitch = math.atan(grade)
        forward = np.array([math.cos(pitch) * math.cos(heading),
                            math.cos(pitch) * math.sin(heading), math.sin(pitch)])
        left = np.array([-math.sin(heading), math.cos(heading), 0.0])
        up = np.cross(forward, left)
        transform = np.eye(4)
        transform[:3, :3] = np.stack([-left, -up, forward], 1)  # optical x right, y down, z fwd
        if self.mounting.tilt is not None:  # town_R_base R_level Rx(pitch) Rz(roll)
            transform[:3, :3] = transform[:3, :3] @ self.mounting.tilt
        transform[:3, 3] = np.array([x, y, ground]) + self.mounting.camera_height_m * up
        return transform

    @property
    def base_T_camera(self) -> np.ndarray:
        """Return ``base_T_camera`` ``[4,4]`` (m): the camera in the vehicle base frame."""
        return self.mounting.base_T_camera

    def _moving_objects(self, rng: np.random.Generator) -> List[MovingObject]:
        """Draw the independently moving cars: ahead in the right lane, oncoming on the left."""
        objects = []
        lane = self.town.lane_width_m
        start = float(self.arc_length[0])
        factor = self.mounting.moving_speed_factor
        for i in range(self.config.moving_objects):
            material = self.materials.add(Material.draw('car', rng))
            size = (float(rng.uniform(3.8, 5.0)), float(rng.uniform(1.7, 2.0)),
                    float(rng.uniform(1.4, 2.2)))
            share = self.config.tall_vehicle_share
            if share > 0.0 and rng.uniform() < share:
                size = tuple(float(rng.uniform(*bounds)) for bounds in TALL_VEHICLE_SIZE_M)
            if i % 2 == 0:  # same direction, in the lane to the right, starting ahead
                s0, speed = float(rng.uniform(10.0, 30.0)), float(rng.uniform(0.4, 1.2))
                direction, lateral = 1, -lane
            else:  # oncoming, in the lane to the left
                s0, speed = float(rng.uniform(40.0, 90.0)), float(rng.uniform(0.5, 1.2))
                direction, lateral = -1, lane
            speed = speed if factor == 1.0 else speed * factor  # m per frame of this rate
            objects.append(MovingObject(material, start + s0, speed, direction, lateral, size))
        return objects

    # Rendering -------------------------------------------------------------------------------

    def __len__(self) -> int:
        """Return the number of frames."""
        return self.config.frames

    def __getitem__(self, index: int) -> SyntheticFrame:
        """Render frame ``index``."""
        return self.render(index)

    def __iter__(self) -> Iterator[SyntheticFrame]:
        """Render the frames one after the other."""
        for index in range(len(self)):
            yield self.render(index)

    def frames(self) -> Iterator:
        """Yield the frames as the datasets' :class:`tcsfm_ros.data.frames.DatasetFrame` (streaming).

        For a bag, :mod:`tcsfm_ros.data.synthetic.bag` streams them to ``write_bag`` instead.
        """
        for frame in self:
            yield frame.as_frame()

    def moving_mesh(self, index: int):
        """Return ``(triangles, uv, objects, normals)`` of the moving cars at frame ``index``."""
        parts = []
        for car in self.moving_objects:
            s = car.s0 + car.direction * car.speed * index
            if not 0.0 <= s <= self.town.road.length:
                continue
            x, y, heading, z, _ = _pose(self.town.road, s, car.lateral)
            heading += 0.0 if car.direction > 0 else math.pi
            triangles, uv, normals = box_mesh((x, y, z - 0.2), heading,
                                              (car.size[0], car.size[1], car.size[2] + 0.2), z)
            parts.append((triangles, uv, np.full(len(triangles), car.obj), normals))
        if not parts:
            return (np.zeros((0, 3, 3)), np.zeros((0, 3, 2)), np.zeros(0, np.int64),
                    np.zeros((0, 3)))
        return tuple(np.concatenate(p) for p in zip(*parts))

    def _light(self, normals: np.ndarray) -> np.ndarray:
        """Return the Lambertian shade ``[T]`` of surfaces with town-frame ``normals``."""
        return (0.55 + 0.45 * np.clip(normals @ self.sun, 0.0, None)).astype(np.float32)

    def render(self, index: int) -> SyntheticFrame:
        """Render frame ``index`` (negative counts from the end)."""
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f'frame {index} of a {len(self)}-frame sequence')
        image, depth, moving, sky = self.render_view(self.town_T_camera[index], self.intrinsics,
                                                     index)
        return SyntheticFrame(index, float(self.stamps[index]), image, depth, moving, sky,
                              self.world_T_camera[index].copy(), self.intrinsics,
                              bool(self.stopping[index]))

    def render_view(self, town_T_camera: np.ndarray, intrinsics: Intrinsics,
                    index: int = 0) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Render any camera ``town_T_camera`` (4 x 4, m) at the time of frame ``index``.

        Returns:
            ``(image H x W x 3 uint8 RGB, depth H x W float32 m, moving H x W bool,
            sky H x W bool)``.

        """
        town = self.town
        rotation, origin = town_T_camera[:3, :3], town_T_camera[:3, 3]
        cap = self.config.depth_cap_m
        # Cull: keep triangles that can lie in front of the camera and nearer than the cap.
        relative = town.centroids - origin
        forward = relative @ rotation[:, 2]
        lateral = np.abs(relative @ rotation[:, 0])
        spread = max(intrinsics.width / intrinsics.fx, intrinsics.height / intrinsics.fy)
        keep = ((forward + town.radii > _NEAR) & (forward - town.radii < cap)
                & (lateral - town.radii < spread * (forward + town.radii) + 1.0))
        # Every solid is closed as far as a camera above the ground can tell (boxes and poles
        # stand in the ground, the ribbon faces up): faces turned away from the camera are
        # hidden by its front faces.
        keep &= ((town.triangles[:, 0] - origin) * town.normals).sum(1) < 0
        keep = np.flatnonzero(keep)
        moving = self.moving_mesh(index)
        facing = ((moving[0][:, 0] - origin) * moving[3]).sum(1) < 0
        moving = tuple(part[facing] for part in moving)
        triangles = np.concatenate([town.triangles[keep], moving[0]])
        # Per-vertex texture (m) and noise-lattice coordinates, for one gather per pixel.
        coordinates = np.concatenate([
            np.concatenate([town.uv[keep], town.noise_uv[keep]], 2),
            np.concatenate([moving[1], self.materials.noise_coordinates(moving[1], moving[2])],
                           2)]).astype(np.float32)
        objects = np.concatenate([town.objects[keep], moving[2]])
        normals = np.concatenate([town.normals[keep], moving[3]])
        light = np.concatenate([self._static_light[keep], self._light(moving[3])])
        camera_triangles = torch.from_numpy(((triangles - origin) @ rotation).astype(np.float32))
        hits = cast(camera_triangles, intrinsics, near=_NEAR, far=cap)
        seen = hits.triangle >= 0
        # Shade every pixel as if it saw a surface (cheaper than selecting the seen ones),
        # gathering everything a pixel needs from its triangle in one go.
        tri = hits.triangle.clamp_min(0)
        rays = hits.rays  # [3,N] camera frame, z = 1
        if len(triangles):
            moving_ids = [car.obj for car in self.moving_objects]
            table = torch.from_numpy(np.concatenate([
                coordinates.reshape(-1, 12), (normals @ rotation).astype(np.float32),
                light[:, None], np.isin(objects, moving_ids)[:, None].astype(np.float32)], 1))
            table = torch.cat([table, self.materials.packed().index_select(
                0, torch.from_numpy(objects))], 1).T.contiguous()  # [17+33,T]
            gathered = table.index_select(1, tri)  # [50,N], one attribute per row
            bary = hits.barycentric.T.contiguous()  # [3,N]
            corners = gathered[:12].reshape(3, 4, -1)
            point = bary[0] * corners[0] + bary[1] * corners[1] + bary[2] * corners[2]  # [4,N]
            ray_norm = (rays * rays).sum(0).sqrt()
            normal = gathered[12:15]
            cosine = normal[0] * rays[0] + normal[1] * rays[1] + normal[2]
            cos_incidence = (cosine.abs() / ray_norm).clamp_min(0.05)
            focal = math.sqrt(intrinsics.fx * intrinsics.fy)
            depth = torch.where(seen, hits.depth, 1.0)
            footprint = depth * ray_norm / focal / cos_incidence
            colour = self.materials.shade(gathered[17:], point[:2], point[2:], footprint,
                                          gathered[15])
            moving_mask = seen & (gathered[16] > 0.5)
        else:
            colour = torch.zeros(3, rays.shape[1])
            moving_mask = torch.zeros(rays.shape[1], dtype=torch.bool)
        sky = ~seen
        if bool(sky.any()):
            directions = torch.from_numpy(rotation.astype(np.float32)) @ rays[:, sky]
            colour[:, sky] = self.materials.sky(directions, self.horizon, self.zenith)
        shape = (intrinsics.height, intrinsics.width)
        image = (colour * 255.0 + 0.5).clamp(0, 255).to(torch.uint8).T.reshape(*shape, 3)
        depth = torch.where(seen, hits.depth, torch.tensor(cap, dtype=hits.depth.dtype))
        return (image.numpy(), depth.reshape(shape).numpy().astype(np.float32),
                moving_mask.reshape(shape).numpy(), (~seen).reshape(shape).numpy())


def relative_pose(sequence: SyntheticSequence, target: int, source: int) -> np.ndarray:
    """Return ``source_T_target`` (4 x 4, m) between two frames' optical frames."""
    return np.linalg.inv(sequence.world_T_camera[source]) @ sequence.world_T_camera[target]
