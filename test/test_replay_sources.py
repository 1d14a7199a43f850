"""``tcsfm replay`` reports where every frame's motion came from, and its covariance follows.

A short synthetic drive rendered at a camera-like 640x192 (the geometric stage tracks corners
at the input resolution), then the camera standing still for two frames (the last image
again) and three frames the geometry cannot use (two blank, then a textured frame with no
tracks into it), replayed with ``--set geometry.mode=essential geometry.step=road`` and with
the defaults (the geometry off).
"""

import argparse
import csv
import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
import torch

from tcsfm_ros.cli import replay as replay_cli
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import Config, ModelConfig
from tcsfm_ros.core.session import BASE_ROTATION_VARIANCE, LOST_QUALITY, pose_covariance
from tcsfm_ros.core.sources import COUNT_KEYS, count_values
from tcsfm_ros.data.bags import CameraFrame, write_bag
from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
from tcsfm_ros.replay import parse_overrides, replay

WIDTH, HEIGHT, DRIVE = 640, 192, 8
MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                    egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
GEOMETRY = ['geometry.mode=essential', 'geometry.step=road']
PERIOD_NS = 100_000_000
# Frame index -> what it is: 0 first, 1-7 driving, 8-9 standing, 10-12 no usable corners.
STANDING, BLIND = (8, 9), (10, 11, 12)
FRAMES = DRIVE + len(STANDING) + len(BLIND)


@pytest.fixture(scope='module')
def inputs(tmp_path_factory):
    """Return the bag and a checkpoint of the tiny model (fixed random weights)."""
    folder = tmp_path_factory.mktemp('sources')
    sequence = SyntheticSequence(3, SyntheticConfig(frames=DRIVE, width=WIDTH, height=HEIGHT))
    rendered = [sequence.render(i) for i in range(DRIVE)]
    blank = np.full_like(rendered[0].image, 128)
    images = ([f.image for f in rendered] + [rendered[-1].image] * len(STANDING)
              + [blank, blank, rendered[0].image])
    frames = [CameraFrame(index=i, stamp_ns=(i + 1) * PERIOD_NS, image=image, encoding='rgb8',
                          frame_id='camera_optical_frame', intrinsics=rendered[0].intrinsics)
              for i, image in enumerate(images)]
    bag = folder / 'bag'
    write_bag(bag, frames)
    torch.manual_seed(0)
    checkpoint = folder / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=MODEL), *build_networks(MODEL),
                    metadata={'what': 'fixed random weights for the sources test'})
    return bag, checkpoint, folder


def _cli(bag, checkpoint, out, extra):
    parser = argparse.ArgumentParser()
    replay_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(['replay', str(bag), '--out', str(out), '--model', str(checkpoint),
                              '--set', 'egomotion.iterations=1', *extra, '--device', 'cpu',
                              '--quiet', '--no-video', '--preview-every', '0'])
    assert args.handler(args) == 0
    return json.loads((out / 'metrics.json').read_text())


def test_metrics_and_report_count_the_sources_of_a_geometric_replay(inputs):
    bag, checkpoint, folder = inputs
    out = folder / 'geometry'
    metrics = _cli(bag, checkpoint, out, GEOMETRY)
    assert metrics['tracked'] == FRAMES and metrics['config']['geometry']['mode'] == 'essential'
    with open(out / 'frames.csv', encoding='utf-8') as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == FRAMES
    # metrics.json counts exactly what frames.csv lists frame by frame.
    for field, key in COUNT_KEYS.items():
        assert metrics[key] == count_values(r[field] for r in rows), key
    for key in ('rotation_sources', 'direction_sources', 'step_sources'):
        assert sum(metrics[key].values()) == metrics['tracked'], key
    # What the frames are: the first the network's; the drive mostly the geometry's, with the
    # road's steps; the repeated image standing; no corners in the blank ones.
    assert (rows[0]['rotation_source'], rows[0]['step_source']) == ('network', 'first_frame')
    assert metrics['rotation_sources'].get('geometry', 0) >= DRIVE - 2
    assert metrics['step_sources'].get('road', 0) >= 1
    for row in rows[DRIVE:DRIVE + len(STANDING)]:
        assert (row['rotation_source'], row['step_source'], row['geometry_fallback']) == \
            ('standing', 'standing', 'low_parallax')
    for row in rows[-len(BLIND):]:
        assert (row['rotation_source'], row['geometry_fallback']) == ('network', 'few_corners')
    assert metrics['geometry_fallbacks']['few_corners'] == len(BLIND)
    assert metrics['geometry_fallbacks']['low_parallax'] >= len(STANDING)
    # Inliers: the median over the frames that estimated an essential matrix (after the
    # first, with corners, not standing).
    estimated = [int(r['geometry_inliers']) for r in rows[1:]
                 if r['rotation_source'] != 'standing' and r['geometry_fallback'] != 'few_corners']
    assert metrics['geometry_frames'] == len(estimated) >= DRIVE - 2
    assert metrics['geometry_inliers_median'] == float(np.median(estimated)) >= 30
    report = (out / 'report.md').read_text()
    assert '## Motion sources' in report
    assert '`geometry.mode: essential`, `geometry.step: road`' in report
    for label, key in (('rotation', 'rotation_sources'), ('step length', 'step_sources'),
                       ('geometry fallbacks', 'geometry_fallbacks')):
        text = ', '.join(f'{name} {count}' for name, count in metrics[key].items())
        assert f'| {label} | {text} |' in report
    assert f'over the {len(estimated)} frames that estimated one' in report


def test_with_the_geometry_off_every_frame_is_the_networks(inputs):
    bag, checkpoint, folder = inputs
    # Our checkpoints run the geometry (Config.run_defaults): turned off by name.
    metrics = _cli(bag, checkpoint, folder / 'off', ['geometry.mode=off', 'geometry.step=network'])
    assert metrics['config']['geometry']['mode'] == 'off'
    assert metrics['rotation_sources'] == {'network': FRAMES}
    assert metrics['step_sources'] == {'first_frame': 1, 'network': FRAMES - 1}
    assert metrics['geometry_fallbacks'] == {}
    assert metrics['geometry_inliers_median'] is None and metrics['geometry_frames'] == 0
    report = (folder / 'off' / 'report.md').read_text()
    assert '| geometry fallbacks | none |' in report


def _odometry_covariances(bag):
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic == '/odom']
        return [np.array(reader.deserialize(raw, c.msgtype).pose.covariance)
                for c, _, raw in reader.messages(connections)]


def test_the_published_covariance_follows_each_frames_sources(inputs):
    bag, checkpoint, folder = inputs
    result = replay(bag, folder / 'covariance', model=checkpoint, device='cpu',
                    progress=False, preview_every=0, video=False,
                    overrides=parse_overrides(['egomotion.iterations=1'] + GEOMETRY))
    records = result.tracked
    covariances = _odometry_covariances(result.out / 'bag')
    assert len(records) == len(covariances) == FRAMES
    factors = []
    for record, covariance in zip(records, covariances):
        sources = record.sources
        expected, _ = pose_covariance(
            record.quality, LOST_QUALITY, sources.rotation_source, sources.direction_source,
            sources.step_source, sources.geometry_fallback, sources.geometry_inliers,
            sources.geometry_parallax_px)
        np.testing.assert_allclose(covariance, expected, rtol=1e-12)
        if np.isfinite(record.quality):
            growth = 1 + (record.quality / (0.1 * LOST_QUALITY)) ** 2
            factors.append(covariance[21] / (BASE_ROTATION_VARIANCE * growth))
    # Rotation variance over the residual's: standing far below the network's (1), a
    # geometric rotation from more than 100 inliers below it, the fallen-back network above.
    standing = factors[DRIVE - 1:DRIVE + 1]
    geometric = [f for r, f in zip(records[1:DRIVE], factors)
                 if r.sources.rotation_source == 'geometry' and r.sources.geometry_inliers > 100]
    blind = factors[DRIVE + 1:]
    assert len(geometric) >= DRIVE - 3 and len(blind) == len(BLIND)
    assert max(standing) < min(geometric) and max(geometric) < 1.0 < min(blind)
    assert all(f == pytest.approx(4.0) for f in blind)
