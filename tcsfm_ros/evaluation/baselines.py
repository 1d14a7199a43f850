"""Baseline visual odometry to compare the learned tracker with (pure numpy + OpenCV, no ROS).

Every baseline returns a trajectory ``[N,4,4]`` float64 of ``world_T_camera`` (the camera's
optical frame, x right, y down, z forward, in the world frame = the first camera's optical
frame, metres), one pose per input frame, like the tracker's ``odom_T_camera``:

* :func:`zero_motion`: the camera never moves (identity for every frame).
* :func:`constant_velocity`: the camera repeats one motion ``previous_T_current`` every frame.
  The motion source must be stated; :func:`first_pair_motion` gives the ground-truth motion
  of the first frame pair (the source the benchmarks use: an *oracle* start, so this baseline
  is optimistic about its first step and shows only what a constant-velocity prior misses).
* :func:`orb_vo`: monocular feature VO, frame to frame: ORB features, brute-force Hamming
  matching with a ratio test, plus Lucas-Kanade tracks on the road region (below), the
  essential matrix (5-point RANSAC) over both and ``recoverPose`` for the rotation and the
  translation direction; the metric scale comes from the same source as
  the tracker's (:mod:`tcsfm_ros.core.scale`): the known camera height over the ground. The
  road tracks are triangulated with the essential matrix's motion (unit baseline), a plane is
  fitted by RANSAC to the points below the camera whose normal is within
  ``max_ground_angle_deg`` of the expected ground normal ``up``, the camera height is the
  median height of its inliers along ``up``, and ``scale = camera_height_m / that height``,
  filtered by a running median like the tracker's; when no ground is found the last good scale
  is held. A pair with too little parallax (a standing camera) gives zero motion.
"""

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from tcsfm_ros.core.geometry.camera import Intrinsics

LEVEL_CAMERA_UP = (0.0, -1.0, 0.0)  # optical frame: y points down, so up is -y


def zero_motion(num_frames: int) -> np.ndarray:
    """Return ``[num_frames,4,4]`` identities: the camera stays at the first pose."""
    if num_frames < 1:
        raise ValueError(f'num_frames must be >= 1, got {num_frames}')
    return np.tile(np.eye(4), (num_frames, 1, 1))


def constant_velocity(num_frames: int, previous_T_current: np.ndarray) -> np.ndarray:
    """Return ``[num_frames,4,4]`` ``world_T_camera`` repeating one per-frame motion.

    Args:
        num_frames: trajectory length (the first pose is the identity).
        previous_T_current: ``[4,4]`` motion of the camera between consecutive frames
            (maps points from frame i into frame i-1), metres.

    """
    if num_frames < 1:
        raise ValueError(f'num_frames must be >= 1, got {num_frames}')
    step = np.asarray(previous_T_current, dtype=np.float64)
    if step.shape != (4, 4):
        raise ValueError(f'previous_T_current must be 4x4, got {step.shape}')
    poses = np.empty((num_frames, 4, 4))
    poses[0] = np.eye(4)
    for i in range(1, num_frames):
        poses[i] = poses[i - 1] @ step
    return poses


def first_pair_motion(world_T_camera: np.ndarray) -> np.ndarray:
    """Return the ground-truth motion ``previous_T_current`` ``[4,4]`` of frames 0 -> 1.

    ``world_T_camera`` ``[N,4,4]`` with N >= 2 (ground truth).
    """
    poses = np.asarray(world_T_camera, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[0] < 2 or poses.shape[1:] != (4, 4):
        raise ValueError(f'need at least two 4x4 poses, got {poses.shape}')
    return np.linalg.inv(poses[0]) @ poses[1]


@dataclass
class OrbVoSettings:
    """Settings of :func:`orb_vo` (pixels at the input resolution, metres, degrees).

    Attributes:
        features: ORB features per image (``cv2.ORB_create(nfeatures)``).
        ground_features: corners tracked on the road region for the scale (see
            :func:`_ground_tracks`; the road's weak texture gives ORB few corners there).
        ratio: Lowe's ratio test on the two nearest Hamming neighbours.
        ransac_threshold_px: the essential matrix's RANSAC threshold.
        min_parallax_px: median displacement of the matches below which the camera is taken
            as standing (zero motion).
        min_inliers: fewer essential-matrix inliers than this gives zero motion for the pair
            (and is counted as a failure).
        camera_height_m: known height of the camera above the ground.
        up: unit vector away from the ground in the camera frame (from the base->camera
            extrinsic; ``(0, -1, 0)`` for a level camera).
        max_ground_angle_deg: a fitted plane is ground when its normal is this close to ``up``.
        min_ground_points: fewer triangulated points below the camera than this: no estimate.
        ground_rows: ground candidates are matches below ``cy + ground_rows * cy`` (the lower
            part of the image; near the horizon distant points would fit any level plane).
        scale_window: running median over this many most recent per-pair scale estimates.
        seed: RANSAC seed of the plane fit (deterministic results).

    """

    features: int = 2000
    ground_features: int = 400
    ratio: float = 0.8
    ransac_threshold_px: float = 1.0
    min_parallax_px: float = 0.5
    min_inliers: int = 15
    camera_height_m: float = 1.65
    up: Tuple[float, float, float] = LEVEL_CAMERA_UP
    max_ground_angle_deg: float = 10.0
    min_ground_points: int = 8
    ground_rows: float = 0.3
    scale_window: int = 9
    seed: int = 0


@dataclass
class OrbVoResult:
    """Output of :func:`orb_vo`.

    Attributes:
        world_T_camera: ``[N,4,4]`` trajectory (metres).
        scales: per pair, the metres per unit baseline used (NaN for zero-motion pairs).
        scale_sources: per pair ``camera_height``, ``camera_height_held``, ``unavailable``
            (no ground seen yet: unit baseline), ``standing`` or ``failed``.
        inliers: per pair, the essential matrix's inlier count.

    """

    world_T_camera: np.ndarray
    scales: List[float] = field(default_factory=list)
    scale_sources: List[str] = field(default_factory=list)
    inliers: List[int] = field(default_factory=list)

    def summary(self) -> Dict[str, object]:
        """Return counts of the scale sources and the median inlier count."""
        counts: Dict[str, int] = {}
        for source in self.scale_sources:
            counts[source] = counts.get(source, 0) + 1
        return {'pairs': len(self.scale_sources), 'scale_sources': counts,
                'median_inliers': float(np.median(self.inliers)) if self.inliers else 0.0}


def _grey(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f'images must be uint8, got {image.dtype}')
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.ndim == 3 and image.shape[2] == 1:
        return image[..., 0]
    if image.ndim == 2:
        return image
    raise ValueError(f'images must be HxW or HxWx3, got {image.shape}')


class _Features:
    """ORB keypoints and descriptors of one image (and the image, for the ground tracks)."""

    def __init__(self, grey: np.ndarray, settings: OrbVoSettings):
        orb = cv2.ORB_create(nfeatures=settings.features)
        keypoints, self.descriptors = orb.detectAndCompute(grey, None)
        self.grey = grey
        self.points = np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2)


def _match(previous: _Features, current: _Features, ratio: float):
    if previous.descriptors is None or current.descriptors is None or \
            len(previous.points) < 2 or len(current.points) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = matcher.knnMatch(previous.descriptors, current.descriptors, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    first = np.array([previous.points[m.queryIdx] for m in good]).reshape(-1, 2)
    second = np.array([current.points[m.trainIdx] for m in good]).reshape(-1, 2)
    return first, second


def _ground_tracks(previous: np.ndarray, current: np.ndarray, k: np.ndarray,
                   settings: 'OrbVoSettings'):
    """Return matched pixels ``([M,2], [M,2])`` on the road region of two grey images.

    The road has too little texture for ORB's corners, so the ground points that fix the scale
    are weaker corners (``goodFeaturesToTrack``) below ``cy + ground_rows * cy``, tracked with
    pyramidal Lucas-Kanade and kept when the backward track returns within 1 px.
    """
    height = previous.shape[0]
    top = int(min(height - 2, k[1, 2] * (1.0 + settings.ground_rows)))
    mask = np.zeros_like(previous)
    mask[top:] = 255
    corners = cv2.goodFeaturesToTrack(previous, maxCorners=settings.ground_features,
                                      qualityLevel=0.001, minDistance=5, mask=mask)
    if corners is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    corners = corners.astype(np.float32)
    window = {'winSize': (21, 21), 'maxLevel': 3,
              'criteria': (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    tracked, status, _ = cv2.calcOpticalFlowPyrLK(previous, current, corners, None, **window)
    back, back_status, _ = cv2.calcOpticalFlowPyrLK(current, previous, tracked, None, **window)
    good = (status.reshape(-1) == 1) & (back_status.reshape(-1) == 1) & (
        np.linalg.norm((back - corners).reshape(-1, 2), axis=1) < 1.0)
    return (corners.reshape(-1, 2)[good].astype(np.float64),
            tracked.reshape(-1, 2)[good].astype(np.float64))


def ground_plane_height(points: np.ndarray, up: np.ndarray, max_angle_deg: float,
                        min_points: int, rng: np.random.Generator,
                        iterations: int = 200) -> Optional[float]:
    """Return the camera's distance to the ground plane fitted to ``points``, or None.

    Args:
        points: ``[M,3]`` triangulated points in the camera frame (any unit; the distance
            comes out in it).
        up: ``[3]`` unit vector away from the ground, camera frame.
        max_angle_deg: the plane's normal must be within this angle of ``up``.
        min_points: fewer candidate points (below the camera) than this gives None.
        rng: RANSAC sampling.
        iterations: RANSAC samples.

    Candidates are the points below the camera (``p . up < 0``); RANSAC keeps the plane of
    upward normal (within ``max_angle_deg``) with the most points within 5 % of the median
    candidate height, and the camera height is the median height along ``up`` of its inliers
    (as the tracker's :mod:`tcsfm_ros.core.scale` measures it against the expected normal).
    """
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    heights = -(points @ up)
    candidates = points[(heights > 0) & np.all(np.isfinite(points), axis=1)]
    if len(candidates) < max(min_points, 3):
        return None
    tolerance = 0.05 * float(np.median(-(candidates @ up)))
    cos_limit = np.cos(np.radians(max_angle_deg))
    best, best_count = None, 0
    for _ in range(iterations):
        a, b, c = candidates[rng.choice(len(candidates), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-12:
            continue
        normal /= norm
        if normal @ up < 0:
            normal = -normal
        if normal @ up < cos_limit:
            continue
        distance = np.abs((candidates - a) @ normal)
        inliers = distance < tolerance
        count = int(inliers.sum())
        if count > best_count:
            best, best_count = inliers, count
    if best is None or best_count < max(min_points, 3):
        return None
    # The plane only selects the ground points: its fitted tilt is the least certain part of a
    # two-view triangulation (a small error in the translation direction tilts it, and at
    # 10 m a 1 degree tilt moves the plane 17 cm), so the height is measured along ``up``.
    return float(np.median(-(candidates[best] @ up)))


def orb_vo(images: Sequence[np.ndarray], intrinsics: Intrinsics,
           settings: OrbVoSettings = OrbVoSettings()) -> OrbVoResult:
    """Track ``images`` frame to frame with ORB + the essential matrix, scaled by camera height.

    Args:
        images: N images ``[H,W,3]`` RGB or ``[H,W]`` grey, uint8, all of ``intrinsics``' size
            (undistorted pinhole).
        intrinsics: of the images.
        settings: see :class:`OrbVoSettings`.

    Returns:
        :class:`OrbVoResult` with ``world_T_camera`` ``[N,4,4]``.

    """
    k = np.array([[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy],
                  [0.0, 0.0, 1.0]])
    up = np.asarray(settings.up, dtype=np.float64)
    rng = np.random.default_rng(settings.seed)
    result = OrbVoResult(world_T_camera=np.tile(np.eye(4), (len(images), 1, 1)))
    if len(images) == 0:
        raise ValueError('orb_vo needs at least one image')
    history: List[float] = []
    previous = _Features(_grey(images[0]), settings)
    for index in range(1, len(images)):
        current = _Features(_grey(images[index]), settings)
        step, scale, source, inliers = _pair(previous, current, k, up, settings, rng, history)
        result.scales.append(scale)
        result.scale_sources.append(source)
        result.inliers.append(inliers)
        result.world_T_camera[index] = result.world_T_camera[index - 1] @ step
        previous = current
    return result


def _pair(previous, current, k, up, settings, rng, history):
    """Return ``(previous_T_current, scale, scale_source, inliers)`` of one frame pair."""
    first, second = _match(previous, current, settings.ratio)
    if len(first) < max(settings.min_inliers, 5):
        return np.eye(4), float('nan'), 'failed', 0
    if np.median(np.linalg.norm(second - first, axis=1)) < settings.min_parallax_px:
        return np.eye(4), float('nan'), 'standing', len(first)
    # The road tracks join the ORB matches in the essential matrix: ORB's corners sit mostly
    # on distant facades with little parallax, which leaves the translation direction poorly
    # constrained (~10 degrees off on the synthetic street); the near road fixes it.
    first_ground, second_ground = _ground_tracks(previous.grey, current.grey, k, settings)
    all_first = np.vstack([first, first_ground])
    all_second = np.vstack([second, second_ground])
    essential, mask = cv2.findEssentialMat(all_first, all_second, k, method=cv2.RANSAC,
                                           prob=0.999, threshold=settings.ransac_threshold_px)
    if essential is None or essential.shape != (3, 3):
        return np.eye(4), float('nan'), 'failed', 0
    count, rotation, translation, mask = cv2.recoverPose(essential, all_first, all_second, k,
                                                         mask=mask)
    if count < settings.min_inliers:
        return np.eye(4), float('nan'), 'failed', int(count)
    # cv2: x_current = R x_previous + t, i.e. current_T_previous with |t| = 1.
    current_T_previous = np.eye(4)
    current_T_previous[:3, :3], current_T_previous[:3, 3] = rotation, translation.reshape(3)
    projection_previous = k @ np.hstack([np.eye(3), np.zeros((3, 1))])
    projection_current = k @ current_T_previous[:3]
    points = np.zeros((0, 3))
    if len(first_ground):
        homogeneous = cv2.triangulatePoints(projection_previous, projection_current,
                                            first_ground.T, second_ground.T)
        points = (homogeneous[:3] / homogeneous[3]).T
    in_front = (points[:, 2] > 0) & ((points @ rotation.T + translation.reshape(3))[:, 2] > 0)
    height = ground_plane_height(points[in_front], up, settings.max_ground_angle_deg,
                                 settings.min_ground_points, rng)
    if height is not None and height > 1e-9:
        history.append(settings.camera_height_m / height)
        del history[:-settings.scale_window]
        scale, source = float(np.median(history)), 'camera_height'
    elif history:
        scale, source = float(np.median(history)), 'camera_height_held'
    else:
        scale, source = 1.0, 'unavailable'
    current_T_previous[:3, 3] *= scale
    return np.linalg.inv(current_T_previous), scale, source, int(count)
