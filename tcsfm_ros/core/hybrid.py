"""One frame's metric motion from the network, the geometric stage and a step-length source.

:class:`HybridMotion` is the tracker's last motion stage before the motion prior. It takes the
network's motion (after the passes, PFT and the refinement; network units) and the scale in
use, and returns the metric ``camera_T_previous`` with the source of each part:

- **rotation and direction** (``geometry.mode``): ``off`` keeps the network's (source
  ``network`` or ``refined_network``); ``essential`` asks :class:`~tcsfm_ros.core.geometric.
  GeometricStage`, which may answer ``geometry``, ``geometry_rotation_only`` (pure rotation:
  its rotation, the network's direction), ``standing`` (zero motion) or fall back to the
  network with a reason.
- **step length** (``geometry.step``): ``network`` (the network's translation at the scale in
  use), ``road`` (:func:`~tcsfm_ros.core.road_step.road_step` on the road pixels: the
  network's ground pixels of the current frame inside the road corridor ahead of the camera,
  or the corridor alone when the network sees too little ground) or ``triangulated`` (the
  geometric inliers triangulated at unit baseline against the network's metric depth,
  DF-VO's). Either falls back to ``network`` when the depth scale is known (``scale.mode``
  not ``camera_height_unavailable``), else to the previous frame's step.

Frames: ``camera_T_previous`` maps points from the previous optical frame into the current one;
the road's normal comes from the mounting (``camera.base_T_camera_*``: minus the base's up axis
in the camera frame). numpy float64, metres, radians unless a name says ``_deg``.
"""

from collections import deque
from dataclasses import dataclass, fields as dataclass_fields
import math
import time
from typing import Dict, Optional

import cv2
import numpy as np

from tcsfm_ros.core.geometric import (GeometricMotion, GeometricStage, GeometryConfig,
                                      grey_image, SOURCE_GEOMETRY, SOURCE_GEOMETRY_ROTATION,
                                      SOURCE_NETWORK, SOURCE_REFINED, SOURCE_STANDING)
from tcsfm_ros.core.road_step import direction_along_road, normal_along_travel, road_step
from tcsfm_ros.core.two_view import triangulate

#: ``Estimate.step_source`` values.
STEP_SOURCES = ('network', 'road', 'triangulated', 'previous', 'standing', 'first_frame')

#: The road corridor: road points at most this far ahead (m) ...
CORRIDOR_AHEAD_M = 30.0
#: ... and at most this far to either side of the camera (m).
CORRIDOR_SIDE_M = 3.0
#: The road normal is turned towards the direction of travel by at most this (deg).
MAX_NORMAL_CORRECTION_DEG = 3.0
#: Fewer of the network's ground pixels inside the corridor than this share of it: the
#: corridor alone is the road (a network that does not see the road, e.g. out of domain).
MIN_GROUND_SHARE = 0.2


@dataclass
class MotionSources:
    """Where one frame's motion came from: the source fields every Estimate carries.

    :class:`~tcsfm_ros.core.tracker.Estimate` extends this record (one declaration of the
    fields); :class:`HybridMotion` fills it, the tracker fills it for the network alone.

    Attributes:
        rotation_source: ``geometry``, ``geometry_rotation_only``, ``standing``, ``network``
            or ``refined_network``.
        direction_source: the same for the translation direction (``geometry_rotation_only``
            takes the network's).
        step_source: one of :data:`STEP_SOURCES`.
        geometry_fallback: why the geometry was not used, or '' (``geometric.FALLBACKS``).
        geometry_tracks: tracked correspondences; ``geometry_inliers``: essential inliers.
        geometry_parallax_px: median rotation-compensated track motion (input px; NaN).
        road_pitch_deg: the angle (deg) between the road normal in use and the mounting's
            (NaN unless ``road``).
        road_region: ``ground`` (the network's ground in the corridor), ``corridor`` or ''.

    """

    rotation_source: str = SOURCE_NETWORK
    direction_source: str = SOURCE_NETWORK
    step_source: str = 'first_frame'
    geometry_fallback: str = ''
    geometry_tracks: int = 0
    geometry_inliers: int = 0
    geometry_parallax_px: float = float('nan')
    road_pitch_deg: float = float('nan')
    road_region: str = ''

    def source_fields(self) -> Dict[str, object]:
        """Return the source fields by name (the Estimate's keyword arguments)."""
        return {f.name: getattr(self, f.name) for f in dataclass_fields(MotionSources)}


def road_corridor(k: np.ndarray, width: int, height: int, normal: np.ndarray,
                  height_m: float) -> np.ndarray:
    """Return ``[H,W]`` bool: pixels whose ray meets the road within the corridor ahead.

    The road is ``normal . X = height_m`` (``normal`` ``[3]``, unit, down, optical frame);
    the corridor is at most :data:`CORRIDOR_AHEAD_M` ahead (along the optical axis's ground
    projection) and :data:`CORRIDOR_SIDE_M` to either side.
    """
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(xs - k[0, 2]) / k[0, 0], (ys - k[1, 2]) / k[1, 1], np.ones_like(xs)])
    towards = np.tensordot(normal, rays, axes=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        distance = np.where(towards > 1e-6, height_m / towards, np.inf)
    points = rays * distance  # [3,H,W] where the ray meets the road
    side = np.cross(normal, [0.0, 0.0, 1.0])
    side = side / max(np.linalg.norm(side), 1e-12)
    ahead = np.cross(side, normal)
    along = np.tensordot(ahead, np.nan_to_num(points, posinf=1e9), axes=1)
    across = np.tensordot(side, np.nan_to_num(points, posinf=1e9), axes=1)
    return (np.isfinite(distance) & (along > 0) & (along <= CORRIDOR_AHEAD_M)
            & (np.abs(across) <= CORRIDOR_SIDE_M))


def network_to_input_mask(mask: np.ndarray, k_network: np.ndarray, k_input: np.ndarray,
                          width: int, height: int) -> np.ndarray:
    """Return ``[height,width]`` bool: a network-resolution mask seen at the input resolution.

    The two resolutions are related through their intrinsics ``[3,3]`` (a resize, with or
    without ``input.crop``): nearest-neighbour, pixel centres.
    """
    input_to_network = (k_network @ np.linalg.inv(k_input))[:2]
    warped = cv2.warpAffine(mask.astype(np.uint8), input_to_network, (width, height),
                            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return warped.astype(bool)


class HybridMotion:
    """Combine the network's motion, the geometric stage and the step length (module doc)."""

    def __init__(self, geometry: GeometryConfig, camera_height_m: float,
                 camera_down: np.ndarray):
        """Use ``geometry`` (``geometry.*``), the known height (m) and the road normal ``[3]``."""
        self.config = geometry
        self.camera_height_m = float(camera_height_m)
        self.normal = np.asarray(camera_down, np.float64) / np.linalg.norm(camera_down)
        self.stage = GeometricStage(geometry) if geometry.mode == 'essential' else None
        self._corridor_key = None
        self._corridor = None
        self.reset()

    @property
    def needs_images(self) -> bool:
        """Return whether frames must carry their grey input image (geometry or road)."""
        return self.stage is not None or self.config.step == 'road'

    @property
    def needs_ground(self) -> bool:
        """Return whether the network's ground pixels are wanted (the road step on them)."""
        return self.config.step == 'road' and self.config.road_region == 'ground'

    def reset(self):
        """Forget the tracks, the previous grey image and the previous step."""
        if self.stage is not None:
            self.stage.reset()
        self._previous_grey: Optional[np.ndarray] = None
        self._previous_step_m: Optional[float] = None
        self._normals = deque(maxlen=self.config.normal_window)

    def _corridor_of(self, k_input: np.ndarray, width: int, height: int) -> np.ndarray:
        key = (tuple(np.round(k_input, 6).reshape(-1)), width, height)
        if key != self._corridor_key:
            self._corridor_key = key
            self._corridor = road_corridor(k_input, width, height, self.normal,
                                           self.camera_height_m)
        return self._corridor

    def start(self, image: np.ndarray, k_input: np.ndarray):
        """Take the first frame (after a reset): tracks start, no motion yet."""
        if not self.needs_images:
            return
        grey = grey_image(image)
        if self.stage is not None:
            self.stage.estimate(grey, k_input, None)
        self._previous_grey = grey

    def motion(self, image: Optional[np.ndarray], k_input: np.ndarray,
               network_camera_T_previous: np.ndarray, scale: float, scale_source: str,
               refined: bool, depth_m: Optional[np.ndarray], k_network: np.ndarray,
               ground_mask: Optional[np.ndarray], timings: Optional[Dict[str, float]] = None):
        """Return ``(camera_T_previous [4,4] m, MotionSources)`` of a frame after the first.

        Args:
            image: ``[H,W,3]`` RGB or ``[H,W]`` grey uint8 at the input size (None unless
                :attr:`needs_images`).
            k_input: ``[3,3]`` intrinsics of ``image`` (px).
            network_camera_T_previous: ``[4,4]`` the network's motion in network units.
            scale: metres per network unit in use.
            scale_source: its source (``Estimate.scale_source``).
            refined: the photometric refinement changed the network's motion.
            depth_m: ``[h,w]`` the current frame's metric depth at network resolution
                (``triangulated``).
            k_network: ``[3,3]`` the network-resolution intrinsics.
            ground_mask: ``[h,w]`` bool, the network's ground pixels (``road``; None if unknown).
            timings: when given, ``geometry_tracking`` (corners, essential matrix) and
                ``road_step`` (ms) are added to it.

        """
        network = np.asarray(network_camera_T_previous, np.float64).copy()
        network[:3, 3] *= scale
        network_source = SOURCE_REFINED if refined else SOURCE_NETWORK
        fields = MotionSources(rotation_source=network_source, direction_source=network_source)
        grey = grey_image(image) if image is not None and self.needs_images else None
        geometric = None
        timings = {} if timings is None else timings
        if self.stage is not None:
            start = time.perf_counter()
            geometric = self.stage.estimate(grey, k_input, network)
            timings['geometry_tracking'] = 1e3 * (time.perf_counter() - start)
            fields.geometry_fallback = geometric.fallback
            fields.geometry_tracks, fields.geometry_inliers = (geometric.tracks,
                                                               geometric.inliers)
            fields.geometry_parallax_px = geometric.parallax_px
        rotation, direction = network[:3, :3], network[:3, 3]
        network_step = float(np.linalg.norm(direction))
        direction = direction / network_step if network_step > 0 else direction
        if geometric is not None and geometric.source == SOURCE_STANDING:
            fields.rotation_source = fields.direction_source = fields.step_source = 'standing'
            self._advance(grey, 0.0)
            return np.eye(4), fields
        if geometric is not None and geometric.source in (SOURCE_GEOMETRY,
                                                          SOURCE_GEOMETRY_ROTATION):
            rotation = geometric.rotation
            fields.rotation_source = geometric.source
            if geometric.source == SOURCE_GEOMETRY:
                direction = geometric.direction
                fields.direction_source = SOURCE_GEOMETRY
        start = time.perf_counter()
        step, fields.step_source = self._step(grey, k_input, rotation, direction, network_step,
                                              scale_source, geometric, depth_m, k_network,
                                              ground_mask, fields)
        timings['road_step' if self.config.step == 'road' else 'step'] = 1e3 * (
            time.perf_counter() - start)
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = rotation, step * direction
        self._advance(grey, step)
        return out, fields

    def _advance(self, grey, step_m):
        self._previous_grey = grey
        self._previous_step_m = step_m

    def _step(self, grey, k_input, rotation, direction, network_step, scale_source,
              geometric: Optional[GeometricMotion], depth_m, k_network, ground_mask,
              fields: MotionSources):
        """Return ``(step length m, its source)`` with the fallbacks of the module docstring."""
        mode = self.config.step
        if mode == 'road' and self._previous_grey is not None and grey is not None:
            found = self._road(grey, k_input, k_network, rotation, direction, ground_mask,
                               fields)
            if found is not None:
                return found, 'road'
        if (mode == 'triangulated' and geometric is not None
                and geometric.source == SOURCE_GEOMETRY and depth_m is not None):
            found = triangulated_step(geometric, rotation, direction, k_input, depth_m,
                                      k_network)
            if found is not None:
                return found, 'triangulated'
        if (mode == 'network' or scale_source != 'camera_height_unavailable'
                or self._previous_step_m is None):
            return network_step, 'network'
        return self._previous_step_m, 'previous'

    def _road_normal(self, rotation, direction, direction_source) -> np.ndarray:
        """Return ``[3]`` the road normal: the mounting's turned along the travel, filtered.

        Each frame whose direction is the geometry's turns the mounting's normal to be
        perpendicular to the travel (:func:`normal_along_travel`); the normal used is the
        component-wise median of the last ``geometry.normal_window`` of those (a direction
        off by 1 deg in one frame would pitch the road by as much; the mounting changes
        slowly), the mounting's own before the first.
        """
        if direction_source == SOURCE_GEOMETRY:
            self._normals.append(normal_along_travel(
                self.normal, rotation, direction, math.radians(MAX_NORMAL_CORRECTION_DEG)))
        if not self._normals:
            return self.normal
        normal = np.median(np.array(self._normals), axis=0)
        return normal / np.linalg.norm(normal)

    def _road(self, grey, k_input, k_network, rotation, direction, ground_mask,
              fields) -> Optional[float]:
        height, width = grey.shape
        corridor = self._corridor_of(k_input, width, height)
        region, road = 'corridor', corridor
        if ground_mask is not None and self.config.road_region == 'ground':
            ground = corridor & network_to_input_mask(ground_mask, k_network, k_input,
                                                      width, height)
            if ground.sum() >= MIN_GROUND_SHARE * corridor.sum():
                region, road = 'ground', ground
        normal = self._road_normal(rotation, direction, fields.direction_source)
        fields.road_region = region
        fields.road_pitch_deg = math.degrees(math.acos(min(1.0, float(self.normal @ normal))))
        brackets = [(0.0, self.config.max_step_m)]
        if self._previous_step_m:  # speed changes slowly: search near the last step first
            previous = self._previous_step_m
            brackets.insert(0, (max(0.0, previous - max(0.3, 0.3 * previous)),
                                min(self.config.max_step_m, previous + max(0.3, 0.3 * previous))))
        # The road's own direction: the filtered normal, the travel along it (road_step.py).
        along = direction_along_road(normal, rotation, direction)
        for bracket in brackets:
            found = road_step(self._previous_grey, grey, road, k_input, rotation, along,
                              normal, self.camera_height_m, bracket)
            if found.valid:
                return found.length_m
        return None


def triangulated_step(geometric: GeometricMotion, rotation: np.ndarray, direction: np.ndarray,
                      k_input: np.ndarray, depth_m: np.ndarray, k_network: np.ndarray,
                      min_points: int = 20) -> Optional[float]:
    """Return the step (m) that makes the inliers' depth agree with the network's, or None.

    The inliers (``geometric.previous_px`` / ``current_px``, input px) are triangulated with
    ``rotation`` ``[3,3]`` and the unit ``direction`` ``[3]`` (a baseline of 1); the network's
    metric depth ``[h,w]`` of the current frame (intrinsics ``k_network``) is sampled at the
    current pixels; the step is the median ratio of the two depths (DF-VO's scale).
    """
    if len(geometric.current_px) < min_points:
        return None
    k_inv = np.linalg.inv(k_input)
    previous_n = (k_inv @ np.c_[geometric.previous_px, np.ones(len(geometric.previous_px))].T)
    current_n = (k_inv @ np.c_[geometric.current_px, np.ones(len(geometric.current_px))].T)
    _, depth_unit = triangulate(rotation, direction, previous_n[:2].T, current_n[:2].T)
    pixels = (k_network @ current_n)[:2]
    cols, rows = np.round(pixels).astype(int)
    height, width = depth_m.shape
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    ok = inside & np.isfinite(depth_unit) & (depth_unit > 0)
    if ok.sum() < min_points:
        return None
    network_depth = depth_m[rows[ok], cols[ok]]
    ratio = network_depth / depth_unit[ok]
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    return float(np.median(ratio)) if len(ratio) >= min_points else None
