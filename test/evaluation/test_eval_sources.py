"""The evaluation keeps every frame's motion sources and ``tcsfm eval`` tabulates them per mode.

Routes rendered at a camera-like 640x192 (the geometric stage tracks corners at the input
resolution) with a tiny random model; ``geometry.mode: essential`` with the road step.
"""

import json

import pytest

from tcsfm_ros.cli.main import main
from tcsfm_ros.core.sources import COUNT_KEYS, count_values, SOURCE_FIELDS
from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
from tcsfm_ros.evaluation.protocol.tables import sources_table
from tcsfm_ros.evaluation.runner import track_sequence

GEOMETRY = {'geometry.mode': 'essential', 'geometry.step': 'road'}
FRAMES = 8


@pytest.fixture(scope='module')
def route():
    sequence = SyntheticSequence(3, SyntheticConfig(frames=FRAMES, width=640, height=192))
    return [frame.as_frame() for frame in sequence]


def test_a_tracked_sequence_keeps_every_frames_sources(tiny_model, route):
    tracked = track_sequence(tiny_model, route, iterations=1, overrides=GEOMETRY)
    per_frame = (tracked.rotation_sources, tracked.direction_sources, tracked.step_sources,
                 tracked.geometry_fallbacks)
    assert all(len(values) == FRAMES for values in per_frame)
    assert tracked.rotation_sources[0] == 'network' and tracked.step_sources[0] == 'first_frame'
    assert tracked.rotation_sources[1:].count('geometry') >= FRAMES - 2
    assert 'road' in tracked.step_sources
    assert tracked.geometry_inliers.shape == (FRAMES,) and tracked.geometry_inliers[0] == 0
    assert (tracked.geometry_tracks >= tracked.geometry_inliers).all()
    used = [i for i, source in enumerate(tracked.rotation_sources) if source == 'geometry']
    assert all(tracked.geometry_inliers[i] >= 30 for i in used)  # geometry.min_inliers
    counts = tracked.source_counts()
    for name, values in zip(SOURCE_FIELDS, per_frame):
        assert counts[COUNT_KEYS[name]] == count_values(values), name
    assert counts['geometry_frames'] >= len(used)
    assert counts['geometry_inliers_median'] >= 30
    head = tracked.head(3)
    assert head.rotation_sources == tracked.rotation_sources[:3]
    assert head.geometry_fallbacks == tracked.geometry_fallbacks[:3]
    assert list(head.geometry_inliers) == list(tracked.geometry_inliers[:3])
    assert head.source_counts()['rotation_sources'] == count_values(tracked.rotation_sources[:3])
    # The geometry off (our checkpoints run it on, Config.run_defaults): the network
    # everywhere, no fallback, no inliers.
    off = track_sequence(tiny_model, route, iterations=1, limit=3,
                         overrides={'geometry.mode': 'off', 'geometry.step': 'network'})
    assert off.rotation_sources == ['network'] * 3 and off.geometry_fallbacks == [''] * 3
    assert off.source_counts()['geometry_inliers_median'] is None


def test_the_sources_table_known_answer():
    entry = {'rows': {
        '4/4': {'sources': {'rotation_sources': {'geometry': 9, 'network': 1},
                            'direction_sources': {'geometry': 8, 'network': 2},
                            'step_sources': {'road': 9, 'first_frame': 1},
                            'geometry_fallbacks': {'few_inliers': 1},
                            'geometry_inliers_median': 212.0, 'geometry_frames': 9},
                'yaw_rate': {'gain': 0.9512}},
        'zero motion': {'yaw_rate': {'gain': 0.0}}}}
    lines = sources_table(entry)
    assert lines[0].startswith('| method | rotation | translation direction | step length |')
    assert lines[2] == ('| 4/4 | geometry 9, network 1 | geometry 8, network 2 | road 9, '
                        'first_frame 1 | few_inliers 1 | 212 (9 frames) | 0.951 |')
    assert len(lines) == 3  # baselines have no sources
    assert sources_table({'rows': {'zero motion': {}}}) == []


def test_tcsfm_eval_reports_the_sources_per_mode(tiny_model, tmp_path):
    settings = tmp_path / 'heldout.yaml'
    settings.write_text(f'seeds: [905]\nframes: {FRAMES}\nwidth: 640\nheight: 192\n'
                        'moving_objects: 0\n')
    root = tmp_path / 'root'
    assert main(['synth', '--heldout', str(settings), '--out', str(root)]) == 0
    out = tmp_path / 'eval'
    assert main(['eval', '--model', str(tiny_model), '--heldout', str(settings),
                 '--heldout-root', str(root), '--modes', '4/4', '--baselines',
                 '--set', 'geometry.mode=essential', 'geometry.step=road',
                 'inference.threads=1', '--out', str(out), '--quiet']) == 0
    result = json.loads((out / 'eval.json').read_text())
    rows = result['heldout']['full']['rows']
    run = rows['4/4']['runs']['905']
    pooled = rows['4/4']['sources']
    for key in ('rotation_sources', 'direction_sources', 'step_sources',
                'geometry_fallbacks', 'geometry_inliers_median', 'geometry_frames'):
        assert pooled[key] == run[key], key  # one sequence: the pooled counts are its own
    assert sum(pooled['rotation_sources'].values()) == FRAMES
    assert pooled['rotation_sources'].get('geometry', 0) >= FRAMES - 2
    assert pooled['scale_sources'] == run['scale_sources']
    assert 'sources' not in rows['zero motion']
    report = (out / 'eval.md').read_text()
    assert 'Motion sources: frames per source' in report
    rotation = ', '.join(f'{k} {v}' for k, v in pooled['rotation_sources'].items())
    gain = rows['4/4']['yaw_rate']['gain']
    expected = '–' if gain is None else f'{gain:.3f}'
    line = next(line for line in report.splitlines()
                if line.startswith('| 4/4 | ') and rotation in line)
    assert line.endswith(f' | {expected} |')
