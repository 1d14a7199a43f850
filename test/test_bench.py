"""``tcsfm bench --quick``: every section present, numbers finite, ratios from its own timings.

Not a timing assertion: the machine's speed is not under test, the benchmark's bookkeeping is.
"""

import json
import math
import subprocess
import sys

import pytest

from tcsfm_ros import bench
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import Config, EgomotionConfig, ModelConfig

TINY = ModelConfig(image_height=64, image_width=192, encoder_width=8,
                   egomotion_channels=(8,) * 7)


def _finite_numbers(value, where='results'):
    """Yield ``(path, number)`` for every number in a nested JSON value."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, (int, float)):
        yield where, value
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _finite_numbers(item, f'{where}.{key}')
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _finite_numbers(item, f'{where}[{index}]')


@pytest.fixture(scope='module')
def quick(tmp_path_factory, shared_data_dir):
    folder = tmp_path_factory.mktemp('bench')
    config = Config(model=TINY, egomotion=EgomotionConfig(iterations=4))
    model = folder / 'tiny.pt'
    save_checkpoint(model, config, *build_networks(TINY))
    command = [sys.executable, '-m', 'tcsfm_ros.cli.bench', '--quick', '--threads', '1',
               '--model', str(model), '--data', str(shared_data_dir / 'data'),
               '--out', str(folder / 'out')]
    done = subprocess.run(command, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    results = json.loads((folder / 'out' / 'results_quick.json').read_text())
    markdown = (folder / 'out' / 'results_quick.md').read_text()
    return results, markdown


def test_every_section_is_there_with_finite_numbers(quick):
    results, markdown = quick
    for section in bench.SECTIONS:
        assert section in results, section
        assert 'skipped' not in results[section], results[section]
    numbers = list(_finite_numbers({k: results[k] for k in bench.SECTIONS}))
    assert len(numbers) > 200
    bad = [(path, value) for path, value in numbers if not math.isfinite(value)
           and not path.endswith(('t_err_percent', 'r_err_deg_per_100m'))]
    assert not bad, bad[:10]
    for heading in ('## Targets', '## Latency and throughput', '## GPU', '## Node overhead',
                    '## Accuracy'):
        assert heading in markdown
    assert 'not measured yet' in markdown  # no GPU figures committed in this temp folder


def test_geometry_section_times_both_sizes_alone_and_beside_competitors(quick):
    results, markdown = quick
    section = results['geometry']
    assert section['opencv_threads'] == 1
    assert set(section['sizes']) == {'KITTI 01, 1241x376 grey', 'synthetic, 640x480 colour'}
    for rows in section['sizes'].values():
        assert set(rows) == {'alone', 'busy loop, 1 thread', 'PyTorch matmul loop, 2 threads'}
        for row in rows.values():
            # every frame's tracking part is inside its total, so their medians are ordered
            assert row['frames'] == 8
            assert 0 < row['stage_median_ms'] <= row['median_ms'] <= row['p90_ms'] <= row['max_ms']
    assert '## The geometric stage' in markdown


def test_speed_figures_and_ratios_come_from_the_reported_timings(quick):
    results, _ = quick
    speed = results['speed']
    assert speed['threads'] == 1
    reference = speed['references']['float32_256']
    assert reference['gflops_per_s'] == pytest.approx(
        reference['flops'] / (reference['median_ms'] * 1e6))
    for run in speed['runs']:
        stages, derived = run['stages'], run['derived']
        frame = stages['depth_plus_egomotion_fwd_inv']
        assert set(frame) == {str(p) for p in bench.PASSES}
        for stats in list(frame.values()) + [stages['depth_forward'], stages['pft_epoch']]:
            assert 0 < stats['min_ms'] <= stats['median_ms'] <= stats['p90_ms']
        assert derived['four_over_one_depth_plus_egomotion'] == pytest.approx(
            frame['4']['median_ms'] / frame['1']['median_ms'])
        assert derived['pft_epoch_over_four_pass_forward'] == pytest.approx(
            stages['pft_epoch']['median_ms'] / frame['4']['median_ms'])
        ego = stages['egomotion_passes_fwd_inv']
        assert derived['four_over_one_egomotion_only'] == pytest.approx(
            ego['4']['median_ms'] / ego['1']['median_ms'])
        flops = run['flops_per_frame']
        assert flops['1'] < flops['2'] < flops['4'] < flops['8']  # one more pass, more FLOPs
        for passes in flops:
            t = derived['throughput'][passes]
            rate = flops[passes] / (frame[passes]['median_ms'] * 1e6)
            assert t['gflops_per_s'] == pytest.approx(rate)
            assert t['fraction_of_reference'] == pytest.approx(rate / reference['gflops_per_s'])
        assert derived['paper_four_over_one'] == pytest.approx(27 / 18)
        assert derived['paper_pft_epoch_over_four_pass'] == pytest.approx(32 / 27)
        variants = run['variants_depth_plus_4_pass']
        base = variants[0]['median_ms']
        for row in variants:
            assert row['speedup_vs_before'] == pytest.approx(base / row['median_ms'])
        assert 'Adam step' in stages['pft_epoch']['contains']


def test_verdicts_restate_the_measured_ratios(quick):
    results, _ = quick
    by_name = {row['what']: row for row in results['verdicts']}
    run = results['speed']['runs'][0]
    four_over_one = by_name[f'4-pass / 1-pass depth + egomotion cost ({run["label"]})']
    assert four_over_one['value'] == pytest.approx(
        run['derived']['four_over_one_depth_plus_egomotion'])
    assert four_over_one['met'] == (four_over_one['value'] <= bench.TARGETS['four_over_one_max'])
    assert any(row['what'].startswith('GPU') and row['value'] is None
               for row in results['verdicts'])
    node_rows = [row for row in results['verdicts'] if row['what'].startswith('node overhead')]
    assert len(node_rows) == 2  # latest and all


def test_node_figures_are_consistent(quick):
    results, _ = quick
    for label, node in results['node'].items():
        assert set(node['modes']) == {'latest', 'all'}
        for mode, figures in node['modes'].items():
            assert figures['latency_frames'] >= 2, (mode, figures)
            assert figures['end_to_end']['median_ms'] > 0
            assert figures['overhead_fraction_of_tracker'] == pytest.approx(
                figures['overhead']['median_ms'] / figures['tracker_in_node']['median_ms'])
            sustained = figures['sustained']
            assert sustained['odometry_out'] <= sustained['published']
        # reliable keep-all: nothing may be lost in `all` mode.
        all_mode = node['modes']['all']['sustained']
        assert all_mode['odometry_out'] == all_mode['published']


def test_accuracy_has_model_modes_and_baselines(quick):
    results, _ = quick
    sequences = results['accuracy']['sequences']
    assert any(name.startswith('KITTI') for name in sequences)
    assert any(name.startswith('held-out') for name in sequences)
    for rows in sequences.values():
        assert {'model, 4 passes', 'model, 1 pass', 'model, 4 passes + PFT', 'zero motion',
                'constant velocity (GT first-pair motion)',
                'ORB VO + camera-height scale'} <= set(rows)
        for row in rows.values():
            assert math.isfinite(row['none']['ate_m']) and row['none']['ate_m'] >= 0


def test_the_refinement_cost_is_measured_against_the_tracker(quick):
    results, markdown = quick
    if not bench.workload.has_refine_setting():
        pytest.skip('egomotion.refine is not in core/config.py yet (issue 22)')
    for run in results['speed']['runs']:
        refine = run['refine_per_frame_4_pass']
        assert 'skipped' not in refine, refine
        off, on = refine['refine_off'], refine['refine_on']
        assert off == run['tracker_per_frame_4_pass']['total']  # refine off: the same run
        assert refine['extra_ms'] == pytest.approx(on['median_ms'] - off['median_ms'])
        assert refine['extra_fraction_of_tracker'] == pytest.approx(
            refine['extra_ms'] / off['median_ms'])
        verdict = [row for row in results['verdicts']
                   if row['what'] == f'pose refinement / tracker time per frame ({run["label"]})']
        assert len(verdict) == 1
        stage = refine['refine_stage']  # the tracker times the refinement as a stage
        assert 0 < stage['median_ms'] < on['median_ms']
        assert refine['refine_stage_fraction_of_tracker'] == pytest.approx(
            stage['median_ms'] / off['median_ms'])
        assert verdict[0]['value'] == pytest.approx(refine['refine_stage_fraction_of_tracker'])
    assert 'egomotion.refine: photometric' in markdown


def test_backend_figures_come_from_their_own_timings(quick):
    results, markdown = quick
    section = results['backends']
    assert section['threads'] == 1 and 'torch' in section['installed']
    for run in section['runs']:
        rows = run['backends']
        torch_ms = rows['torch']['median_ms']
        for name, row in rows.items():
            assert row['speedup_over_torch'] == pytest.approx(torch_ms / row['median_ms'])
            rate = run['gflop_per_frame'] * 1e9 / (row['median_ms'] * 1e6)
            assert row['gflops_per_s'] == pytest.approx(rate)
            assert row['fraction_of_reference'] == pytest.approx(
                rate / section['reference']['gflops_per_s'])
            if name != 'torch':  # every backend computes what torch computes
                assert row['difference_from_torch']['depth_relative'] < 1e-4
                assert row['difference_from_torch']['pose_4_pass_abs'] < 1e-5
    assert '## Inference backends (CPU)' in markdown


def test_contention_trials_and_slowdowns(quick):
    results, markdown = quick
    section = results['contention']
    assert section['competitors'] == ['busy loop, 1 thread', 'PyTorch matmul loop, 2 threads']
    for run in section['runs']:
        situations = run['situations']
        assert list(situations) == ['alone'] + section['competitors']
        alone = sorted(t['wall_s'] for t in situations['alone']['trials'])
        median = alone[len(alone) // 2]
        for s in situations.values():
            assert len(s['trials']) == section['trials']
            for trial in s['trials']:
                assert trial['slowdown'] == pytest.approx(trial['wall_s'] / median)
                assert trial['frames'] == section['max_frames']
            assert s['worst_slowdown'] == max(t['slowdown'] for t in s['trials'])
            assert s['max_trajectory_difference_m'] <= 1e-6  # same process, same numbers
    assert '## Contention' in markdown


def test_the_accuracy_section_needs_the_data_folder(tmp_path):
    base = [sys.executable, '-m', 'tcsfm_ros.cli.bench', '--sections', 'accuracy',
            '--out', str(tmp_path / 'out')]
    for extra, message in (([], 'needs --data DIR'),
                           (['--data', str(tmp_path)], 'no kitti_odometry/sequences')):
        done = subprocess.run(base + extra, capture_output=True, text=True, timeout=300)
        assert done.returncode == 2, done.stderr
        assert message in done.stderr
    assert not (tmp_path / 'out').exists()


def test_unknown_sections_are_refused(tmp_path):
    settings = bench.BenchSettings(sections=('speed', 'sped'))
    with pytest.raises(bench.BenchError, match='sped'):
        settings.check()


def test_node_figures_known_answers():
    from tcsfm_ros.bench.node import node_result
    stamps = [k * 1_000_000_000 for k in range(1, 6)]
    sustained = [10_000_000_000 + k * 100_000_000 for k in range(4)]
    raw = {'model': {}, 'bare_tracker_ms': [1.0, 2.0, 3.0],
           'modes': {'all': {
               # 5 ms end to end: 1 ms the camera's, 2 ms the tracker's; two warm-up frames.
               'recorded': {'latency': [[s, s + 5_000_000, s + 1_000_000] for s in stamps],
                            'sustained': [[s, s + 1_000_000] for s in sustained[:3]]
                            + [[sustained[3], None]],
                            'published_s': 0.4},
               'tracked': [[s, 2.0] for s in stamps], 'node_counters': {'processed': 5}}}}
    result = node_result(raw, {'rate_hz': 10.0})
    assert result['bare_tracker']['median_ms'] == 2.0
    figures = result['modes']['all']
    assert figures['latency_frames'] == 3
    assert figures['end_to_end']['median_ms'] == pytest.approx(5.0)
    assert figures['tracker_in_node']['median_ms'] == pytest.approx(2.0)
    assert figures['camera_publish']['median_ms'] == pytest.approx(1.0)
    assert figures['overhead']['median_ms'] == pytest.approx(2.0)
    assert figures['overhead_fraction_of_tracker'] == pytest.approx(1.0)
    assert figures['sustained'] == {'published': 4, 'input_rate_hz': 10.0,
                                    'published_rate_hz': pytest.approx(10.0),
                                    'odometry_out': 3, 'dropped_or_lost': 1,
                                    'output_rate_hz': pytest.approx(10.0)}
    assert figures['node_counters'] == {'processed': 5}


def test_verdicts_say_by_how_much():
    from tcsfm_ros.bench.report import _verdict
    assert _verdict('x', 0.2, 0.3, higher_is_better=False)['by'] == 'met'
    missed = _verdict('x', 0.45, 0.3, higher_is_better=False)
    assert not missed['met'] and missed['by'] == 'missed: 1.50x the target (50 % over)'
    short = _verdict('y', 0.25, 0.5, higher_is_better=True)
    assert short['by'] == 'missed: 0.50x the target (50 % short)'
