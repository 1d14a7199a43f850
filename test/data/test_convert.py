"""`tcsfm convert`: datasets to bags, read back identical."""

from pathlib import Path
import sys

import cv2
import numpy as np
import pytest

from tcsfm_ros.cli.main import main
from tcsfm_ros.data.bags import BagReader
from tcsfm_ros.data.kitti import KittiOdometrySequence

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))
from reference import shared_dir  # noqa: E402,I100

KITTI = shared_dir() / 'data' / 'kitti_odometry'


def test_kitti_odometry_round_trip(tmp_path):
    out = tmp_path / 'bag06'
    assert main(['convert', 'kitti-odometry', str(KITTI), '--sequence', '06', '--camera', '0',
                 '--out', str(out)]) == 0
    source = KittiOdometrySequence(KITTI, '06', camera=0)
    with BagReader(out) as reader:
        frames = list(reader.frames())
        poses = reader.poses('/ground_truth/pose')
    assert len(frames) == len(source) == 51 and len(poses) == 51
    for index in (0, 25, 50):
        original = source.frame(index)
        assert np.array_equal(frames[index].image, original.image[..., 0])
        assert frames[index].stamp_ns == original.stamp_ns
        assert frames[index].intrinsics == original.intrinsics
        assert np.allclose(poses[index].parent_T_child, original.world_T_camera, atol=1e-9)


def test_folder_conversion_and_errors(tmp_path, capsys):
    images = tmp_path / 'images'
    images.mkdir()
    generator = np.random.default_rng(0)
    for index in range(3):
        cv2.imwrite(str(images / f'{index:03d}.png'),
                    generator.integers(0, 255, (32, 48, 3), dtype=np.uint8))
    (tmp_path / 'k.txt').write_text('50 50 23.5 15.5 48 32\n')
    out = tmp_path / 'bag'
    assert main(['convert', 'folder', str(images), '--intrinsics', str(tmp_path / 'k.txt'),
                 '--fps', '20', '--out', str(out)]) == 0
    with BagReader(out) as reader:
        frames = list(reader.frames())
    assert [f.stamp_ns for f in frames] == [0, 50_000_000, 100_000_000]
    assert np.array_equal(frames[1].image, cv2.imread(str(images / '001.png'))[..., ::-1])
    assert main(['convert', 'folder', str(tmp_path / 'missing'), '--intrinsics',
                 str(tmp_path / 'k.txt'), '--out', str(tmp_path / 'bag2')]) == 2
    assert 'missing' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(['convert', 'kitti-odometry', str(KITTI), '--out', str(tmp_path / 'bag3')])
