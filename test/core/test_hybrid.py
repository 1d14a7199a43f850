"""The hybrid motion (issue 30) and the tracker with it: standing still and turning on the spot.

:class:`HybridMotion` on the rendered frames of :mod:`synthetic_scenes` (640 x 192, exact
poses) with the exact motion as the network's, then the :class:`Tracker` with oracle networks
(exact depth and motion, recognised by their pixels) and ``geometry.mode: essential``,
``geometry.step: road``. Frames: ``camera_T_previous`` maps the previous optical frame into the
current one; ``previous_T_camera`` is its inverse.
"""

from pathlib import Path
import sys

import cv2
import numpy as np
import pytest
import torch

from tcsfm_ros.core.config import (Config, EgomotionConfig, InferenceConfig, ModelConfig,
                                   Parameterisation, ScaleConfig)
from tcsfm_ros.core.geometric import GeometryConfig
from tcsfm_ros.core.hybrid import HybridMotion, STEP_SOURCES
from tcsfm_ros.core.motion import rotation_angle_deg
from tcsfm_ros.core.preprocess import network_input
from tcsfm_ros.core.tracker import Tracker

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle import Lookup, MAX_DEPTH, MIN_DEPTH, OracleDepth, OracleEgomotion  # noqa: E402,I100
import synthetic_scenes as scenes  # noqa: E402,I100

MAX_STANDING_M = 1e-3
DOWN = np.array([0.0, 1.0, 0.0])
#: The tracker's network input: half the rendered size (the same aspect ratio).
NETWORK_WIDTH, NETWORK_HEIGHT = 320, 96


def _hybrid(step='road') -> HybridMotion:
    return HybridMotion(GeometryConfig(mode='essential', step=step), 1.65, DOWN)


def _motion(hybrid, image, k, network):
    return hybrid.motion(image, k, network, 1.0, 'network', False, None, k, None)


def test_a_frame_repeated_is_standing_in_the_hybrid():
    sequence, frames = scenes.drive()
    k = scenes.k_matrix(sequence)
    hybrid = _hybrid()
    hybrid.start(frames[0].image, k)
    moving, fields = _motion(hybrid, frames[1].image, k, scenes.camera_T_previous(sequence, 1))
    assert (fields.rotation_source, fields.direction_source) == ('geometry', 'geometry')
    assert fields.step_source in STEP_SOURCES and np.linalg.norm(moving[:3, 3]) > 1.0
    # The network sees 5 cm of motion where there is none: the tracks decide.
    creep = np.eye(4)
    creep[2, 3] = -0.05
    standing, fields = _motion(hybrid, frames[1].image, k, creep)
    assert np.array_equal(standing, np.eye(4))
    assert (fields.rotation_source, fields.direction_source, fields.step_source) == (
        'standing', 'standing', 'standing')
    assert fields.geometry_fallback == 'low_parallax'


def test_a_turn_on_the_spot_keeps_the_network_direction_and_step():
    sequence, images, truth = scenes.turn_on_the_spot()
    k = scenes.k_matrix(sequence)
    hybrid = _hybrid(step='network')
    hybrid.start(images[0], k)
    network = truth.copy()
    network[:3, 3] = [0.0, 0.0, -0.02]  # the network believes in 2 cm of creep
    for image in images[1:]:
        motion, fields = _motion(hybrid, image, k, network)
        assert fields.rotation_source == 'geometry_rotation_only'
        assert (fields.direction_source, fields.step_source) == ('network', 'network')
        assert fields.geometry_fallback == 'pure_rotation'
        assert rotation_angle_deg(motion[:3, :3].T @ truth[:3, :3]) <= 0.1
        assert np.allclose(motion[:3, 3], network[:3, 3])


def _oracle_tracker(sequence, frames, **geometry):
    """Return a tracker whose networks report the exact depth and motion of ``frames``."""
    model = ModelConfig(image_height=NETWORK_HEIGHT, image_width=NETWORK_WIDTH,
                        min_depth=MIN_DEPTH, max_depth=MAX_DEPTH,
                        parameterisation=Parameterisation.SE3_EXP)
    config = Config(model=model, egomotion=EgomotionConfig(iterations=1),
                    inference=InferenceConfig(backend='torch'),  # the oracles are torch's
                    scale=ScaleConfig(mode='network', camera_height_m=1.65),
                    geometry=GeometryConfig(**geometry))
    inputs = [network_input(f.image, f.intrinsics, config).image for f in frames]
    depths = [torch.from_numpy(cv2.resize(f.depth, (NETWORK_WIDTH, NETWORK_HEIGHT),
                                          interpolation=cv2.INTER_NEAREST))[None]
              for f in frames]
    poses = [torch.from_numpy(f.world_T_camera) for f in frames]
    lookup = Lookup(inputs)
    networks = (OracleDepth(lookup, depths),
                OracleEgomotion(lookup, poses, Parameterisation.SE3_EXP))
    return Tracker(config, networks, 'cpu')


@pytest.fixture(scope='module')
def tracked():
    """Track drive frames 0, 1, 2, 2, 2, 3, ..., 6: the camera stands for two frames."""
    sequence, frames = scenes.drive()
    tracker = _oracle_tracker(sequence, frames, mode='essential', step='road')
    order = [0, 1, 2, 2, 2] + list(range(3, len(frames)))
    estimates = [tracker.track(100_000_000 * (n + 1), frames[i].image, frames[i].intrinsics)
                 for n, i in enumerate(order)]
    return sequence, order, estimates


def test_the_tracker_stands_still_on_a_repeated_frame(tracked):
    _, order, estimates = tracked
    assert estimates[0].step_source == 'first_frame'
    for estimate in estimates[3:5]:
        assert np.linalg.norm(estimate.previous_T_camera[:3, 3]) < MAX_STANDING_M
        assert np.allclose(estimate.previous_T_camera[:3, :3], np.eye(3), atol=1e-12)
        assert (estimate.rotation_source, estimate.direction_source,
                estimate.step_source) == ('standing', 'standing', 'standing')
        assert estimate.geometry_fallback == 'low_parallax' and estimate.geometry_tracks > 100
    # The pose does not move while standing.
    assert np.array_equal(estimates[4].odom_T_camera, estimates[2].odom_T_camera)


def test_the_tracker_drives_on_with_the_road_step(tracked):
    sequence, order, estimates = tracked
    for n in (1, 2) + tuple(range(5, len(order))):
        estimate = estimates[n]
        assert (estimate.rotation_source, estimate.direction_source) == ('geometry', 'geometry')
        assert estimate.step_source == 'road' and estimate.road_region == 'corridor'
        truth = np.linalg.inv(scenes.camera_T_previous(sequence, order[n]))
        step = np.linalg.norm(estimate.previous_T_camera[:3, 3])
        # The stage's own rotation and direction (with the exact ones, test_road_step.py: 2 %):
        # measured -1.9 to -0.6 % here, -2.45 % in the drive's last pair without the stop.
        assert abs(step / np.linalg.norm(truth[:3, 3]) - 1.0) <= 0.03
        rotation = estimate.previous_T_camera[:3, :3].T @ truth[:3, :3]
        assert rotation_angle_deg(rotation) <= 0.05
