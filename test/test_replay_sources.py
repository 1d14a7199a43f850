"""``tcsfm replay`` reports where every frame's motion came from, and its covariance follows.

A short synthetic drive rendered at a camera-like 320x96 (the geometric stage tracks corners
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
from tcsfm_ros.data.bags import CameraFrame, write_bag
from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
from tcsfm_ros.replay import parse_overrides, replay

WIDTH, HEIGHT, DRIVE = 320, 96, 8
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
    driving = DRIVE - 1  # every frame after the first
    assert metrics['rotation_sources'] == {'geometry': driving, 'network': 1 + len(BLIND),
                                           'standing': len(STANDING)}
    assert metrics['direction_sources'] == metrics['rotation_sources']
    # The road gave every driving step; the blind frames keep the previous (standing) step:
    # no metric depth scale yet from the random network (camera_height_unavailable).
    assert metrics['step_sources'] == {'first_frame': 1, 'road': driving,
                                       'standing': len(STANDING), 'previous': len(BLIND)}
    assert metrics['geometry_fallbacks'] == {'few_corners': len(BLIND),
                                             'low_parallax': len(STANDING)}
    # Inliers: the driving frames estimated an essential matrix (and only they).
    assert metrics['geometry_frames'] == driving
    assert 30 <= metrics['geometry_inliers_median'] <= 1000
    for key in ('rotation_sources', 'direction_sources', 'step_sources'):
        assert sum(metrics[key].values()) == metrics['tracked'], key
    # frames.csv: the same sources, frame by frame.
    with open(out / 'frames.csv', encoding='utf-8') as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == FRAMES
    assert [r['rotation_source'] for r in rows[1:DRIVE]] == ['geometry'] * driving
    assert {r['geometry_fallback'] for r in rows[DRIVE:DRIVE + len(STANDING)]} == \
        {'low_parallax'}
    assert [r['step_source'] for r in rows[-len(BLIND):]] == ['previous'] * len(BLIND)
    inliers = sorted(int(r['geometry_inliers']) for r in rows[1:DRIVE])
    assert metrics['geometry_inliers_median'] == float(np.median(inliers))
    report = (out / 'report.md').read_text()
    assert '## Motion sources' in report
    assert '`geometry.mode: essential`, `geometry.step: road`' in report
    assert (f'| rotation | geometry {driving}, network {len(BLIND) + 1}, '
            f'standing {len(STANDING)} |') in report
    assert (f'| geometry fallbacks | few_corners {len(BLIND)}, '
            f'low_parallax {len(STANDING)} |') in report
    assert f'over the {driving} frames that estimated one' in report


def test_with_the_geometry_off_every_frame_is_the_networks(inputs):
    bag, checkpoint, folder = inputs
    metrics = _cli(bag, checkpoint, folder / 'off', [])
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
        expected, _ = pose_covariance(
            record.quality, LOST_QUALITY, record.rotation_source, record.direction_source,
            record.step_source, record.geometry_fallback, record.geometry_inliers,
            record.geometry_parallax_px)
        np.testing.assert_allclose(covariance, expected, rtol=1e-12)
        if np.isfinite(record.quality):
            growth = 1 + (record.quality / (0.1 * LOST_QUALITY)) ** 2
            factors.append(covariance[21] / (BASE_ROTATION_VARIANCE * growth))
    # Rotation variance over the residual's: geometry (about 100 inliers) about the
    # network's, standing far below, the fallen-back network above.
    driving, standing, blind = (factors[:DRIVE - 1], factors[DRIVE - 1:DRIVE + 1],
                                factors[DRIVE + 1:])
    assert max(standing) < min(driving) and max(driving) < min(blind)
    assert all(0.3 < f < 2.0 for f in driving) and all(f == pytest.approx(4.0) for f in blind)
