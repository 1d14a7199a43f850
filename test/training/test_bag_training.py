"""``data.source: bag``: the frames vo_node would track, in segments, trained on and replayed."""

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from tcsfm_ros.camera.undistort import Undistorter
from tcsfm_ros.cli import train as train_cli
from tcsfm_ros.core.checkpoint import build_networks, load_checkpoint
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.bag_sequence import read_bag_segments
from tcsfm_ros.data.bags import BagError, BagWriter, CameraInfoData
from tcsfm_ros.replay import replay
from tcsfm_ros.training import data as training_data
from tcsfm_ros.training.config import TrainingConfig

PERIOD_NS = 100_000_000
START_NS = 1_000_000_000
HEIGHT, WIDTH = 80, 200          # not the network's 3:1 aspect, so input.crop matters
CAMERA = Intrinsics(180.0, 178.0, 101.3, 38.7, WIDTH, HEIGHT)
D = [-0.05, 0.01, 0.0005, -0.0003, 0.0]
GAP_AFTER, BAD_AT, FRAMES = 5, 9, 14     # a 2 s stamp gap after frame 5, a bad frame at 9


def _stamp(i: int) -> int:
    return START_NS + i * PERIOD_NS + (2_000_000_000 if i > GAP_AFTER else 0)


def _images(count: int) -> list:
    """Smooth textured frames drifting right by 2 px a frame (uint8 RGB)."""
    rng = np.random.default_rng(7)
    base = rng.integers(0, 255, (HEIGHT // 4, (WIDTH + 2 * count) // 4, 3)).astype(np.uint8)
    import cv2
    world = cv2.resize(base, ((WIDTH + 2 * count), HEIGHT), interpolation=cv2.INTER_CUBIC)
    return [np.ascontiguousarray(world[:, 2 * i:2 * i + WIDTH]) for i in range(count)]


def _calibration(d=D) -> CameraInfoData:
    c = CAMERA
    k = np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])
    return CameraInfoData(k=k, p=np.hstack([k, np.zeros((3, 1))]), d=np.asarray(d, float),
                          distortion_model='plumb_bob', width=WIDTH, height=HEIGHT)


def _write(path: Path, images, camera=True, bad_at=BAD_AT, storage='mcap') -> Path:
    """Write a bag: a CameraInfo per frame, the stamp gap, a float image the node refuses."""
    with BagWriter(path, storage=storage) as writer:
        for i, image in enumerate(images):
            if camera:
                writer.write_camera_info('/camera/camera_info', _stamp(i),
                                         'camera_optical_frame', _calibration())
            if i == bad_at:
                image = np.ones((HEIGHT, WIDTH), np.float32)
            if image.dtype == np.uint8:
                writer.write_image('/camera/image_raw', _stamp(i), 'camera_optical_frame',
                                   image, 'rgb8')
            else:
                writer.write_image('/camera/image_raw', _stamp(i), 'camera_optical_frame',
                                   image)
    return path


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    return _write(tmp_path_factory.mktemp('bags') / 'drive', _images(FRAMES))


def _config(**overrides) -> TrainingConfig:
    base = {
        'train': {'steps': 2, 'batch_size': 2, 'log_every': 1, 'image_every': 0,
                  'val_every': 0, 'checkpoint_every': 2, 'tensorboard': False},
        'data': {'source': 'bag', 'train_sequences': ['.'], 'val_sequences': [],
                 'num_workers': 0},
        'model': {'image_height': 32, 'image_width': 96, 'encoder_width': 8,
                  'egomotion_channels': [8, 8, 16, 16, 32, 32, 32]},
        'egomotion': {'iterations': 2},
        'input': {'max_gap_s': 1.0},
    }
    config = TrainingConfig.from_dict(base)
    return config.with_overrides(overrides) if overrides else config


def _keep(image, intrinsics):
    return image, intrinsics, False


def test_a_gap_splits_the_segments_and_a_bad_frame_is_counted_not_bridged(bag):
    found = read_bag_segments(bag, _keep, max_gap_s=1.0)
    assert found.messages == FRAMES and found.frames == FRAMES - 1
    names = [[f.name for f in segment] for segment in found.segments]
    assert names == [[f'drive/{i:06d}' for i in range(0, 6)],
                     [f'drive/{i:06d}' for i in range(6, 9)],
                     [f'drive/{i:06d}' for i in range(10, 14)]]
    assert len(found.rejected) == 1 and found.rejected[0][0] == BAD_AT
    assert 'unsupported image encoding' in found.rejected[0][1]
    assert 'stamp jumped forward by 2.100 s' in found.splits[0]
    assert found.splits[1].startswith(f'frame {BAD_AT} rejected')
    assert '1 rejected' in found.summary() and '[6, 3, 4]' in found.summary()
    # Without the gap rule the gap is bridged, the bad frame still is not.
    assert [len(s) for s in read_bag_segments(bag, _keep, max_gap_s=0).segments] == [9, 4]
    # input.stride as the tracker: every 2nd frame after each (re)start; the phase goes on
    # over a rejected frame (it never reached the tracker).
    strided = read_bag_segments(bag, _keep, stride=2, max_gap_s=1.0)
    assert [[f.name[-2:] for f in s] for s in strided.segments] == [
        ['00', '02', '04'], ['06', '08'], ['11', '13']]
    assert strided.skipped == 6
    # The same from a sqlite3 bag.
    sqlite = read_bag_segments(_write(bag.parent / 'drive_db3', _images(FRAMES),
                                      storage='sqlite3'), _keep, max_gap_s=1.0)
    assert [[f.name[-6:] for f in s] for s in sqlite.segments] == \
        [[f.name[-6:] for f in s] for s in found.segments]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(sqlite.segments[2],
                                                                found.segments[2]))


def test_frames_are_undistorted_with_the_camera_info_as_the_node(bag):
    found = read_bag_segments(bag, _keep, max_gap_s=1.0)
    info = _calibration()
    camera = Undistorter(info.k, info.p, info.d, info.distortion_model, WIDTH, HEIGHT, info.r)
    image = _images(FRAMES)[2]
    assert not np.array_equal(camera.undistort(image), image)
    assert np.array_equal(found.segments[0][2].image, camera.undistort(image))
    assert found.segments[0][2].intrinsics == camera.intrinsics


def test_a_held_back_tail_and_a_validation_bag(bag):
    config = _config(**{'data.root': str(bag.parent), 'data.train_sequences': [bag.name],
                        'data.val_sequences': [str(bag)], 'data.val_fraction': 0.3})
    train, val, report = training_data.build_bag_windows(config.data, config.core)
    # 13 frames, the last round(3.9) = 4 held back: segments [6, 3] + tail [4] (one segment).
    assert len(train) == 4 + 1 and len(val) == 2 + (4 + 1 + 2)
    assert 'held-back tail (4 frames)' in report[0] and report[1].startswith('val bag')
    with pytest.raises(Exception, match='data.val_fraction'):
        training_data.build_bag_windows(
            *(lambda c: (c.data, c.core))(_config(**{'data.root': str(bag),
                                                     'data.val_fraction': 0.01})))


def _cli_error(capsys, tmp_path, *overrides) -> str:
    config_path = tmp_path / 'bag.yaml'
    config_path.write_text(yaml.safe_dump(_config().to_dict()))
    status = train_cli.main(['--config', str(config_path), '--out', str(tmp_path / 'run'),
                             '--no-progress', *overrides])
    captured = capsys.readouterr()
    assert status == 2 and 'Traceback' not in captured.err
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_a_bad_bag_topic_camera_or_file_fails_at_start_with_one_line(bag, tmp_path, capsys):
    line = _cli_error(capsys, tmp_path, f'data.root={tmp_path / "missing.mcap"}')
    assert 'missing.mcap' in line
    line = _cli_error(capsys, tmp_path, f'data.root={bag}', 'data.image_topic=/nope')
    assert "'/nope'" in line and str(bag) in line
    no_info = _write(tmp_path / 'no_info', _images(5), camera=False, bad_at=-1)
    line = _cli_error(capsys, tmp_path, f'data.root={no_info}')
    assert 'no CameraInfo topic' in line and 'no_info' in line
    truncated = _write(tmp_path / 'cut', _images(8), bad_at=-1)
    mcap = next(truncated.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size * 2 // 3])
    line = _cli_error(capsys, tmp_path, f'data.root={truncated}')
    assert 'cut: cannot read bag' in line and 'File end magic is invalid' in line
    line = _cli_error(capsys, tmp_path, f'data.root={mcap}')     # the bare file, too
    assert f'{mcap.name}: cannot read bag' in line
    with pytest.raises(BagError, match='no usable frame'):
        read_bag_segments(_write(tmp_path / 'all_bad', _images(1), bad_at=0), _keep)


def test_train_on_a_bag_then_replay_the_checkpoint(bag, tmp_path, capsys):
    config_path = tmp_path / 'bag.yaml'
    config_path.write_text(yaml.safe_dump(_config().to_dict()))
    out = tmp_path / 'run'
    status = train_cli.main(['--config', str(config_path), '--out', str(out), '--no-progress',
                             f'data.root={bag}'])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert 'segment(s) of [6, 3, 4] frames' in captured.err and '1 rejected' in captured.err
    assert '7 training windows' in captured.err
    assert 'segment(s) of [6, 3, 4]' in (out / 'data_report.txt').read_text()
    checkpoint = out / 'checkpoints' / 'last.pt'
    assert load_checkpoint(checkpoint).config.input.max_gap_s == 1.0
    result = replay(bag, tmp_path / 'replay', model=checkpoint, gt_auto=False, device='cpu',
                    progress=False, preview_every=0, video=False)
    assert len(result.tracked) == FRAMES - 1 and len(result.gaps) == 1


@pytest.mark.parametrize('crop,stride', [(True, 2), (False, 1)])
def test_training_windows_are_the_pixels_replay_feeds_the_tracker(bag, tmp_path, crop, stride):
    config = _config(**{'data.root': str(bag), 'input.crop': crop, 'input.stride': stride})
    found = training_data.read_bag(config.data, config.core, '.')
    depth, egomotion = build_networks(config.core.model)
    seen = []
    depth.register_forward_pre_hook(lambda module, args: seen.append(args[0].detach().clone()))
    result = replay(bag, tmp_path / 'replay', networks=(depth, egomotion), config=config.core,
                    gt_auto=False, device='cpu', progress=False, preview_every=0, video=False)
    assert [r['reason'][:12] for r in result.metrics['restarts']] == ['stamp jumped']
    frames = [frame for segment in found.segments for frame in segment]
    assert len(seen) == len(frames) == (13 if stride == 1 else 7)
    for frame, network_input in zip(frames, seen):
        expected = torch.from_numpy(frame.image).permute(2, 0, 1).float() / 255.0
        assert torch.equal(network_input[0], expected), frame.name
    # The training windows are made of exactly those frames, with their intrinsics.
    train, _, _ = training_data.build_bag_windows(config.data, config.core)
    first = found.segments[0]
    sample = (train.datasets[0] if hasattr(train, 'datasets') else train)[0]
    for position in range(3):
        assert torch.equal(sample['images'][position],
                           torch.from_numpy(first[position].image).permute(2, 0, 1) / 255.0)
    assert torch.equal(sample['intrinsics'], first[1].intrinsics.matrix(torch.float32))


def test_a_stamp_going_back_or_a_camera_change_starts_a_segment(tmp_path):
    images = _images(10)
    other = _calibration()
    other.k = other.k.copy()
    other.k[0, 0] = 200.0
    other.p = np.hstack([other.k, np.zeros((3, 1))])
    loop = [START_NS + PERIOD_NS * i for i in (0, 1, 2, 3, 4, 5, 6, 1, 2, 3)]
    for name, stamps, camera in (('camera', [START_NS + PERIOD_NS * i for i in range(10)],
                                  lambda i: other if 3 <= i < 7 else _calibration()),
                                 ('loop', loop, lambda i: _calibration())):
        with BagWriter(tmp_path / name) as writer:
            write = writer.write
            for i, (image, stamp) in enumerate(zip(images, stamps)):
                # Received in order (bag time), stamped as recorded (a bag played twice).
                writer.write = lambda t, m, msg, _, i=i: write(t, m, msg, START_NS + i * 1000)
                writer.write_camera_info('/camera/camera_info', stamp, 'camera_optical_frame',
                                         camera(i))
                writer.write_image('/camera/image_raw', stamp, 'camera_optical_frame', image,
                                   'rgb8')
    found = read_bag_segments(tmp_path / 'camera', _keep, max_gap_s=1.0)
    assert [len(s) for s in found.segments] == [3, 4, 3] and not found.rejected
    assert all(s.startswith('camera changed from') for s in found.splits)
    found = read_bag_segments(tmp_path / 'loop', _keep, max_gap_s=1.0)
    assert [len(s) for s in found.segments] == [7, 3] and not found.rejected
    assert found.splits == [f'stamp went back from {loop[6]} to {loop[7]} ns (bag loop?)']
