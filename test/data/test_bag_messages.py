"""The one-of-each helpers the bags package and the image decoder share with other layers."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tcsfm_ros.camera.images import mono16_to_mono8
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.bags import BagError, BagReader, CameraFrame, pose_msg_to_matrix, write_bag
from tcsfm_ros.data.bags import messages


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


def test_message_content_known_answers():
    s = math.sqrt(0.5)
    quarter_turn = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], np.float32)
    position, orientation = messages.pose_content(quarter_turn)
    assert position == (1.0, 2.0, 3.0)
    assert orientation == pytest.approx((0.0, 0.0, s, s), abs=1e-15)
    assert all(type(v) is float for v in position + orientation)
    # The covariance goes row-major into 36 values, the same array for the pose and the twist.
    covariance = np.arange(36.0).reshape(6, 6)
    odometry = messages.odometry_content(np.eye(4), covariance, (1, 2, 3), [0.5, 0, -0.5])
    assert odometry.covariance.dtype == np.float64 and odometry.covariance[7] == 7.0
    assert (odometry.linear, odometry.angular) == ((1.0, 2.0, 3.0), (0.5, 0.0, -0.5))
    # REP-118 depth: 32FC1, little endian, NaN and +Inf kept, step = 4 * width.
    depth = np.array([[1.5, np.nan, np.inf], [2.0, 3.0, 0.25]])
    image = messages.depth_image_content(depth)
    assert (image.encoding, image.height, image.width, image.step) == ('32FC1', 2, 3, 12)
    np.testing.assert_array_equal(np.frombuffer(image.data.tobytes(), '<f4').reshape(2, 3),
                                  depth.astype(np.float32))
    with pytest.raises(ValueError, match=r'\[H,W\]'):
        messages.depth_image_content(np.zeros((2, 3, 1), np.float32))
    # Plain intrinsics: an undistorted pinhole camera.
    info = messages.camera_info_content(Intrinsics(40.0, 41.0, 23.5, 15.5, 48, 32))
    assert (info.width, info.height, info.distortion_model) == (48, 32, 'plumb_bob')
    assert info.k.tolist() == [40.0, 0.0, 23.5, 0.0, 41.0, 15.5, 0.0, 0.0, 1.0]
    assert info.p.tolist() == [40.0, 0.0, 23.5, 0.0, 0.0, 41.0, 15.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert info.r.tolist() == np.eye(3).reshape(-1).tolist() and info.d.tolist() == [0.0] * 5
    assert messages.stamp_content(1_700_000_000_123_456_789) == (1_700_000_000, 123_456_789)
