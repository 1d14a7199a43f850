"""The geometric stage (issue 30): known answers on rendered frames with exact poses.

The synthetic world at 640 x 192 (:mod:`synthetic_scenes`): a drive, the same frame repeated, a
stop with traffic, a turn on the spot and a lorry filling a third of the frame. The stage gets
the exact motion as its prior (the network's role) unless a test says otherwise; its answer is
compared with the exact motion. Frames: ``camera_T_previous`` maps the previous optical frame
into the current one.
"""

from pathlib import Path
import sys

import numpy as np
import pytest

from tcsfm_ros.core.config_model import ConfigError
from tcsfm_ros.core.geometric import (FALLBACKS, GeometricStage, GeometryConfig,
                                      SOURCE_GEOMETRY,
                                      SOURCE_GEOMETRY_ROTATION, SOURCE_NETWORK,
                                      SOURCE_STANDING)
from tcsfm_ros.core.motion import angle_between_deg, rotation_angle_deg

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synthetic_scenes as scenes  # noqa: E402,I100

#: The issue's bounds: rotation per frame (deg), standing still (m).
MAX_ROTATION_ERROR_DEG = 0.05
MAX_STANDING_M = 1e-3
#: The pure rotation's bound (deg).
MAX_TURN_ERROR_DEG = 0.1


def _stage(**settings) -> GeometricStage:
    return GeometricStage(GeometryConfig(mode='essential', **settings))


def _run(sequence, images, priors):
    """Return the stage's :class:`GeometricMotion` of every pair of ``images`` (first: None)."""
    stage, k = _stage(), scenes.k_matrix(sequence)
    assert stage.estimate(images[0], k, None).fallback == 'first_frame'
    return [stage.estimate(image, k, prior) for image, prior in zip(images[1:], priors)]


def _errors(answers, truths):
    """Return ``(rotation errors deg, direction errors deg)`` of geometric answers."""
    rotation = [rotation_angle_deg(a.rotation.T @ t[:3, :3]) for a, t in zip(answers, truths)]
    direction = [angle_between_deg(a.direction, t[:3, 3]) for a, t in zip(answers, truths)]
    return np.array(rotation), np.array(direction)


def _off_by(transform: np.ndarray, angle_deg: float) -> np.ndarray:
    """Return ``transform`` with its rotation and its direction turned by ``angle_deg``."""
    turn = scenes.yaw_T(np.radians(angle_deg))
    out = transform.copy()
    out[:3, :3] = turn[:3, :3] @ transform[:3, :3]
    out[:3, 3] = turn[:3, :3] @ transform[:3, 3]
    return out


@pytest.fixture(scope='module')
def drive():
    """Return ``(sequence, frames, exact camera_T_previous of each pair)``."""
    sequence, frames = scenes.drive()
    truths = [scenes.camera_T_previous(sequence, i) for i in range(1, len(frames))]
    return sequence, frames, truths


@pytest.fixture(scope='module')
def drive_answers(drive):
    sequence, frames, truths = drive
    return _run(sequence, [f.image for f in frames], truths)


def test_config_rejects_bad_values_naming_the_field():
    assert GeometryConfig().mode == 'off' and GeometryConfig(mode=False).mode == 'off'
    for name, value in (('mode', 'five_point'), ('step', 'lidar'), ('estimator', 'eight_point'),
                        ('road_region', 'sky'), ('corners', 7), ('corners', 10.0),
                        ('window_px', 4), ('levels', True), ('min_inliers', 4),
                        ('image_scale', 1.5), ('image_scale', 0.0), ('threshold_px', -1.0),
                        ('standing_px', float('nan')), ('max_prior_direction_deg', 91.0),
                        ('max_step_m', '5'), ('seed_flow', 1)):
        with pytest.raises(ConfigError, match=rf'^geometry\.{name}: '):
            GeometryConfig(**{name: value})


def test_drive_rotation_and_direction_per_frame(drive, drive_answers):
    """Rotation within 0.05 deg in every pair of the drive (measured 0.021-0.039 deg)."""
    _, _, truths = drive
    assert [a.source for a in drive_answers] == [SOURCE_GEOMETRY] * len(truths)
    assert all(a.fallback == '' and a.inliers >= 100 for a in drive_answers)
    rotation, direction = _errors(drive_answers, truths)
    assert rotation.max() <= MAX_ROTATION_ERROR_DEG, rotation
    # Forward motion at 1.25 m per frame: the direction is the weaker part (0.24-0.77 deg).
    assert direction.max() <= 2.0 and np.median(direction) <= 1.0, direction
    for answer in drive_answers:
        assert np.linalg.norm(answer.direction) == pytest.approx(1.0)
        assert answer.previous_px.shape == answer.current_px.shape == (answer.inliers, 2)
        assert answer.parallax_px > 1.0 and answer.motion_px > answer.parallax_px


def test_a_prior_a_few_degrees_off_gives_the_same_geometric_answer(drive, drive_answers):
    """The prior only picks among the decompositions and vetoes: 3 deg off changes nothing."""
    sequence, frames, truths = drive
    off = _run(sequence, [f.image for f in frames], [_off_by(t, 3.0) for t in truths])
    assert [a.source for a in off] == [SOURCE_GEOMETRY] * len(truths)
    for exact, shifted in zip(drive_answers, off):
        assert np.allclose(exact.rotation, shifted.rotation, rtol=0.0, atol=1e-9)
        assert np.allclose(exact.direction, shifted.direction, rtol=0.0, atol=1e-9)
    # A prior 10 deg off (more than geometry.max_prior_rotation_deg) vetoes the answer.
    vetoed = _run(sequence, [f.image for f in frames[:3]], [_off_by(t, 10.0) for t in truths])
    assert [(a.source, a.fallback) for a in vetoed] == [(SOURCE_NETWORK, 'prior_disagrees')] * 2
    assert all(a.rotation is None and a.inliers > 0 for a in vetoed)


def test_drive_rotation_per_frame_on_a_second_seed():
    sequence, frames = scenes.drive(scenes.FLAT_ROAD_SEED)
    truths = [scenes.camera_T_previous(sequence, i) for i in range(1, len(frames))]
    answers = _run(sequence, [f.image for f in frames], truths)
    assert all(a.source == SOURCE_GEOMETRY for a in answers)
    rotation, _ = _errors(answers, truths)
    assert rotation.max() <= MAX_ROTATION_ERROR_DEG, rotation


def test_the_same_frame_repeated_is_standing_still(drive):
    sequence, frames, _ = drive
    stage, k = _stage(), scenes.k_matrix(sequence)
    stage.estimate(frames[0].image, k, None)
    stage.estimate(frames[1].image, k, scenes.camera_T_previous(sequence, 1))
    for _ in range(3):  # a network that sees a little motion does not matter
        answer = stage.estimate(frames[1].image, k, _off_by(np.eye(4), 0.5))
        assert (answer.source, answer.fallback) == (SOURCE_STANDING, 'low_parallax')
        assert answer.motion_px < 0.01 and answer.tracks >= 100  # KLT's own stop: 2e-4 px
        assert np.array_equal(answer.rotation, np.eye(3))
        assert np.linalg.norm(answer.direction) < MAX_STANDING_M
    # Driving on again: the geometry answers again.
    answer = stage.estimate(frames[2].image, k, scenes.camera_T_previous(sequence, 2))
    assert answer.source == SOURCE_GEOMETRY


def test_a_rendered_stop_with_traffic_is_standing_still():
    """At a stop two cars pass (their pixels change); the camera stands: zero motion."""
    sequence, frames = scenes.stop_with_traffic()
    assert all(f.moving.any() for f in frames)
    assert not np.array_equal(frames[0].moving, frames[1].moving)  # the cars moved
    stage, k = _stage(), scenes.k_matrix(sequence)
    stage.estimate(frames[0].image, k, None)
    for frame in frames[1:]:
        truth = scenes.camera_T_previous(sequence, frame.index)
        assert np.linalg.norm(truth[:3, 3]) < 1e-9
        answer = stage.estimate(frame.image, k, truth)
        assert (answer.source, answer.fallback) == (SOURCE_STANDING, 'low_parallax')
        assert answer.motion_px < 0.15 and np.linalg.norm(answer.direction) < MAX_STANDING_M


@pytest.mark.parametrize('prior_off_deg', [0.0, 3.0])
def test_a_turn_on_the_spot_gives_the_rotation_alone(prior_off_deg):
    """3 deg per frame about the vertical, no translation: no direction, the rotation exact."""
    sequence, images, truth = scenes.turn_on_the_spot()
    answers = _run(sequence, images, [_off_by(truth, prior_off_deg)] * (len(images) - 1))
    rotations = 0
    for answer in answers:
        assert answer.source in (SOURCE_GEOMETRY_ROTATION, SOURCE_NETWORK)
        assert answer.fallback in FALLBACKS and answer.direction is None
        if answer.source == SOURCE_GEOMETRY_ROTATION:
            assert answer.fallback == 'pure_rotation' and answer.parallax_px < 1.0
            error = rotation_angle_deg(answer.rotation.T @ truth[:3, :3])
            assert error <= MAX_TURN_ERROR_DEG, error  # measured 0.005-0.012 deg
            rotations += 1
    assert rotations == len(answers)  # measured: every pair


@pytest.fixture(scope='module')
def lorry_answers():
    sequence, frames = scenes.drive_behind_a_lorry()
    truths = [scenes.camera_T_previous(sequence, i) for i in range(1, len(frames))]
    return frames, truths, _run(sequence, [f.image for f in frames], truths)


def test_the_lorry_fills_a_third_of_the_frame_and_its_tracks_are_outliers(lorry_answers):
    frames, truths, answers = lorry_answers
    cover = np.array([f.moving.mean() for f in frames])
    assert 0.25 <= cover.min() and cover.max() <= 0.4 and abs(cover.mean() - 1 / 3) < 0.05
    assert [a.source for a in answers] == [SOURCE_GEOMETRY] * len(answers)
    for frame, answer in zip(frames[1:], answers):
        columns, rows = np.round(answer.current_px).astype(int).T
        on_lorry = frame.moving[rows, columns]
        assert on_lorry.sum() <= 0.05 * len(on_lorry)  # measured 0 of 77-167


@pytest.mark.parametrize('part', [pytest.param(0, id='rotation'),
                                  pytest.param(1, id='direction')])
def test_the_lorry_moves_the_error_by_at_most_a_fifth(drive, drive_answers, lorry_answers,
                                                      part):
    """The mean error over the drive's pairs with the lorry <= 1.2 x without it.

    Over the pairs after the first: the first frame's corners are detected before anything is
    known of the lorry (a third of them on it); from then on the essential matrix's outliers
    are dropped and no new corner is detected near them, so the corner budget goes to the
    static scene (measured, rotation: 0.025 against 0.024 deg; direction within the bound).
    The first pair itself stays within twice the drive's bound (0.081 deg against 0.044 deg
    without the lorry: the hidden third of the scene).
    """
    _, _, truths = drive
    without = _errors(drive_answers, truths)[part]
    _, lorry_truths, answers = lorry_answers
    with_lorry = _errors(answers, lorry_truths)[part]
    if part == 0:
        assert with_lorry[0] <= 2 * MAX_ROTATION_ERROR_DEG, with_lorry
    with_lorry, without = with_lorry[1:], without[1:]
    assert with_lorry.mean() <= 1.2 * without.mean(), (with_lorry, without)
