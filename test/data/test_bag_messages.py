"""The one-of-each helpers the bags package and the image decoder share with other layers."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tcsfm_ros.camera.images import mono16_to_mono8
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.bags import BagError, BagReader, CameraFrame, pose_msg_to_matrix, write_bag


def _xyz(x, y, z):
    return SimpleNamespace(x=x, y=y, z=z)


def _quaternion(x, y, z, w):
    return SimpleNamespace(x=x, y=y, z=z, w=w)


def test_mono16_to_mono8_keeps_the_high_byte():
    deep = np.array([[0, 255, 256, 65535], [4660, 43981, 511, 512]], np.uint16)
    mono = mono16_to_mono8(deep)
    assert mono.dtype == np.uint8 and mono.shape == deep.shape
    assert mono.tolist() == [[0, 0, 1, 255], [18, 171, 1, 2]]


def test_pose_msg_to_matrix_reads_pose_and_transform():
    s = math.sqrt(0.5)
    expected = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], float)
    pose = SimpleNamespace(position=_xyz(1.0, 2.0, 3.0), orientation=_quaternion(0, 0, s, s))
    transform = SimpleNamespace(translation=_xyz(1.0, 2.0, 3.0),
                                rotation=_quaternion(0, 0, 2 * s, 2 * s))  # not normalised
    np.testing.assert_allclose(pose_msg_to_matrix(pose), expected, atol=1e-15)
    np.testing.assert_allclose(pose_msg_to_matrix(transform), expected, atol=1e-15)
    with pytest.raises(ValueError, match='not a rotation'):
        pose_msg_to_matrix(SimpleNamespace(position=_xyz(0, 0, 0),
                                           orientation=_quaternion(0, 0, 0, 0)))
    with pytest.raises(ValueError, match='not a rotation'):
        pose_msg_to_matrix(SimpleNamespace(position=_xyz(0, 0, 0),
                                           orientation=_quaternion(0, 0, 0, float('nan'))))


def test_pick_image_topic_and_info_topic_are_public(tmp_path):
    intrinsics = Intrinsics(40.0, 40.0, 23.5, 15.5, 48, 32)
    frames = [CameraFrame(i, 1000 + i, np.zeros((32, 48), np.uint8), 'mono8', 'cam', intrinsics)
              for i in range(2)]
    path = tmp_path / 'one'
    write_bag(path, frames, image_topic='/cam/image_raw', info_topic='/cam/camera_info')
    with BagReader(path) as reader:
        assert reader.pick_image_topic() == '/cam/image_raw'
        assert reader.pick_image_topic('/cam/image_raw') == '/cam/image_raw'
        assert reader.pick_info_topic('/cam/image_raw') == '/cam/camera_info'
        with pytest.raises(BagError, match="no topic '/other'"):
            reader.pick_image_topic('/other')
        with pytest.raises(BagError, match='is sensor_msgs/msg/CameraInfo'):
            reader.pick_image_topic('/cam/camera_info')
