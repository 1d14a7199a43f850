"""The evaluation runner and ``tcsfm eval``: known answers, oracle tracking, the depth floor."""

import json
import math
from pathlib import Path
import sys

import numpy as np
import pytest
import torch

from tcsfm_ros.cli.main import main
from tcsfm_ros.core.checkpoint import build_networks, load_checkpoint, save_checkpoint
from tcsfm_ros.core.config import Config, EgomotionConfig, ModelConfig, Parameterisation
from tcsfm_ros.core.config import ScaleConfig
from tcsfm_ros.data.kitti import KittiRawDrive
from tcsfm_ros.data.synthetic import read_poses, SyntheticConfig, SyntheticSequence
from tcsfm_ros.evaluation import baselines, kitti_odometry
from tcsfm_ros.evaluation.heldout import load_heldout
from tcsfm_ros.evaluation.runner import (constant_depth_floor, depth_maps_by_row_band,
                                         evaluate_depth_maps, evaluate_odometry, frame_yaws,
                                         pool_odometry, resize_depth, segment_lengths,
                                         track_sequence, yaw_rate_gain)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from oracle import (HEIGHT, INTRINSICS, MAX_DEPTH, MIN_DEPTH, oracle_networks,  # noqa: E402,I100
                    render_sequence, WIDTH)
from reference import shared_dir  # noqa: E402,I100

TINY_MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                         egomotion_channels=(8, 8, 16, 16, 32, 32, 32))


def _straight(frames, step_m=1.0):
    """Return ``[N,4,4]`` poses driving straight along the optical axis."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = step_m * np.arange(frames)
    return poses


def _scaled(poses, factor):
    out = poses.copy()
    out[:, :3, 3] *= factor
    return out


@pytest.fixture(scope='module', autouse=True)
def one_thread():
    """Track with one torch thread: two on a busy 2-core machine are many times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope='module')
def route():
    """Return a real held-out route's ground truth (no rendering needed): turns, stops."""
    return SyntheticSequence(901, SyntheticConfig(frames=600, width=192, height=64)).world_T_camera


# --- odometry known answers --------------------------------------------------------------------

def test_segment_lengths_fit_the_path():
    assert segment_lengths(764.0) == (100, 200, 300, 400, 500, 600, 700)
    assert segment_lengths(667.0) == (100, 200, 300, 400, 500, 600)
    assert segment_lengths(100.5) == (100,)
    # Shorter than every devkit length: the short ones that fit (not the KITTI benchmark).
    assert segment_lengths(59.9) == (10, 20, 25, 50)
    assert segment_lengths(22.0) == (10, 20)
    assert segment_lengths(5.0) == ()


def test_segment_lengths_up_to_a_longest():
    # The 100-400 m segments a target is stated for, on a 764 m route.
    assert segment_lengths(764.0, longest_m=400) == (100, 200, 300, 400)
    assert segment_lengths(764.0, longest_m=450) == (100, 200, 300, 400)
    assert segment_lengths(250.0, longest_m=400) == (100, 200)
    # The limit is for devkit lengths: a short run keeps its short lengths.
    assert segment_lengths(59.9, longest_m=400) == (10, 20, 25, 50)
    with pytest.raises(ValueError, match='at least 100 m'):
        segment_lengths(764.0, longest_m=50)


def test_a_perfect_estimate_has_no_error(route):
    # The estimate lives in another world frame: both are taken relative to their first pose.
    offset = np.eye(4)
    offset[:3, 3] = [3.0, -1.0, 7.0]
    results = evaluate_odometry(route, offset @ route)
    assert set(results) == {'none', 'scale'}
    for metrics in results.values():
        assert metrics.num_segments > 0 and metrics.lengths_m[0] == 100
        assert metrics.t_err_percent == pytest.approx(0.0, abs=1e-9)
        assert metrics.r_err_deg_per_100m == pytest.approx(0.0, abs=1e-6)
        assert metrics.ate_m == pytest.approx(0.0, abs=1e-9)
        assert metrics.scale == pytest.approx(1.0) and metrics.scale_defined


def test_a_scaled_estimate_is_exact_after_scale_alignment_only(route):
    results = evaluate_odometry(route, _scaled(route, 0.5))
    aligned, raw = results['scale'], results['none']
    assert aligned.scale == pytest.approx(2.0)
    assert aligned.t_err_percent == pytest.approx(0.0, abs=1e-9)
    assert aligned.ate_m == pytest.approx(0.0, abs=1e-9)
    # Raw: every segment's error is half its GT chord; the ATE is half the positions' RMS.
    segments = kitti_odometry.segment_errors(route, route, raw.lengths_m)
    chords = np.linalg.norm((np.linalg.inv(route[segments.first_frame])
                             @ route[segments.last_frame])[:, :3, 3], axis=1)
    assert raw.num_segments == len(segments)
    assert raw.t_err_percent == pytest.approx(100 * np.mean(0.5 * chords / segments.length))
    assert raw.ate_m == pytest.approx(
        0.5 * math.sqrt(np.mean(np.sum(route[:, :3, 3] ** 2, axis=1))))
    assert raw.r_err_deg_per_100m == pytest.approx(0.0, abs=1e-6)
    assert raw.scale == 1.0


def test_a_straight_half_scale_run_is_fifty_percent_off():
    gt = _straight(300)
    raw = evaluate_odometry(gt, _scaled(gt, 0.5))['none']
    assert raw.lengths_m == (100, 200)
    # A devkit segment ends at the first frame *beyond* start + length: 101 m (201 m) of GT
    # chord, half of it missing. Starts every 10 frames: 20 segments of 100 m (start <= 198),
    # 10 of 200 m (start <= 98).
    assert raw.num_segments == 30
    assert raw.t_err_percent == pytest.approx((20 * 50 * 101 / 100 + 10 * 50 * 201 / 200) / 30)
    assert raw.ate_m == pytest.approx(0.5 * math.sqrt(np.mean(np.arange(300.0) ** 2)))


def test_zero_motion_has_no_defined_scale():
    gt = _straight(150)
    results = evaluate_odometry(gt, np.tile(np.eye(4), (150, 1, 1)))
    raw, aligned = results['none'], results['scale']
    assert not aligned.scale_defined and aligned.scale == 1.0
    # Every 100 m segment's 101 m GT chord is missed entirely.
    assert aligned.t_err_percent == raw.t_err_percent == pytest.approx(101.0)
    assert aligned.ate_m == raw.ate_m


def test_pooling_averages_the_segments_of_all_sequences(route):
    gt_a, gt_b = route[:300], _straight(250)
    results = [evaluate_odometry(gt_a, _scaled(gt_a, 0.8), (100,)),
               evaluate_odometry(gt_b, _scaled(gt_b, 0.5), (100,))]
    pooled = pool_odometry(results)['none']
    errors = np.concatenate([r['none'].segments.t_err for r in results])
    assert pooled.num_segments == errors.size
    assert pooled.t_err_percent == pytest.approx(100 * errors.mean())
    sse = sum(r['none'].ate_m ** 2 * r['none'].num_frames for r in results)
    assert pooled.ate_m == pytest.approx(math.sqrt(sse / 550))


def test_mismatched_lengths_are_refused():
    with pytest.raises(ValueError):
        evaluate_odometry(_straight(10), _straight(9))


# --- depth -------------------------------------------------------------------------------------

def _drive(yaws_rad, step_m=1.0):
    """``[N+1,4,4]`` world_T_camera of a level drive turning by ``yaws_rad[i]`` per frame."""
    poses = [np.eye(4)]
    for yaw in yaws_rad:
        step = np.eye(4)
        step[:3, :3] = [[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0],
                        [-math.sin(yaw), 0, math.cos(yaw)]]
        step[2, 3] = step_m
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def test_frame_yaws_are_positive_for_a_right_turn():
    yaws = frame_yaws(_drive([0.01, 0.02, -0.03]))
    assert yaws == pytest.approx([0.01, 0.02, -0.03], abs=1e-12)
    # A right turn swings the camera's forward axis (z) towards its right (x).
    turned = _drive([0.5])[1]
    assert turned[0, 2] > 0


def test_yaw_rate_gain_known_answers():
    true = np.concatenate([np.zeros(20), np.full(10, 0.02), np.zeros(20), np.full(10, -0.03)])
    gt = _drive(true)
    exact = yaw_rate_gain([gt], [gt])
    assert exact['gain'] == pytest.approx(1.0) and exact['offset_deg_per_frame'] == \
        pytest.approx(0.0, abs=1e-9)
    assert exact['pairs'] == 60 and exact['turning_pairs'] == 20
    # 70 % of every turn plus a steady 0.001 rad per frame to the right, over two sequences.
    under = [_drive(0.7 * true + 0.001), _drive(0.7 * true[:30] + 0.001)]
    fit = yaw_rate_gain([gt, _drive(true[:30])], under)
    assert fit['gain'] == pytest.approx(0.7) and fit['pairs'] == 90
    assert fit['offset_deg_per_frame'] == pytest.approx(math.degrees(0.001))
    # No turns: the gain is undefined, not a number made up.
    straight = _drive(np.zeros(10))
    assert math.isnan(yaw_rate_gain([straight], [straight])['gain'])
    with pytest.raises(ValueError, match='estimated poses'):
        yaw_rate_gain([gt], [gt[:-1]])


def test_depth_known_answers():
    gt = np.full((8, 12), 10.0)
    gt[0] = 0.0       # no measurement
    gt[1] = 80.0      # at the cap (the synthetic sky): excluded
    exact = evaluate_depth_maps([gt], [gt])
    assert exact['none'].metrics['abs_rel'] == pytest.approx(0.0)
    assert exact['none'].metrics['a1'] == 1.0
    doubled = evaluate_depth_maps([gt], [2 * gt])
    assert doubled['none'].metrics['abs_rel'] == pytest.approx(1.0)
    assert doubled['none'].metrics['a1'] == 0.0
    assert doubled['median'].metrics['abs_rel'] == pytest.approx(0.0)
    assert doubled['median'].ratio_median == pytest.approx(0.5)
    # A prediction at another resolution is resized to the GT's (constant stays constant).
    assert resize_depth(np.full((4, 6), 20.0), 8, 12) == pytest.approx(np.full((8, 12), 20.0))
    small = evaluate_depth_maps([gt], [np.full((4, 6), 20.0, np.float32)])
    assert small['none'].metrics['abs_rel'] == pytest.approx(1.0)
    # By row band: resized the same way; None scores the constant-depth floor.
    bands = depth_maps_by_row_band([gt], [np.full((4, 6), 20.0, np.float32)], bands=4,
                                   median_scaling=False)
    assert bands.pixels.tolist() == [0, 24, 24, 24]
    assert bands.abs_rel[1:] == pytest.approx([1.0, 1.0, 1.0])
    floor = depth_maps_by_row_band([gt], None, bands=2)
    assert floor.abs_rel == pytest.approx([0.0, 0.0])
    with pytest.raises(ValueError, match='1 GT depth maps but 2 predictions'):
        depth_maps_by_row_band([gt], [gt, gt])


def test_constant_depth_floor_on_the_shared_lidar_frames():
    drive = KittiRawDrive(shared_dir() / 'data' / 'kitti_raw_depth', camera=2, depth='png')
    gts = [drive.depth(i) for i in range(len(drive))]
    assert len(gts) == 30
    # The data README's figure: 80 m cap, no crop, per-frame median scaling.
    floor = constant_depth_floor(gts, crop=None)
    assert round(floor.metrics['abs_rel'], 3) == 0.403
    assert floor.num_images == 30 and floor.alignment == 'median'
    # With the Garg crop (what tcsfm eval reports) the floor is lower, and it is not a stub.
    garg = constant_depth_floor(gts, crop='garg')
    assert 0.2 < garg.metrics['abs_rel'] < floor.metrics['abs_rel']


# --- tracking ----------------------------------------------------------------------------------

def test_oracle_networks_give_the_exact_trajectory_and_depth():
    images, depths, poses = render_sequence(frames=8)
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, min_depth=MIN_DEPTH,
                        max_depth=MAX_DEPTH, parameterisation=Parameterisation.SE3_EXP)
    config = Config(model=model, egomotion=EgomotionConfig(iterations=4),
                    scale=ScaleConfig(mode='network'))
    networks = oracle_networks(images, depths, poses, Parameterisation.SE3_EXP)
    tracked = track_sequence((config, networks), images, INTRINSICS)
    assert tracked.world_T_camera.shape == (8, 4, 4) and len(tracked) == 8
    gt = torch.stack(poses).numpy()
    np.testing.assert_allclose(tracked.world_T_camera, gt, atol=1e-4)
    assert tracked.stamps_ns.tolist() == [i * 100_000_000 for i in range(8)]
    results = evaluate_odometry(gt, tracked.world_T_camera, lengths=(2, 4))
    assert results['none'].num_segments > 0
    assert results['none'].t_err_percent < 1e-2 and results['none'].ate_m < 1e-4
    assert results['scale'].scale == pytest.approx(1.0, abs=1e-4)
    exact = [d[0].numpy() for d in depths]
    depth = evaluate_depth_maps(exact, tracked.depth, max_depth=MAX_DEPTH)
    assert depth['none'].metrics['abs_rel'] < 1e-4
    assert tracked.depth.shape == (8, HEIGHT, WIDTH)
    assert math.isnan(tracked.timings_ms['egomotion'][0])
    assert np.isfinite(tracked.timings_ms['egomotion'][1:]).all()


@pytest.fixture(scope='module')
def tiny_models(tmp_path_factory):
    """Save randomly initialised small 4- and 1-iteration models with save_checkpoint."""
    folder = tmp_path_factory.mktemp('models')
    paths = {}
    for iterations in (4, 1):
        torch.manual_seed(iterations)
        config = Config(model=TINY_MODEL, egomotion=EgomotionConfig(iterations=iterations))
        depth, egomotion = build_networks(config.model)
        paths[iterations] = folder / f'tiny_{iterations}iter.pt'
        save_checkpoint(paths[iterations], config, depth, egomotion, {'step': 0})
    return paths


@pytest.fixture(scope='module')
def tiny_route():
    sequence = SyntheticSequence(3, SyntheticConfig(frames=6, width=192, height=64))
    return [frame.as_frame() for frame in sequence]


def test_a_saved_model_tracks_every_frame(tiny_models, tiny_route):
    tracked = track_sequence(tiny_models[4], tiny_route)
    assert len(tracked) == 6 and tracked.config.egomotion.iterations == 4
    np.testing.assert_allclose(tracked.world_T_camera[0], np.eye(4), atol=1e-12)
    assert np.isfinite(tracked.world_T_camera).all()
    assert tracked.depth.shape == (6, 64, 192) and tracked.depth.dtype == np.float32
    assert (tracked.depth > 0).all()
    assert tracked.config.scale.mode.value == 'camera_height'
    assert 'pft' not in tracked.timings_ms and tracked.timing_summary()['total'] > 0
    # The same run from a loaded Checkpoint, and head(n) equals a run on the first n frames.
    again = track_sequence(load_checkpoint(tiny_models[4]), tiny_route, limit=4)
    np.testing.assert_allclose(again.world_T_camera, tracked.head(4).world_T_camera,
                               atol=1e-9)
    # Overrides reach the tracker: one pass, fixed scale, PFT.
    one = track_sequence(tiny_models[4], tiny_route, iterations=1, scale_source='fixed',
                         pft=True, overrides={'pft.epochs': 2, 'pft.average_last': 1},
                         limit=3)
    assert one.config.egomotion.iterations == 1 and one.config.pft.mode.value == 'per_frame'
    assert set(one.scale_sources) == {'fixed'}
    assert np.isfinite(one.timings_ms['pft'][1:]).all()
    assert not np.allclose(one.world_T_camera, tracked.head(3).world_T_camera)


def test_stride_is_refused(tiny_models, tiny_route):
    with pytest.raises(ValueError, match='stride'):
        track_sequence(tiny_models[4], tiny_route, overrides={'input.stride': 2})


# --- the command -------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def tiny_heldout(tmp_path_factory):
    folder = tmp_path_factory.mktemp('heldout')
    settings = folder / 'heldout.yaml'
    settings.write_text('seeds: [905]\nframes: 14\nwidth: 192\nheight: 64\nmoving_objects: 1\n')
    # Rendered as a user does, by the command the eval's error message names.
    assert main(['synth', '--heldout', str(settings), '--out', str(folder / 'root')]) == 0
    stamp = json.loads((folder / 'root' / 'sequences' / '905' / 'heldout.json').read_text())
    assert stamp == {'seed': 905, 'config_hash': load_heldout(settings).config_hash()}
    return settings, folder / 'root'


def test_tcsfm_synth_heldout_refuses_a_bad_set_file(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('seeds: [905]\nframes: 14\n')
    assert main(['synth', '--heldout', str(bad), '--out', str(tmp_path / 'root')]) == 2
    assert "missing keys ['width', 'height', 'moving_objects']" in capsys.readouterr().out
    assert main(['synth', '--heldout', str(bad), '--format', 'bag',
                 '--out', str(tmp_path / 'root')]) == 2
    assert 'KITTI layout only' in capsys.readouterr().out
    assert not (tmp_path / 'root').exists()


def test_tcsfm_eval_writes_the_tables(tiny_models, tiny_heldout, tmp_path, capsys):
    settings, root = tiny_heldout
    data = shared_dir() / 'data'
    out = tmp_path / 'eval'
    argv = ['eval', '--model', str(tiny_models[4]), '--model-1iter', str(tiny_models[1]),
            '--heldout', str(settings), '--heldout-root', str(root),
            '--kitti', str(data / 'kitti_odometry'), '--kitti-sequences', '06',
            '--depth', str(data / 'kitti_raw_depth'), '--modes', '1/1,4/4,4/4+pft',
            '--baselines', '--pft-frames', '3', '--set', 'pft.epochs=2', 'pft.average_last=1',
            'inference.threads=1', '--out', str(out), '--quiet']
    assert main(argv) == 0
    result = json.loads((out / 'eval.json').read_text())
    report = (out / 'eval.md').read_text()
    assert result['modes'] == ['1/1', '4/4', '4/4+PFT']
    assert result['models']['1']['trained_iterations'] == 1
    # One sequence is named once ('sequences 06; 06: 51 frames', not 'sequences 06, 06: ...').
    assert '## KITTI odometry (sequences 06; ' in report, report[:3000]
    heldout = result['heldout']
    assert heldout['config_hash'] == load_heldout(settings).config_hash()
    full, subset = heldout['full'], heldout['subset']
    assert full['frames'] == {'905': 14} and subset['frames'] == {'905': 3}
    # +PFT ran on the subset only; every other row is in both tables.
    assert list(full['rows']) == ['1/1', '4/4', 'zero motion',
                                  'constant velocity (oracle start)']
    assert list(subset['rows']) == ['1/1', '4/4', '4/4+PFT', 'zero motion',
                                    'constant velocity (oracle start)']
    assert full['lengths_m'] == list(segment_lengths(heldout['path_length_m']['905']))
    # The baselines' rows are the runner's figures on the route's ground truth.
    gt = read_poses(root / 'poses' / '905.txt')
    expected = evaluate_odometry(gt, baselines.zero_motion(14), full['lengths_m'])
    zero = full['rows']['zero motion']['pooled']
    assert zero['none']['t_err_percent'] == pytest.approx(expected['none'].t_err_percent)
    assert zero['none']['ate_m'] == pytest.approx(expected['none'].ate_m)
    assert zero['none']['t_err_percent'] > 95.0 and zero['scale']['scale_defined'] is False
    cv = baselines.constant_velocity(3, baselines.first_pair_motion(gt))
    expected = evaluate_odometry(gt[:3], cv, subset['lengths_m'])
    row = subset['rows']['constant velocity (oracle start)']['pooled']['scale']
    assert row['ate_m'] == pytest.approx(expected['scale'].ate_m)
    row = full['rows']['4/4']
    assert set(row['pooled']) == {'none', 'scale'} and set(row['depth']) == {'none', 'median'}
    assert 0 < row['depth']['median']['abs_rel'] < full['depth_floor']['abs_rel'] + 1.0
    assert row['runs']['905']['frames'] == 14
    # KITTI 06 is 60 m: short segments, stated; the same figures as the runner's.
    kitti = result['kitti']
    assert kitti['full']['lengths_m'] == [10, 20, 25, 50] and kitti['full']['frames']['06'] == 51
    assert 'not the KITTI benchmark' in report
    lidar = result['lidar']
    assert lidar['frames'] == 30 and 'subset' in lidar
    assert round(lidar['floor_no_crop_80m']['abs_rel'], 3) == 0.403
    assert lidar['full']['rows']['1/1']['depth']['none']['crop'] == 'garg'
    # Also scored as the floor is (no crop, 80 m), so the two compare like for like.
    whole = lidar['full']['rows']['1/1']['depth_no_crop_80m']['median']
    assert whole['crop'] is None and whole['max_depth_m'] == 80.0
    assert whole['abs_rel'] != lidar['full']['rows']['1/1']['depth']['median']['abs_rel']
    verdict = 'yes' if whole['abs_rel'] < lidar['floor_no_crop_80m']['abs_rel'] else 'no'
    assert f"| 1/1 | {whole['abs_rel']:.3f} | {whole['a1']:.3f} | {verdict} |" in report
    # Where that error is: every scored LiDAR point falls in one band of rows; the top sixth
    # of these frames has none (the LiDAR's vertical field of view ends lower).
    drive = KittiRawDrive(data / 'kitti_raw_depth', camera=2, depth='png')
    gts = [drive.depth(i) for i in range(len(drive))]
    points = sum(int(((g > 1e-3) & (g < 80.0)).sum()) for g in gts)
    floor_bands = lidar['floor_no_crop_80m_by_row']
    assert sum(floor_bands['pixels']) == points and floor_bands['pixels'][0] == 0
    bands = lidar['full']['rows']['1/1']['depth_no_crop_80m_by_row']
    assert bands['pixels'] == floor_bands['pixels'] and bands['abs_rel'][0] is None
    assert '| 0–17 % | 0 | – | – / – | – / – |' in report
    second = f"| 17–33 % | {floor_bands['pixels'][1]} | {floor_bands['abs_rel'][1]:.3f} | "
    assert second in report
    assert set(lidar['subset']['rows']) == {'1/1', '4/4', '4/4+PFT'}
    assert result['timing']['4/4+PFT']['pft'] > 0
    assert result['settings']['load_average']['end'] >= 0
    assert full['rows']['4/4']['yaw_rate']['pairs'] == 13
    # The error budget: every model row of the full set, none for the baselines or the subset.
    budget = full['rows']['4/4']['error_budget']
    assert set(budget) == {'rotation', 'step_length', 'rotation+step_length'}
    assert 'error_budget' not in full['rows']['zero motion']
    assert 'error_budget' not in subset['rows']['4/4']
    assert 'Error budget' in report and 'exact rotations and step lengths' in report
    zero_gain = full['rows']['zero motion']['yaw_rate']['gain']
    assert zero_gain is None or zero_gain == pytest.approx(0.0, abs=1e-9)  # None: no turns
    for text in ('| 4/4+PFT |', '| constant velocity (oracle start) |', 'PFT subset',
                 'Abs Rel 0.40312', 'scale-aligned', '--pft-frames 3', 'yaw-rate gain'):
        assert text in report
    assert 'undefined' in report  # the zero-motion scale


def test_tcsfm_eval_with_only_a_pft_mode_reports_the_subset(tiny_models, tmp_path):
    # No method runs on all frames then: the report has the subset tables only.
    out = tmp_path / 'eval'
    argv = ['eval', '--model', str(tiny_models[4]),
            '--kitti', str(shared_dir() / 'data' / 'kitti_odometry'), '--modes', '4/4+pft',
            '--pft-frames', '3', '--set', 'pft.epochs=2', 'pft.average_last=1',
            'inference.threads=1', '--out', str(out), '--quiet']
    assert main(argv) == 0
    result = json.loads((out / 'eval.json').read_text())
    kitti = result['kitti']
    assert kitti['full']['rows'] == {} and list(kitti['subset']['rows']) == ['4/4+PFT']
    report = (out / 'eval.md').read_text()
    assert 'PFT subset' in report and '| 4/4+PFT |' in report
    assert '**all frames**' not in report


def test_tcsfm_eval_flip_post_processing(tiny_models, tmp_path, capsys):
    depth = str(shared_dir() / 'data' / 'kitti_raw_depth')
    base = ['eval', '--model', str(tiny_models[4]), '--depth', depth, '--set',
            'inference.threads=1', '--quiet']
    rows = {}
    for flip in ('false', 'true'):
        out = tmp_path / f'flip_{flip}'
        assert main(base + ['--modes', '4/4', '--set', f'input.flip_post_process={flip}',
                            '--out', str(out)]) == 0
        result = json.loads((out / 'eval.json').read_text())
        # Every --set item is recorded, inference.threads among them (one name per setting).
        assert result['settings']['overrides'] == {'inference.threads': 1,
                                                   'input.flip_post_process': flip == 'true'}
        rows[flip] = result['lidar']['full']['rows']['4/4']['depth']['median']['abs_rel']
    # The blend changes the depth that is scored (the tiny model is not flip-symmetric).
    assert rows['true'] != pytest.approx(rows['false'], rel=1e-6)
    # With a +pft mode the option is refused before anything runs, naming both settings.
    out = tmp_path / 'flip_pft'
    assert main(base + ['--modes', '4/4+pft', '--set', 'input.flip_post_process=true',
                        '--out', str(out)]) == 2
    assert 'input.flip_post_process: cannot be combined with pft.mode' in capsys.readouterr().err
    assert not (out / 'eval.json').exists()


def test_tcsfm_eval_refuses_what_it_cannot_evaluate(tiny_models, tiny_heldout, tmp_path,
                                                    capsys):
    settings, root = tiny_heldout
    base = ['eval', '--model', str(tiny_models[4]), '--heldout', str(settings),
            '--out', str(tmp_path / 'eval'), '--quiet']
    # 1/1 needs the 1-iteration model.
    assert main(base + ['--heldout-root', str(root), '--modes', '1/1']) == 2
    assert 'trained with 1 iteration' in capsys.readouterr().err
    assert main(base + ['--heldout-root', str(root), '--modes', '4-4']) == 2
    # A folder that is not (completely) rendered is never rendered into.
    empty = tmp_path / 'empty'
    assert main(base + ['--heldout-root', str(empty), '--modes', '4/4']) == 2
    message = capsys.readouterr().err
    assert 'not (completely) rendered' in message
    assert f'tcsfm synth --heldout {settings} --out {empty}' in message
    assert not empty.exists()


class _PosesOnly:
    """A sequence the baselines can be scored on: ground-truth poses, no images."""

    def __init__(self, poses):
        self.poses = poses

    def __len__(self):
        return len(self.poses)


def test_tcsfm_eval_max_segment_limits_the_devkit_lengths():
    import argparse
    from tcsfm_ros.evaluation.protocol import command_line, evaluate_trajectories
    gt = _straight(351)  # 350 m
    args = argparse.Namespace(pft_frames=0, baselines=True, max_depth=80.0, max_segment_m=None)
    sequences = [('long', _PosesOnly(gt))]
    every = evaluate_trajectories('t', sequences, None, {}, [], args, lambda text: None)
    assert every['full']['lengths_m'] == [100.0, 200.0, 300.0]
    args.max_segment_m = 200.0
    limited = evaluate_trajectories('t', sequences, None, {}, [], args, lambda text: None)
    assert limited['full']['lengths_m'] == [100.0, 200.0]
    zero = limited['full']['rows']['zero motion']['pooled']['none']
    assert zero['lengths_m'] == [100.0, 200.0]
    # One start every 10 frames whose segment ends strictly inside the 350 m path (the
    # devkit's rule): starts 0..240 for 100 m and 0..140 for 200 m.
    assert zero['num_segments'] == len(range(0, 250, 10)) + len(range(0, 150, 10))
    # The reproducing command names the limit.
    args = argparse.Namespace(model='m.pt', model_1iter=None, heldout=None, heldout_root='r',
                              kitti=None, depth=None, kitti_sequences=None, modes='4/4',
                              baselines=False, pft_frames=60, window='causal',
                              scale_source='camera_height', max_depth=80.0,
                              max_segment_m=400.0, set=[], device='cpu', threads=1,
                              out='out/eval')
    assert '--max-segment-m 400' in command_line(args)


def test_tcsfm_eval_refuses_a_max_segment_below_the_devkit_lengths(tiny_models, tiny_heldout,
                                                                   tmp_path, capsys):
    settings, root = tiny_heldout
    out = tmp_path / 'eval'
    assert main(['eval', '--model', str(tiny_models[4]), '--heldout', str(settings),
                 '--heldout-root', str(root), '--modes', '4/4', '--max-segment-m', '50',
                 '--out', str(out), '--quiet']) == 2
    assert '--max-segment-m must be at least 100' in capsys.readouterr().err
    assert not (out / 'eval.json').exists()
