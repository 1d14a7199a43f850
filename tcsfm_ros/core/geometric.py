"""The geometric stage: tracked corners, the essential matrix, the network's motion as prior.

After the network's passes (and PFT, and the photometric refinement), on cameras, the tracker
can take the rotation and the translation *direction* of each frame from classical two-view
geometry (``geometry.mode: essential``), the hybrid of DF-VO and classical VO:

1. Shi-Tomasi corners of the previous frame, on the undistorted grey input image at its own
   resolution (times ``geometry.image_scale``), tracked into the current frame with pyramidal
   Lucas-Kanade (OpenCV) and back; a track is kept when the round trip lands within
   ``geometry.round_trip_px``. Tracks stay alive across frames and are topped up with new
   corners away from the surviving ones, rather than detected afresh every frame.
2. The 5-point essential matrix with a robust estimator (``geometry.estimator``: OpenCV's
   USAC MAGSAC++ or RANSAC) and the chirality test of ``recoverPose``; of the four
   decompositions the one with points in front of both cameras wins, and the network's
   motion (the *prior*) rejects an answer that disagrees with it grossly
   (``geometry.max_prior_deg``, on the rotation and on the direction).
3. Degenerate pairs fall back, each with its reason (:data:`FALLBACKS`): too few corners
   (textureless, dark), too few inliers (a frame dominated by a moving object, bad tracking),
   too little parallax (standing still, creeping: zero motion when the tracks do not move at
   all; else the network), pure rotation (turning on the spot: the rotation from the tracks,
   the network's direction), a disagreement with the prior.

Only the rotation and the direction come from here; the step length is
:mod:`tcsfm_ros.core.road_step`'s, the triangulated inliers' or the network's
(``geometry.step``). Everything is numpy float64 on the CPU (OpenCV); pixels at the tracking
resolution unless a name says otherwise, angles in rad unless a name says ``_deg``.

Frames: ``camera_T_previous`` maps points from the previous camera's optical frame into the
current one (``X_cur = R X_prev + t``), the transform ``recoverPose`` returns for
``(points_previous, points_current)``.
"""

from dataclasses import dataclass, field
import math
from typing import Optional, Tuple

import cv2
import numpy as np

from tcsfm_ros.core.config_model import require
from tcsfm_ros.core.motion import angle_between_deg, rotation_angle_deg
from tcsfm_ros.core.two_view import (derotated_motion_px, essential_solutions, in_front,
                                     refine_two_view)

#: Where a frame's rotation and direction came from (``Estimate.rotation_source`` ...).
SOURCE_GEOMETRY = 'geometry'
SOURCE_GEOMETRY_ROTATION = 'geometry_rotation_only'  # pure rotation: R from the tracks only
SOURCE_STANDING = 'standing'                         # the tracks did not move: zero motion
SOURCE_NETWORK = 'network'
SOURCE_REFINED = 'refined_network'

#: ``geometry.estimator``: OpenCV's robust estimators of the essential matrix.
ESTIMATORS = {'magsac': cv2.USAC_MAGSAC, 'ransac': cv2.RANSAC, 'accurate': cv2.USAC_ACCURATE,
              'lmeds': cv2.LMEDS, 'usac': cv2.USAC_DEFAULT}

#: The tracker detects new corners once this share of ``geometry.corners`` is lost.
TOP_UP_SHARE = 0.1

#: A prior translation shorter than this (m) has no direction to compare with.
PRIOR_MIN_STEP = 0.05

#: Why the geometry was not used for a frame (``GeometricMotion.fallback``).
FALLBACKS = ('first_frame', 'few_corners', 'few_inliers', 'low_parallax', 'pure_rotation',
             'prior_disagrees', 'no_solution')


@dataclass(frozen=True)
class GeometryConfig:
    """The geometric stage (``geometry.*``; :mod:`tcsfm_ros.core.geometric`).

    Attributes:
        mode: ``off`` (the network's motion, the paper's pipeline) or ``essential`` (rotation
            and direction from tracked corners and the essential matrix).
        step: where the step length comes from: ``network`` (the network's translation at
            the scale in use), ``road`` (the plane-induced homography of the road at
            ``scale.camera_height_m``; :mod:`tcsfm_ros.core.road_step`) or ``triangulated``
            (the essential matrix's inliers triangulated and compared with the network's
            metric depth, DF-VO's, for robots without a road). ``road`` and ``triangulated``
            fall back to ``network``, then to the previous step.
        image_scale: the tracking image is the input image resized by this factor (1 = the
            input resolution).
        corners: corners kept alive (``goodFeaturesToTrack``'s maximum).
        corner_quality: Shi-Tomasi quality level (relative to the best corner).
        corner_spacing_px: minimum distance between corners (px at the input resolution).
        window_px: Lucas-Kanade window side (px at the tracking resolution).
        levels: Lucas-Kanade pyramid levels above the base image.
        round_trip_px: a track is kept when tracking back lands within this (input px).
        estimator: ``magsac`` (OpenCV USAC MAGSAC++) or ``ransac``.
        threshold_px: the estimator's epipolar threshold (px at the input resolution).
        min_inliers: fewer essential-matrix inliers than this falls back.
        min_parallax_px: the median rotation-compensated track motion (input px) below which
            the pair has too little parallax for a direction.
        standing_px: the 90th percentile of the raw track motion (input px) below which the
            camera stands still: zero motion.
        max_prior_rotation_deg: an answer whose rotation differs from the prior's by more
            than this is rejected (deg).
        max_prior_direction_deg: an answer whose direction's *axis* is more than this off the
            prior's is rejected (deg). The sign is the chirality test's alone: out of its
            domain a network can point backwards (the shipped model on KITTI 01: 175 deg off,
            on the right axis).
        road_region: the road step's pixels: ``corridor`` (the road corridor ahead of the
            camera from its mounting and height, :func:`tcsfm_ros.core.hybrid.road_corridor`)
            or ``ground`` (the network's ground pixels inside that corridor; the corridor
            when the network sees too little ground there).
        max_step_m: the road step's search bracket ends here (m per frame: 5 m is 50 m/s at
            10 Hz).
        normal_window: the road normal is the median over this many frames' normals turned
            along the travel (:meth:`tcsfm_ros.core.hybrid.HybridMotion._road_normal`).
        refine_iterations: Levenberg-Marquardt iterations on the inliers' Sampson distances
            after the robust estimator (:func:`refine_two_view`; 0: none).
        seed_flow: start Lucas-Kanade from the flow the previous frame's motion predicts
            (constant velocity on a pure rotation), which keeps fast, near road texture.

    """

    mode: str = 'off'
    step: str = 'network'
    image_scale: float = 1.0
    corners: int = 500
    corner_quality: float = 0.01
    corner_spacing_px: float = 8.0
    window_px: int = 15
    levels: int = 3
    round_trip_px: float = 0.5
    estimator: str = 'magsac'
    threshold_px: float = 0.5
    min_inliers: int = 30
    min_parallax_px: float = 1.0
    standing_px: float = 0.15
    max_prior_rotation_deg: float = 5.0
    max_prior_direction_deg: float = 30.0
    road_region: str = 'corridor'
    max_step_m: float = 5.0
    normal_window: int = 15
    refine_iterations: int = 10
    seed_flow: bool = True

    def __post_init__(self):
        """Validate every field."""
        s = 'geometry'
        if self.mode is False:  # YAML 1.1 reads a bare off as false
            object.__setattr__(self, 'mode', 'off')
        require(self.mode in ('off', 'essential'), s, 'mode', "must be 'off' or 'essential'",
                self.mode)
        require(self.step in ('network', 'road', 'triangulated'), s, 'step',
                "must be 'network', 'road' or 'triangulated'", self.step)
        require(self.road_region in ('corridor', 'ground'), s, 'road_region',
                "must be 'corridor' or 'ground'", self.road_region)
        require(self.estimator in ESTIMATORS, s, 'estimator',
                f'must be one of {", ".join(sorted(ESTIMATORS))}', self.estimator)
        for name, low, high in (('corners', 8, 100000), ('window_px', 5, 101), ('levels', 0, 8),
                                ('min_inliers', 5, 100000), ('normal_window', 1, 10000),
                                ('refine_iterations', 0, 100)):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool)
                    and low <= value <= high, s, name, f'must be an integer in {low}..{high}',
                    value)
        for name, high in (('image_scale', 1.0), ('corner_quality', 1.0),
                           ('corner_spacing_px', 1e3), ('round_trip_px', 1e2),
                           ('threshold_px', 1e2), ('min_parallax_px', 1e3),
                           ('standing_px', 1e3), ('max_prior_rotation_deg', 180.0),
                           ('max_prior_direction_deg', 90.0),
                           ('max_step_m', 1e3)):
            value = getattr(self, name)
            require(isinstance(value, (int, float)) and not isinstance(value, bool)
                    and 0.0 < value <= high, s, name, f'must be a number in (0, {high:g}]',
                    value)
        require(isinstance(self.seed_flow, bool), s, 'seed_flow', 'must be true or false',
                self.seed_flow)


@dataclass
class GeometricMotion:
    """The geometric stage's answer for one frame pair.

    Attributes:
        source: :data:`SOURCE_GEOMETRY`, :data:`SOURCE_GEOMETRY_ROTATION`,
            :data:`SOURCE_STANDING` or :data:`SOURCE_NETWORK` (the geometry was not used).
        fallback: why not :data:`SOURCE_GEOMETRY` (one of :data:`FALLBACKS`), or ''.
        rotation: ``[3,3]`` camera_R_previous (None unless a geometry source).
        direction: ``[3]`` unit camera_t_previous direction (None unless ``geometry``).
        tracks: correspondences that survived the round trip.
        inliers: essential-matrix inliers that passed the chirality test (0 if not estimated).
        parallax_px: median rotation-compensated track motion (input px; NaN if unknown).
        motion_px: median raw track motion (input px; NaN if unknown).
        previous_px, current_px: ``[N,2]`` the inlier correspondences (input px), for the
            step length; empty unless ``geometry``.
        essential_inliers: ``[tracks]`` bool, the tracks the robust estimator kept (the
            tracker drops the others); None before an essential matrix was estimated.

    """

    source: str
    fallback: str = ''
    rotation: Optional[np.ndarray] = None
    direction: Optional[np.ndarray] = None
    tracks: int = 0
    inliers: int = 0
    parallax_px: float = float('nan')
    motion_px: float = float('nan')
    previous_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    current_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    essential_inliers: Optional[np.ndarray] = None


def grey_image(image: np.ndarray) -> np.ndarray:
    """Return ``[H,W]`` uint8 grey of an RGB ``[H,W,3]`` or grey ``[H,W]`` uint8 image."""
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def to_input_px(pixels: np.ndarray, scale: float) -> np.ndarray:
    """Return ``[N,2]`` pixels of the tracking image (``scale`` x input) in input pixels.

    Pixel centres: ``x_input = (x + 0.5) / scale - 0.5``.
    """
    return (np.asarray(pixels, np.float64) + 0.5) / scale - 0.5


class CornerTracker:
    """Shi-Tomasi corners kept alive across frames with pyramidal Lucas-Kanade (OpenCV)."""

    def __init__(self, config: GeometryConfig):
        """Track with ``config``'s corner, window and round-trip settings."""
        self.config = config
        self.reset()

    def reset(self):
        """Forget the previous image and its corners."""
        self._previous: Optional[np.ndarray] = None  # [h,w] uint8 at the tracking resolution
        self._points = np.zeros((0, 1, 2), np.float32)

    def _detect(self, grey: np.ndarray, keep: np.ndarray, scale: float,
                avoid: Optional[np.ndarray] = None) -> np.ndarray:
        """Return ``keep`` ``[N,1,2]`` topped up with new corners away from it and ``avoid``."""
        cfg = self.config
        missing = cfg.corners - len(keep)
        # Detection costs a pass over the whole image: top up only once a tenth is gone.
        if missing <= 0 or (len(keep) and missing < TOP_UP_SHARE * cfg.corners):
            return keep
        spacing = max(cfg.corner_spacing_px * scale, 1.0)
        mask = np.full(grey.shape, 255, np.uint8)
        for x, y in keep.reshape(-1, 2):
            cv2.circle(mask, (int(round(x)), int(round(y))), int(math.ceil(spacing)), 0, -1)
        for x, y in (np.zeros((0, 2)) if avoid is None else avoid.reshape(-1, 2)):
            cv2.circle(mask, (int(round(x)), int(round(y))), int(math.ceil(3 * spacing)), 0, -1)
        fresh = cv2.goodFeaturesToTrack(grey, missing, cfg.corner_quality, spacing, mask=mask,
                                        blockSize=3)
        if fresh is None:
            return keep
        return np.concatenate([keep, fresh.astype(np.float32)])

    def track(self, grey: np.ndarray, scale: float,
              predict: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Track the previous frame's corners into ``grey``; keep its corners for the next.

        Args:
            grey: ``[h,w]`` uint8 at the tracking resolution.
            scale: tracking px per input px (``geometry.image_scale``).
            predict: optional ``[3,3]`` homography predicting where previous pixels land
                (the seed of Lucas-Kanade).

        Returns ``(previous [N,2], current [N,2])`` float64 pixels at the tracking resolution
        of the tracks that survived the round trip (empty for the first frame). Call
        :meth:`top_up` next.

        """
        cfg = self.config
        window = (cfg.window_px, cfg.window_px)
        previous, points = self._previous, self._points
        self._previous = grey
        self._grey = None
        if previous is None or previous.shape != grey.shape or len(points) == 0:
            self._points = self._detect(grey, np.zeros((0, 1, 2), np.float32), scale)
            return np.zeros((0, 2)), np.zeros((0, 2))
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
        flags, guess = 0, None
        if predict is not None:
            guess = cv2.perspectiveTransform(points, predict).astype(np.float32)
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        current, status, _ = cv2.calcOpticalFlowPyrLK(
            previous, grey, points, guess, winSize=window, maxLevel=cfg.levels,
            criteria=criteria, flags=flags)
        back, status_back, _ = cv2.calcOpticalFlowPyrLK(
            grey, previous, current, points.copy(), winSize=window, maxLevel=cfg.levels,
            criteria=criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        height, width = grey.shape
        inside = ((current[:, 0, 0] >= 0) & (current[:, 0, 0] <= width - 1)
                  & (current[:, 0, 1] >= 0) & (current[:, 0, 1] <= height - 1))
        round_trip = np.linalg.norm((back - points).reshape(-1, 2), axis=1)
        good = ((status.reshape(-1) == 1) & (status_back.reshape(-1) == 1) & inside
                & (round_trip <= cfg.round_trip_px * scale))
        self._points, self._grey, self._scale = current[good], grey, scale
        return (points[good].reshape(-1, 2).astype(np.float64),
                current[good].reshape(-1, 2).astype(np.float64))

    def top_up(self, keep: Optional[np.ndarray] = None):
        """Drop the tracks ``keep`` ``[N]`` bool says not to keep, and detect new corners.

        ``keep`` is over the tracks :meth:`track` returned (None: all). The dropped ones (the
        essential matrix's outliers: a moving car, a bad track) are not detected again: new
        corners stay three spacings away from them, so the corner budget goes to the static
        scene rather than back onto the car.
        """
        if self._grey is None:  # the first frame was detected in track()
            return
        points, avoid = self._points, None
        if keep is not None and len(keep) == len(points):
            points, avoid = points[keep], points[~keep]
        self._points = self._detect(self._grey, points, self._scale, avoid)
        self._grey = None


class GeometricStage:
    """Rotation and direction of each frame from tracked corners (the module docstring)."""

    def __init__(self, config: GeometryConfig):
        """Run with ``config`` (``geometry.*``)."""
        self.config = config
        self.tracker = CornerTracker(config)
        self.reset()

    def reset(self):
        """Forget the tracks and the previous motion."""
        self.tracker.reset()
        self._last_rotation = np.eye(3)

    def estimate(self, image: np.ndarray, k_input: np.ndarray,
                 prior_camera_T_previous: Optional[np.ndarray]) -> GeometricMotion:
        """Return the :class:`GeometricMotion` from the previous frame to ``image``.

        Args:
            image: ``[H,W,3]`` RGB or ``[H,W]`` grey uint8, undistorted, at the input size.
            k_input: ``[3,3]`` intrinsics of ``image`` (px).
            prior_camera_T_previous: ``[4,4]`` the network's metric motion (m), the prior;
                None for the first frame.

        """
        cfg = self.config
        scale = cfg.image_scale
        grey = grey_image(image)
        if scale != 1.0:
            grey = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        k = np.diag([scale, scale, 1.0]) @ np.asarray(k_input, np.float64)
        if scale != 1.0:  # pixel centres: x' = (x + 0.5) s - 0.5
            k[0, 2] += 0.5 * scale - 0.5
            k[1, 2] += 0.5 * scale - 0.5
        predict = None
        if cfg.seed_flow and prior_camera_T_previous is not None:
            predict = k @ self._last_rotation @ np.linalg.inv(k)
        previous_px, current_px = self.tracker.track(grey, scale, predict)
        if prior_camera_T_previous is None:
            self.tracker.top_up()
            return GeometricMotion(SOURCE_NETWORK, 'first_frame')
        result = self._solve(previous_px, current_px, k, scale,
                             np.asarray(prior_camera_T_previous, np.float64))
        self.tracker.top_up(result.essential_inliers)
        self._last_rotation = (result.rotation if result.rotation is not None
                               else np.asarray(prior_camera_T_previous, np.float64)[:3, :3])
        return result

    def _solve(self, previous_px, current_px, k, scale, prior) -> GeometricMotion:
        cfg = self.config
        tracks = len(previous_px)
        if tracks < max(cfg.min_inliers, 8):
            return GeometricMotion(SOURCE_NETWORK, 'few_corners', tracks=tracks)
        moved_px = np.linalg.norm(current_px - previous_px, axis=1) / scale
        motion_px = float(np.median(moved_px))
        # Standing: the near points (the 90th percentile) do not move either; a median alone
        # is the far points', which a slow creep does not move (seed 5's stop: 3.7 cm read
        # as 0.11 px).
        if float(np.percentile(moved_px, 90)) < cfg.standing_px:
            return GeometricMotion(SOURCE_STANDING, 'low_parallax', rotation=np.eye(3),
                                   direction=np.zeros(3), tracks=tracks, motion_px=motion_px)
        method = ESTIMATORS[cfg.estimator]
        essential, mask = cv2.findEssentialMat(previous_px, current_px, k, method=method,
                                               prob=0.999, threshold=cfg.threshold_px * scale)
        if essential is None or mask is None or essential.shape[0] < 3:
            return GeometricMotion(SOURCE_NETWORK, 'no_solution', tracks=tracks,
                                   motion_px=motion_px)
        inlier = mask.reshape(-1).astype(bool)
        k_inv = np.linalg.inv(k)
        previous_n = (k_inv @ np.c_[previous_px, np.ones(tracks)].T)[:2].T[inlier]
        current_n = (k_inv @ np.c_[current_px, np.ones(tracks)].T)[:2].T[inlier]
        prior_rotation, prior_t = prior[:3, :3], prior[:3, 3]
        candidates = []
        for rotation, translation in essential_solutions(essential):
            front = in_front(rotation, translation, previous_n, current_n)
            candidates.append((int(front.sum()), rotation, translation, front))
        # Chirality first; between solutions it cannot tell apart (within 10 % of the best
        # count: several essential matrices, a near-planar scene) the prior picks.
        most = max(c[0] for c in candidates)
        close = [c for c in candidates if c[0] >= 0.9 * most]
        count, rotation, direction, front = min(
            close, key=lambda c: rotation_angle_deg(c[1].T @ prior_rotation))
        if cfg.refine_iterations and count >= 8:
            rotation, direction = refine_two_view(
                rotation, direction, previous_n[front], current_n[front], float(k[0, 0]),
                cfg.threshold_px * scale, cfg.refine_iterations)
        derotated = derotated_motion_px(previous_px[inlier], current_px[inlier], k, rotation)
        parallax_px = float(np.median(derotated)) / scale
        common = {'tracks': tracks, 'inliers': count, 'parallax_px': parallax_px,
                  'motion_px': motion_px, 'essential_inliers': inlier}
        if count < cfg.min_inliers:
            return GeometricMotion(SOURCE_NETWORK, 'few_inliers', **common)
        if rotation_angle_deg(rotation.T @ prior_rotation) > cfg.max_prior_rotation_deg:
            return GeometricMotion(SOURCE_NETWORK, 'prior_disagrees', **common)
        if parallax_px < cfg.min_parallax_px:
            # Pure rotation (or creeping): the direction is not observable, the rotation is.
            return GeometricMotion(SOURCE_GEOMETRY_ROTATION, 'pure_rotation',
                                   rotation=rotation, **common)
        axis_deg = angle_between_deg(direction, prior_t)
        # A prior step too short to have a direction (the network standing still) cannot veto.
        if (np.linalg.norm(prior_t) >= PRIOR_MIN_STEP
                and min(axis_deg, 180.0 - axis_deg) > cfg.max_prior_direction_deg):
            return GeometricMotion(SOURCE_NETWORK, 'prior_disagrees', **common)
        previous_in = to_input_px(previous_px[inlier][front], scale)
        current_in = to_input_px(current_px[inlier][front], scale)
        return GeometricMotion(SOURCE_GEOMETRY, '', rotation=rotation,
                               direction=direction / np.linalg.norm(direction),
                               previous_px=previous_in, current_px=current_in, **common)
