"""Motion priors (issue 25): exact arcs pass unchanged, off-arc motion is put on the arc.

Known answers: a base that keeps its steering moves on a circle of radius r; over an arc of
length s its heading turns yaw = s / r and it ends at ``(r sin(yaw), r (1 - cos(yaw)))``
(left turn; mirrored for a right turn, negated s for reverse). The camera sees
``camera_T_base previous_T_base base_T_camera``.
"""

import math
from pathlib import Path
import sys

import numpy as np
import pytest
import torch

from tcsfm_ros.core.config import (CameraConfig, Config, ConfigError, EgomotionConfig,
                                   ModelConfig, Parameterisation, ScaleConfig)
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.motion import (arc_direction, base_motion, camera_motion, MotionConfig,
                                   MotionModel, MotionPrior, nonholonomic_motion,
                                   planar_motion)
from tcsfm_ros.core.tracker import base_T_camera_matrix, Tracker

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle import (HEIGHT, INTRINSICS, MAX_DEPTH, MIN_DEPTH, oracle_networks,  # noqa: E402,I100
                    render_sequence, WIDTH)

LEVEL = base_T_camera_matrix(CameraConfig())


def _pitched_camera() -> np.ndarray:
    """Return a camera 1.6 m up, 1.2 m forward, 0.3 m left, pitched down 8 deg, rolled 3 deg."""
    optical = se3.rotation_from_rpy(-math.pi / 2, 0.0, -math.pi / 2).numpy()
    tilt = se3.rotation_from_rpy(math.radians(3.0), math.radians(8.0), 0.0).numpy()
    rpy = se3.rpy_from_rotation(tilt @ optical)
    camera = CameraConfig(base_T_camera_xyz=(1.2, 0.3, 1.6), base_T_camera_rpy=rpy)
    matrix = base_T_camera_matrix(camera)
    assert np.allclose(matrix[:3, :3], tilt @ optical, atol=1e-12)
    return matrix


PITCHED = _pitched_camera()


def _arc(radius: float, arc_m: float, left: bool = True) -> np.ndarray:
    """Return ``previous_T_base`` ``[4,4]`` of ``arc_m`` metres (negative: reverse) on a circle."""
    if math.isinf(radius):
        yaw, x, y = 0.0, arc_m, 0.0
    else:
        yaw = arc_m / radius
        x, y = radius * math.sin(yaw), radius * (1.0 - math.cos(yaw))
    sign = 1.0 if left else -1.0
    out = np.eye(4)
    out[:3, :3] = se3.rotation_from_rpy(0.0, 0.0, sign * yaw).numpy()
    out[:3, 3] = (x, sign * y, 0.0)
    return out


def _prior(model='nonholonomic', base_T_camera=LEVEL, **fields) -> MotionPrior:
    return MotionPrior(MotionConfig(model=model, **fields), base_T_camera)


def test_the_arc_direction_is_the_chord_of_the_circle():
    for radius in (3.0, 10.0, 50.0):
        for arc_m in (0.4, 1.5, 4.0):
            step = _arc(radius, arc_m)
            yaw = arc_m / radius
            chord = step[:2, 3] / np.linalg.norm(step[:2, 3])
            assert np.allclose(chord, arc_direction(yaw), atol=1e-12)
            assert se3.rpy_from_rotation(step[:3, :3])[2] == pytest.approx(yaw, abs=1e-12)
    assert np.allclose(arc_direction(0.0), (1.0, 0.0))
    roll, pitch, yaw = 0.1, -0.2, 2.5
    assert np.allclose(se3.rpy_from_rotation(se3.rotation_from_rpy(roll, pitch, yaw).numpy()),
                       (roll, pitch, yaw), atol=1e-12)


@pytest.mark.parametrize('camera', [LEVEL, PITCHED], ids=['level', 'pitched_rolled_offset'])
@pytest.mark.parametrize('model', ['free', 'planar', 'nonholonomic'])
def test_exact_arcs_pass_unchanged(camera, model):
    prior = _prior(model, camera)
    for radius in (4.0, 15.0, 80.0, math.inf):
        for left in (True, False):
            for arc_m in (0.3, 1.0, 2.5):
                previous_T_camera = camera_motion(_arc(radius, arc_m, left), camera)
                out, fields = prior.apply(previous_T_camera)
                assert np.allclose(out, previous_T_camera, atol=1e-9), (radius, left, arc_m)
                if model != 'free':
                    assert fields['motion_translation_change_deg'] < 1e-5
                    assert fields['motion_rotation_change_deg'] < 1e-5
                    assert not fields['motion_contradiction']
    assert prior.contradictions == 0


def test_the_camera_motion_round_trips_through_the_base_frame():
    step = _arc(12.0, 1.3, left=False)
    previous_T_camera = camera_motion(step, PITCHED)
    assert np.allclose(base_motion(previous_T_camera, PITCHED), step, atol=1e-12)
    # The pitched camera sees the forward arc as motion with a vertical (optical y) part.
    assert abs(previous_T_camera[1, 3]) > 0.1


@pytest.mark.parametrize('camera', [LEVEL, PITCHED], ids=['level', 'pitched_rolled_offset'])
def test_a_sideways_corrupted_step_is_put_on_the_arc_with_its_length(camera):
    prior = _prior('nonholonomic', camera)
    for left in (True, False):
        for sideways_m, counted in ((0.15, False), (0.9, True)):
            truth = _arc(20.0, 1.2, left)
            corrupted = truth.copy()
            corrupted[1, 3] += sideways_m
            before = prior.contradictions
            out, fields = prior.apply(camera_motion(corrupted, camera))
            step = base_motion(out, camera)
            length = np.linalg.norm(corrupted[:3, 3])
            assert np.linalg.norm(step[:3, 3]) == pytest.approx(length, rel=1e-12)
            assert np.allclose(step[:3, :3], truth[:3, :3], atol=1e-12)  # the yaw it trusts
            assert np.allclose(step[:3, 3] / length,
                               truth[:3, 3] / np.linalg.norm(truth[:3, 3]), atol=1e-9)
            cosine = np.dot(corrupted[:3, 3], truth[:3, 3]) / (
                length * np.linalg.norm(truth[:3, 3]))
            assert fields['motion_translation_change_deg'] == pytest.approx(
                math.degrees(math.acos(cosine)), abs=1e-6)
            assert fields['motion_contradiction'] is counted
            assert prior.contradictions == before + int(counted)


def test_planar_clamps_tilt_and_climb_and_keeps_the_length():
    step = np.eye(4)
    step[:3, :3] = se3.rotation_from_rpy(0.05, -0.03, 0.2).numpy()
    step[:3, 3] = (1.0, 0.1, 0.3)
    out = planar_motion(step, max_tilt_rad=0.01, max_climb=0.05)
    roll, pitch, yaw = se3.rpy_from_rotation(out[:3, :3])
    assert (roll, pitch, yaw) == pytest.approx((0.01, -0.01, 0.2), abs=1e-12)
    length = np.linalg.norm(step[:3, 3])
    assert np.linalg.norm(out[:3, 3]) == pytest.approx(length, rel=1e-12)
    assert out[2, 3] == pytest.approx(0.05 * length, rel=1e-12)
    assert out[1, 3] / out[0, 3] == pytest.approx(0.1, rel=1e-12)  # heading of the chord kept
    strict = planar_motion(step, 0.0, 0.0)
    assert se3.rpy_from_rotation(strict[:3, :3])[:2] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert strict[2, 3] == 0.0
    # Within the tolerance nothing changes (a real slope, a pitching body).
    gentle = np.eye(4)
    gentle[:3, :3] = se3.rotation_from_rpy(0.002, 0.004, -0.1).numpy()
    gentle[:3, 3] = (0.8, -0.04, 0.02)
    assert np.array_equal(planar_motion(gentle, math.radians(0.5), 0.05), gentle)
    # A purely vertical estimate: the horizontal remainder goes along the arc direction.
    up = np.eye(4)
    up[:3, :3] = se3.rotation_from_rpy(0.0, 0.0, 0.3).numpy()
    up[2, 3] = 1.0
    out = planar_motion(up, 0.0, 0.0)
    assert np.allclose(out[:3, 3], (*arc_direction(0.3), 0.0), atol=1e-12)


def test_planar_keeps_a_sideways_step_that_nonholonomic_corrects():
    sideways = _arc(30.0, 1.0)
    sideways[:3, 3] = (0.2, 1.0, 0.0)
    out, fields = _prior('planar').apply(camera_motion(sideways, LEVEL))
    assert np.allclose(base_motion(out, LEVEL), sideways, atol=1e-12)
    assert not fields['motion_contradiction']
    out, fields = _prior('nonholonomic').apply(camera_motion(sideways, LEVEL))
    assert fields['motion_contradiction']
    assert np.allclose(base_motion(out, LEVEL)[:2, 3],
                       math.hypot(0.2, 1.0) * arc_direction(1.0 / 30.0), atol=1e-12)


@pytest.mark.parametrize('camera', [LEVEL, PITCHED], ids=['level', 'pitched_rolled_offset'])
def test_reverse_is_kept_only_with_allow_reverse_after_the_hysteresis(camera):
    backwards = [_arc(10.0, -0.8, left) for left in (True, False, True, True, False)]
    forced = _prior('nonholonomic', camera)
    for step in backwards:
        out, fields = forced.apply(camera_motion(step, camera))
        result = base_motion(out, camera)
        assert np.allclose(result[:3, :3], step[:3, :3], atol=1e-12)
        assert np.allclose(result[:2, 3], -step[:2, 3], atol=1e-9)  # forward, same length
        assert fields['motion_contradiction'] and not fields['motion_reverse']
        assert fields['motion_translation_change_deg'] == pytest.approx(180.0, abs=1e-4)
    assert forced.contradictions == len(backwards)

    reversing = _prior('nonholonomic', camera, allow_reverse=True, reverse_frames=3)
    kept = []
    for step in backwards + [_arc(10.0, 0.8)]:
        out, fields = reversing.apply(camera_motion(step, camera))
        kept.append(np.allclose(out, camera_motion(step, camera), atol=1e-9))
    # Two frames against the forward direction are flipped; the third switches to reverse,
    # and one forward frame after that is flipped back to reverse (the hysteresis again).
    assert kept == [False, False, True, True, True, False]
    assert fields['motion_reverse'] and reversing.contradictions == 3
    reversing.reset()
    assert reversing.direction == 1 and reversing.contradictions == 0


def test_short_steps_neither_vote_nor_count():
    prior = _prior('nonholonomic', allow_reverse=True, reverse_frames=1, min_step_m=0.05)
    creep = _arc(5.0, -0.02)
    out, fields = prior.apply(camera_motion(creep, LEVEL))
    assert not fields['motion_contradiction'] and prior.direction == 1
    assert np.allclose(base_motion(out, LEVEL)[:2, 3], -creep[:2, 3], atol=1e-12)
    out, fields = prior.apply(camera_motion(_arc(5.0, -0.5), LEVEL))
    assert fields['motion_reverse'] and not fields['motion_contradiction']


def test_a_non_finite_motion_passes_untouched_and_does_not_vote():
    prior = _prior('nonholonomic', allow_reverse=True, reverse_frames=1)
    broken = np.full((4, 4), np.nan)
    out, fields = prior.apply(broken)
    assert out is broken and math.isnan(fields['motion_translation_change_deg'])
    assert prior.direction == 1 and prior.contradictions == 0


def test_free_is_the_identity_and_reports_no_prior():
    step = _arc(7.0, 1.0)
    step[1, 3] += 2.0
    out, fields = _prior('free').apply(step)
    assert out is step and math.isnan(fields['motion_translation_change_deg'])
    assert fields['motion_contradictions'] == 0 and not fields['motion_contradiction']


def test_config_section_defaults_overrides_and_named_errors():
    config = Config()
    assert config.motion.model is MotionModel.FREE and not config.motion.allow_reverse
    assert config.to_dict()['motion']['model'] == 'free'
    changed = config.with_overrides({'motion.model': 'nonholonomic', 'motion.allow_reverse': True,
                                     'motion.reverse_frames': 5})
    assert changed.motion.model is MotionModel.NONHOLONOMIC and changed.motion.reverse_frames == 5
    assert Config.from_dict(changed.to_dict()) == changed
    for name, value in (('model', 'sideways'), ('max_tilt_deg', -1.0), ('max_climb', 2.0),
                        ('reverse_frames', 0), ('allow_reverse', 'yes'),
                        ('contradiction_deg', float('nan')), ('min_step_m', True)):
        with pytest.raises(ConfigError, match=f'motion.{name}'):
            config.with_overrides({f'motion.{name}': value})
    with pytest.raises(ValueError, match='direction'):
        nonholonomic_motion(np.eye(4), 0.0, 0.0, direction=0)


def _track(images, depths, poses, model):
    """Run the tracker (oracle networks reporting ``poses``' motion) with ``motion.model``."""
    net = ModelConfig(image_height=HEIGHT, image_width=WIDTH, min_depth=MIN_DEPTH,
                      max_depth=MAX_DEPTH)
    config = Config(model=net, egomotion=EgomotionConfig(iterations=2),
                    scale=ScaleConfig(mode='network'), motion=MotionConfig(model=model))
    tracker = Tracker(config, oracle_networks(images, depths, poses, Parameterisation.SE3_EXP))
    return tracker, [tracker.track(1_000_000 * (i + 1), image, INTRINSICS)
                     for i, image in enumerate(images)]


@pytest.fixture(scope='module')
def drive():
    return render_sequence(frames=5)


def test_the_tracker_keeps_an_exact_arc_and_puts_a_slipping_one_on_it(drive):
    images, depths, poses = drive  # 1 m per frame on a left arc (a constant SE(3) twist)
    _, free = _track(images, depths, poses, 'free')
    _, kept = _track(images, depths, poses, 'nonholonomic')
    for a, b in zip(free, kept):
        assert np.allclose(a.odom_T_camera, b.odom_T_camera, atol=1e-5)
        assert not b.motion_contradiction
    assert math.isnan(free[-1].motion_translation_change_deg)
    assert kept[-1].motion_translation_change_deg < 0.01 and kept[-1].motion_contradictions == 0
    # The oracle now reports every step with 0.8 m of sideways slip (optical x = right).
    slip = se3.from_rotation_translation(torch.eye(3, dtype=torch.float64),
                                         torch.tensor([0.8, 0.0, 0.0], dtype=torch.float64))
    slipping = [poses[0]]
    for previous, current in zip(poses[:-1], poses[1:]):
        slipping.append(slipping[-1] @ se3.inverse(previous) @ current @ slip)
    tracker, free = _track(images, depths, slipping, 'free')
    _, fixed = _track(images, depths, slipping, 'nonholonomic')
    for index in range(1, len(images)):
        estimated = base_motion(free[index].previous_T_camera, tracker.base_T_camera)
        corrected = base_motion(fixed[index].previous_T_camera, tracker.base_T_camera)
        assert estimated[1, 3] < -0.7  # sliding right in the base frame
        yaw = se3.rpy_from_rotation(estimated[:3, :3])[2]
        assert yaw == pytest.approx(0.02, abs=1e-4)
        assert np.allclose(corrected[:3, :3], estimated[:3, :3], atol=1e-6)
        assert np.allclose(corrected[:2, 3], np.linalg.norm(estimated[:2, 3])
                           * arc_direction(yaw), atol=1e-5)
        assert fixed[index].motion_contradiction
        # The estimate: the arc's chord, then 0.8 m to the right of the new heading.
        chord = float(np.linalg.norm(poses[1][:3, 3].numpy()))
        expected = chord * arc_direction(yaw) + 0.8 * np.array([math.sin(yaw), -math.cos(yaw)])
        assert np.allclose(estimated[:2, 3], expected, atol=1e-5)
        off_arc = math.degrees(math.acos(np.dot(expected, arc_direction(yaw))
                                         / np.linalg.norm(expected)))
        assert fixed[index].motion_translation_change_deg == pytest.approx(off_arc, abs=0.01)
    assert fixed[-1].motion_contradictions == len(images) - 1


def test_node_parameters_reach_the_motion_section():
    from tcsfm_ros.ros.params import build_config, default_parameters
    values = default_parameters()
    assert values['motion.model'] == 'free' and values['motion.allow_reverse'] is False
    config = build_config(dict(values, **{'motion.model': 'planar', 'motion.max_climb': 0.0}),
                          Config())
    assert config.motion.model is MotionModel.PLANAR and config.motion.max_climb == 0.0
    with pytest.raises(ConfigError, match='motion.reverse_frames'):
        build_config(dict(values, **{'motion.reverse_frames': -2}), Config())


def test_diagnostics_report_the_contradiction_count():
    pytest.importorskip('diagnostic_msgs')
    from tcsfm_ros.ros.diagnostics import Counters, diagnostic_values
    counters = Counters()
    assert diagnostic_values(counters.snapshot(), (0.0, 0, 0, 0, 0, 0), 1.0, 0, 0.0)[
        'motion_contradictions'] == '0'
    counters.add('motion_contradictions', 3)
    assert diagnostic_values(counters.snapshot(), (0.0, 0, 0, 0, 0, 0), 1.0, 0, 0.0)[
        'motion_contradictions'] == '3'
