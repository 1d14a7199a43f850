"""``data.source: kitti_raw`` and ``robotcar``: the conversion loaders as training sources."""

from pathlib import Path
import sys

import cv2
import numpy as np
import pytest
import torch

from tcsfm_ros.core.config import ConfigError
from tcsfm_ros.data.robotcar import mosaic
from tcsfm_ros.training import data as training_data
from tcsfm_ros.training.config import TrainingConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from reference import shared_dir  # noqa: E402,I100

RAW = shared_dir() / 'data' / 'kitti_raw_depth'   # only its calibration files are used here


def _config(source, root, sequences, **data):
    return TrainingConfig.from_dict({
        'data': {'source': source, 'root': str(root), 'train_sequences': sequences,
                 'val_sequences': [], 'num_workers': 0, **data},
        'model': {'image_height': 32, 'image_width': 96, 'encoder_width': 8}})


def _smooth(height, width, shift):
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rgb = np.stack([40 + 0.2 * (u + shift), 200 - 1.5 * v, 60 + 0.1 * u + v], axis=-1)
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8)


def test_kitti_raw_drives_give_windows_with_the_rectified_intrinsics(tmp_path):
    date = tmp_path / '2011_09_26'
    drive = date / '2011_09_26_drive_0001_sync'
    (drive / 'image_02' / 'data').mkdir(parents=True)
    (date / 'calib_cam_to_cam.txt').symlink_to(RAW / 'calib_cam_to_cam.txt')
    for i in range(5):
        cv2.imwrite(str(drive / 'image_02' / 'data' / f'{i:010d}.png'), _smooth(375, 1242, i))
    config = _config('kitti_raw', tmp_path, ['2011_09_26/2011_09_26_drive_0001_sync'])
    windows = training_data.build_windows(config.data, config.core, config.data.train_sequences)
    assert len(windows) == 3 and not training_data.has_depth(windows)
    sample = windows[1]
    assert sample['images'].shape == (3, 3, 32, 96)
    assert sample['indices'].tolist() == [1, 2, 3] and sample['name'].endswith('0000000002')
    # K of the target: P_rect_02's 3x3, scaled pixel-centre correctly to 96x32.
    p = [float(v) for v in next(line for line in (RAW / 'calib_cam_to_cam.txt').read_text()
                                .splitlines() if line.startswith('P_rect_02:')).split()[1:]]
    sx, sy = 96 / 1242, 32 / 375
    assert torch.allclose(sample['intrinsics'], torch.tensor(
        [[p[0] * sx, 0, (p[2] + 0.5) * sx - 0.5], [0, p[5] * sy, (p[6] + 0.5) * sy - 0.5],
         [0, 0, 1]], dtype=torch.float32))
    with pytest.raises(ConfigError, match='drive_0002'):
        training_data.build_windows(config.data, config.core, ['2011_09_26/drive_0002'])


def test_robotcar_folders_are_demosaiced_and_undistorted_with_the_sdk_models(tmp_path):
    images = tmp_path / 'run' / 'mono_left'
    models = tmp_path / 'models'
    images.mkdir(parents=True)
    models.mkdir()
    height, width = 48, 144
    for i in range(4):
        cv2.imwrite(str(images / f'{1_400_000_000_000_000 + 62_500 * i}.png'),
                    mosaic(_smooth(height, width, 3 * i), 'rggb'))
    (models / 'mono_left.txt').write_text('50.0 51.0 71.5 23.5\n')
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    np.concatenate([u.reshape(-1), v.reshape(-1)]).tofile(
        models / 'mono_left_distortion_lut.bin')
    config = _config('robotcar', tmp_path, ['run/mono_left'], camera_models=str(models))
    windows = training_data.build_windows(config.data, config.core, config.data.train_sequences)
    assert len(windows) == 2
    sample = windows[0]
    assert sample['stamps_ns'].tolist() == [1_400_000_000_000_000_000 + 62_500_000 * i
                                            for i in range(3)]
    assert torch.allclose(sample['intrinsics'][0, 0], torch.tensor(50.0 * 96 / 144))
    # The identity LUT and a smooth image: the demosaiced frame is the image (to a few levels).
    expected = torch.from_numpy(cv2.resize(_smooth(height, width, 3), (96, 32),
                                           interpolation=cv2.INTER_AREA)).permute(2, 0, 1)
    assert (sample['images'][1] * 255 - expected.float()).abs()[:, 2:-2, 2:-2].max() < 12
    with pytest.raises(ConfigError, match='data.camera_models'):
        bare = _config('robotcar', tmp_path, ['run/mono_left'])
        training_data.build_windows(bare.data, bare.core, bare.data.train_sequences)
