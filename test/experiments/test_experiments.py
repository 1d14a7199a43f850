"""The paper's experiments: each runs and writes md + png; known answers with exact depth."""

import json

import numpy as np
import pytest
import torch

from tcsfm_ros import experiments as ex
from tcsfm_ros.cli import experiment as experiment_cli
from tcsfm_ros.cli.main import main
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import (Config, EgomotionConfig, ModelConfig, Parameterisation,
                                   PFTConfig)
from tcsfm_ros.core.coupling import target_T_source_from_vector
from tcsfm_ros.evaluation.heldout import HeldoutSet, render_heldout

HEIGHT, WIDTH = 64, 192
# Two short held-out-like routes at the tiny model's size, no moving cars (a static scene:
# the exact depth and motion explain the target exactly).
TINY_SET = HeldoutSet(seeds=(901, 902), frames=60, width=WIDTH, height=HEIGHT, moving_objects=0)


def _model(iterations=2, parameterisation=Parameterisation.SE3_EXP, seed=0):
    """Return a randomly initialised tiny model (visible, non-zero pose outputs)."""
    torch.manual_seed(seed)
    config = Config(model=ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=8,
                                      egomotion_channels=(16,) * 7,
                                      parameterisation=parameterisation),
                    egomotion=EgomotionConfig(iterations=iterations),
                    pft=PFTConfig(epochs=2, average_last=1))
    depth, egomotion = build_networks(config.model)
    torch.nn.init.normal_(egomotion.pose_pred.weight, std=0.05)
    return ex.Model(f'{iterations}-iter', config, depth.eval(), egomotion.eval())


@pytest.fixture(scope='module')
def segments():
    return ex.heldout_segments(frames=6, segment_length=3, heldout=TINY_SET)


@pytest.fixture(scope='module')
def pairs(segments):
    return ex.make_pairs(segments, _model().config.model, 1)


def test_segments_move_and_pairs_carry_the_true_motion(segments, pairs):
    assert len(segments) == 2 and {s.seed for s in segments} == {901, 902}
    assert all(s.origin == 'rendered' and len(s.indices) == 3 for s in segments)
    assert len(pairs) == 4 and all(p.stride == 1 for p in pairs)
    for pair in pairs:
        assert pair.target.shape == (1, 3, HEIGHT, WIDTH)
        assert pair.target_depth.shape == (1, 1, HEIGHT, WIDTH)
        forward = -float(pair.target_T_source[0, 2, 3])
        assert forward > 0.2  # driving forward gives t_z < 0 in target_T_source
    strided = ex.make_pairs(segments, _model().config.model, 2)
    assert len(strided) == 2 and all(p.stride == 2 for p in strided)


def test_a_stamped_rendered_set_is_read_from_disk(tmp_path):
    small = HeldoutSet(seeds=(903,), frames=12, width=WIDTH, height=HEIGHT, moving_objects=0)
    render_heldout(small, tmp_path)
    read = ex.heldout_segments(4, 4, heldout=small, root=tmp_path)
    rendered = ex.heldout_segments(4, 4, heldout=small)
    assert read[0].origin == 'disk' and rendered[0].origin == 'rendered'
    assert read[0].indices == rendered[0].indices
    np.testing.assert_array_equal(read[0].images[1], rendered[0].images[1])
    np.testing.assert_allclose(read[0].depths[1], rendered[0].depths[1], atol=1 / 256)
    np.testing.assert_allclose(read[0].world_T_camera, rendered[0].world_T_camera, atol=1e-5)
    assert read[0].intrinsics.fx == pytest.approx(rendered[0].intrinsics.fx, rel=1e-5)


@pytest.mark.parametrize('parameterisation', list(Parameterisation))
def test_the_true_vector_reproduces_the_true_motion(pairs, parameterisation):
    model = _model(parameterisation=parameterisation)
    for pair in pairs:
        xi = ex.true_xi(model, pair)
        motion = target_T_source_from_vector(xi.double(), parameterisation)
        torch.testing.assert_close(motion, pair.target_T_source, atol=1e-5, rtol=0)
        error = ex.pose_error(model, xi, pair)
        assert error.rotation_deg < 1e-2 and error.translation_direction_deg < 1e-2
        assert error.translation_norm_error_m < 1e-5


def test_axis_offsets_invert(pairs):
    model = _model()
    truth = ex.true_xi(model, pairs[0])
    for axis, offsets in (('forward', [-0.5, 0.0, 0.7]), ('yaw', [-2.0, 1.5])):
        moved = ex.along_axis(model, truth, offsets, axis)
        back = [ex.axis_coordinate(model, moved[i:i + 1], truth, axis) for i in range(len(moved))]
        np.testing.assert_allclose(back, offsets, atol=1e-5)


def test_the_exact_depth_loss_curve_has_its_minimum_at_the_truth(pairs):
    # A textured synthetic pair, exact depth: the true pose is the photometric optimum along
    # forward translation and yaw; moving off it along either axis costs.
    model = _model()
    for pair in pairs[:2]:
        truth = ex.true_xi(model, pair)
        for axis, offsets in (('forward', np.linspace(-0.6, 0.6, 13)),
                              ('yaw', np.linspace(-3.0, 3.0, 13))):
            curve = ex.photometric_losses(model, pair, pair.target_depth,
                                          ex.along_axis(model, truth, offsets, axis))
            assert offsets[int(np.argmin(curve))] == 0.0, (axis, curve)
            assert curve[0] > curve[6] and curve[-1] > curve[6]
    result = ex.loss_curves(model, pairs[:1], forward_range_m=0.6, yaw_range_deg=3.0,
                            points=13)
    for part in result.series['axes']:
        assert part['offsets'][int(np.argmin(part['exact_depth']))] == 0.0
        assert len(part['marker_offsets']) == model.trained_iterations


def test_a_scaled_exact_depth_warps_like_the_scaled_translation(pairs):
    # Scale invariance of the warp: depth k D with translation k t is the same warp as (D, t),
    # so the photometric optimum of the translation follows the depth scale exactly.
    model = _model()
    pair = pairs[0]
    truth = ex.true_xi(model, pair)
    base = ex.photometric_loss(model, pair, pair.target_depth, truth)
    optimum = ex.photometric_optimum_scale(model, pair, pair.target_depth, truth)
    assert optimum == pytest.approx(1.0, abs=0.08)  # a flat valley along the motion
    for k in (0.5, 2.0):
        scaled = truth.clone()
        scaled[:, :3] *= k
        assert ex.photometric_loss(model, pair, k * pair.target_depth, scaled) == \
            pytest.approx(base, abs=1e-5)
        ratio = ex.photometric_optimum_scale(model, pair, k * pair.target_depth, truth) / optimum
        assert ratio == pytest.approx(k, rel=0.01)


def test_depth_scale_response_pass_one_never_sees_the_depth(pairs):
    one, two = _model(1), _model(2)
    result = ex.depth_scale_response([one, two], pairs, scales=(0.5, 1.0, 2.0),
                                     reference_pairs=1)
    for line in result.series['lines']:
        for per_pass in line['ratio_per_pass']:
            assert per_pass[0] == pytest.approx(1.0, abs=1e-6)
    one_line, two_line = result.series['lines']
    assert one_line['ratio_final'] == pytest.approx([1.0, 1.0, 1.0], abs=1e-6)
    assert two_line['ratio_final'][1] == pytest.approx(1.0, abs=1e-6)
    assert result.series['reference'] == pytest.approx([0.5, 1.0, 2.0], rel=0.01)


def test_a_zero_perturbation_equals_the_unperturbed_run(pairs):
    model = _model(2)
    result = ex.perturbation(model, pairs[:2], forward_offsets_m=(0.0, 0.5),
                             yaw_offsets_deg=(0.0, 2.0), iterations=3)
    for part in result.series['axes']:
        default, zero, moved = part['lines']
        assert default['offset'] is None and zero['offset'] == 0.0
        np.testing.assert_allclose(zero['mean_abs_error'], default['mean_abs_error'],
                                   atol=1e-4)
        assert len(default['mean_abs_error']) == 4  # pass 0 (the start) and passes 1..3
    yaw = result.series['axes'][1]['lines']
    # pass 0 is the error of the initial pose itself: 2 degrees more than the identity's.
    assert yaw[2]['mean_abs_error'][0] == pytest.approx(
        yaw[0]['mean_abs_error'][0] + 2.0, abs=0.5)


def test_the_ablation_reuses_the_passes_of_the_longest_run(pairs):
    model = _model(2)
    result = ex.iteration_ablation([model], pairs[:2], test_iterations=(1, 3), pft=(False,))
    records = [r for r in result.records if r['test_iterations'] == 1]
    depth = ex.model_depth(model, pairs[0])
    single = ex.pose_error(model, ex.egomotion(model, pairs[0], depth, 1).xi, pairs[0])
    assert records[0]['rotation_deg'] == pytest.approx(single.rotation_deg, abs=1e-6)
    assert records[0]['translation_norm_m'] == pytest.approx(single.translation_norm_m,
                                                             abs=1e-6)


def test_every_experiment_runs_and_writes_md_and_png(tmp_path, segments):
    model, one = _model(2), _model(1, seed=1)
    settings = ex.Settings(frames=6, strides=(1, 2), test_iterations=(1, 2), ablation_pairs=2,
                           pft_epochs=1, perturbation_iterations=2, forward_offsets_m=(0.0,),
                           yaw_offsets_deg=(1.0,), scales=(0.5, 1.0), reference_pairs=1,
                           curve_pairs=1,
                           curve_points=5)
    results = ex.run_experiments(list(ex.EXPERIMENTS), model, segments, tmp_path, settings, one)
    assert [r.name for r in results] == list(ex.EXPERIMENTS)
    for result in results:
        text = (tmp_path / f'{result.name}.md').read_text()
        assert text.startswith(f'## {result.title}') and '|---|' in text
        png = (tmp_path / f'{result.name}.png').read_bytes()
        assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) < 200_000
        data = json.loads((tmp_path / f'{result.name}.json').read_text())
        assert data['tables'] and data['name'] == result.name
    ablation = results[0].tables[0]
    assert len(ablation.rows) == 2 * 2 * 2  # models x test iterations x PFT off/on
    assert {row[3] for row in ablation.rows} == {'off', 'on'}
    assert (tmp_path / 'experiments.md').read_text().count('\n## ') == len(ex.EXPERIMENTS)


def test_the_command_line(tmp_path):
    assert experiment_cli.EXPERIMENTS == ex.EXPERIMENTS
    config = _model(2).config
    depth, egomotion = build_networks(config.model)
    save_checkpoint(tmp_path / 'tiny.pt', config, depth, egomotion)
    out = tmp_path / 'out'
    status = main(['experiment', 'depth-scale', '--model', str(tmp_path / 'tiny.pt'),
                   '--frames', '3', '--max-stride', '2', '--out', str(out),
                   '--heldout-root', str(tmp_path / 'absent')])
    assert status == 0
    assert (out / 'depth-scale.md').exists() and (out / 'depth-scale.png').exists()
    assert main(['experiment', 'depth-scale', '--model', str(tmp_path / 'missing.pt'),
                 '--out', str(out)]) == 2
