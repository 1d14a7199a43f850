"""The node's message conversions: raw CDR samples in, a reused Odometry out.

vo_node subscribes to camera_info and the image raw (``raw=True``) and parses the CDR with
:func:`tcsfm_ros.ros.conversions.from_cdr`; these tests hold it to rclpy's own
deserializer, field by field and through the decoder, and check that a reused Odometry
serializes exactly like a freshly built one. No DDS traffic: rclpy serializes in process.
"""

import numpy as np
import pytest

rclpy_serialization = pytest.importorskip('rclpy.serialization')
sensor_msgs = pytest.importorskip('sensor_msgs.msg')

from nav_msgs.msg import Odometry  # noqa: E402,I100 (after the importorskip)
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from tcsfm_ros.camera.images import COMPRESSED_MSGTYPE, decode_image, IMAGE_MSGTYPE  # noqa: E402
from tcsfm_ros.data.bags.records import CAMERA_INFO_MSGTYPE  # noqa: E402
from tcsfm_ros.ros import conversions  # noqa: E402


def _image(encoding, height, width, channels, itemsize, padding, bigendian, seed):
    rng = np.random.default_rng(seed)
    msg = sensor_msgs.Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000 + seed, 123_456_789
    msg.header.frame_id = f'camera_{seed}_optical_frame'
    msg.height, msg.width, msg.encoding = height, width, encoding
    msg.is_bigendian = int(bigendian)
    msg.step = width * channels * itemsize + padding
    msg.data = rng.integers(0, 256, msg.step * height, dtype=np.uint8).tobytes()
    return msg


IMAGES = [('rgb8', 5, 7, 3, 1, 0, False), ('bgr8', 4, 6, 3, 1, 3, False),
          ('mono8', 3, 9, 1, 1, 5, False), ('mono16', 4, 5, 1, 2, 2, True),
          ('mono16', 2, 3, 1, 2, 0, False)]


@pytest.mark.parametrize('seed,case', list(enumerate(IMAGES)), ids=[c[0] for c in IMAGES])
def test_a_raw_image_parses_as_rclpy_deserializes_it(seed, case):
    msg = _image(*case, seed=seed)
    serialized = serialize_message(msg)
    assert serialized[:2] in conversions.PLAIN_CDR  # what rmw_fastrtps writes
    parsed = conversions.from_cdr(serialized, IMAGE_MSGTYPE, sensor_msgs.Image)
    reference = deserialize_message(serialized, sensor_msgs.Image)
    assert (parsed.header.stamp.sec, parsed.header.stamp.nanosec) == (
        reference.header.stamp.sec, reference.header.stamp.nanosec)
    assert parsed.header.frame_id == reference.header.frame_id
    for field in ('height', 'width', 'encoding', 'step', 'is_bigendian'):
        assert getattr(parsed, field) == getattr(reference, field), field
    assert bytes(parsed.data) == bytes(reference.data)
    image, kind = decode_image(IMAGE_MSGTYPE, parsed)
    expected, expected_kind = decode_image(IMAGE_MSGTYPE, reference)
    assert kind == expected_kind and image.dtype == expected.dtype
    np.testing.assert_array_equal(image, expected)
    assert image.flags.writeable  # the decoder copies: nothing downstream sees the sample


def test_a_raw_compressed_image_and_camera_info_parse_as_rclpy_deserializes_them():
    import cv2
    pixels = np.random.default_rng(3).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    compressed = sensor_msgs.CompressedImage(format='png')
    compressed.data = cv2.imencode('.png', pixels)[1].tobytes()
    parsed = conversions.from_cdr(serialize_message(compressed), COMPRESSED_MSGTYPE,
                                  sensor_msgs.CompressedImage)
    image, kind = decode_image(COMPRESSED_MSGTYPE, parsed)
    expected, _ = decode_image(COMPRESSED_MSGTYPE, compressed)
    np.testing.assert_array_equal(image, expected)
    info = sensor_msgs.CameraInfo(width=640, height=480, distortion_model='rational_polynomial')
    info.k = [500.0, 0.0, 320.5, 0.0, 501.0, 240.25, 0.0, 0.0, 1.0]
    info.p = [500.0, 0.0, 320.5, 0.1, 0.0, 501.0, 240.25, 0.2, 0.0, 0.0, 1.0, 0.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.d = [0.1, -0.2, 0.001, 0.002, 0.03, 0.0, 0.0, 0.004]
    parsed = conversions.from_cdr(serialize_message(info), CAMERA_INFO_MSGTYPE,
                                  sensor_msgs.CameraInfo)
    assert (parsed.width, parsed.height, parsed.distortion_model) == (
        640, 480, 'rational_polynomial')
    for field in ('k', 'p', 'r', 'd'):
        assert list(getattr(parsed, field)) == list(getattr(info, field)), field


def test_an_undecodable_sample_is_a_value_error_naming_the_type():
    serialized = serialize_message(_image('rgb8', 4, 4, 3, 1, 0, False, seed=0))
    with pytest.raises(ValueError, match=r'undecodable sensor_msgs/msg/Image \(30 bytes\)'):
        conversions.from_cdr(serialized[:30], IMAGE_MSGTYPE, sensor_msgs.Image)
    # Not plain CDR: left to rclpy's deserializer, whose refusal is reported the same way.
    with pytest.raises(ValueError, match='undecodable sensor_msgs/msg/Image'):
        conversions.from_cdr(b'\x00\x0b' + serialized[2:40], IMAGE_MSGTYPE, sensor_msgs.Image)


def test_a_reused_odometry_serializes_like_a_new_one():
    rng = np.random.default_rng(5)
    reused = Odometry()
    for index in range(3):
        angle = rng.uniform(-np.pi, np.pi)
        pose = np.eye(4)
        pose[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
        pose[:3, 3] = rng.normal(size=3)
        covariance = np.diag(rng.uniform(0.1, 1.0, 6)).reshape(-1)
        linear, angular = rng.normal(size=3), rng.normal(size=3)
        header = Header(frame_id='odom')
        header.stamp.sec, header.stamp.nanosec = 100 + index, 7 * index
        fresh = conversions.odometry_message(header, 'base_link', pose, covariance, linear,
                                             angular)
        filled = conversions.odometry_message(header, 'base_link', pose, covariance, linear,
                                              angular, into=reused)
        assert filled is reused
        assert serialize_message(filled) == serialize_message(fresh)
        assert fresh.pose.pose.position.x == pose[0, 3]
        assert fresh.twist.twist.angular.z == angular[2]
        np.testing.assert_array_equal(fresh.twist.covariance, covariance)


def _same_fields(ours, theirs, where=''):
    """Assert two rosbags messages hold the same values, field by field (NaN equal to NaN)."""
    if isinstance(ours, np.ndarray):
        assert ours.dtype == theirs.dtype and ours.tobytes() == theirs.tobytes(), where
    elif hasattr(ours, '__dataclass_fields__'):
        for name in ours.__dataclass_fields__:
            _same_fields(getattr(ours, name), getattr(theirs, name), f'{where}.{name}')
    elif isinstance(ours, list):
        assert len(ours) == len(theirs), where
        for index, (a, b) in enumerate(zip(ours, theirs)):
            _same_fields(a, b, f'{where}[{index}]')
    else:
        assert ours == theirs, (where, ours, theirs)


def test_the_node_publishes_what_the_bag_writer_writes():
    """The rclpy messages and the rosbags messages of the same values agree field by field."""
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.data.bags import messages
    from tcsfm_ros.data.bags.typestores import newest_typestore
    store = newest_typestore()
    types = store.types
    rng = np.random.default_rng(11)
    stamp_ns = 1_700_000_000_123_456_789
    pose = np.eye(4)
    angle = 2.9  # near a half turn: the quaternion's branch matters
    pose[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    pose[:3, 3] = rng.normal(size=3)
    covariance = rng.normal(size=36)
    linear, angular = rng.normal(size=3), rng.normal(size=3)
    depth = rng.uniform(1.0, 80.0, (4, 6)).astype(np.float32)
    depth[0, 0], depth[1, 2] = np.nan, np.inf
    intrinsics = Intrinsics(40.0, 41.0, 2.5, 1.5, 6, 4)
    header = Header(stamp=conversions.time_message(stamp_ns), frame_id='odom')
    bag_header = messages.header_msg(types, stamp_ns, 'odom')
    pairs = {
        'nav_msgs/msg/Odometry': (
            conversions.odometry_message(header, 'base_link', pose, covariance, linear, angular),
            messages.odometry_msg(types, bag_header, 'base_link', messages.odometry_content(
                pose, covariance, linear, angular))),
        'geometry_msgs/msg/TransformStamped': (
            conversions.transform_stamped(header, 'base_link', pose),
            types['geometry_msgs/msg/TransformStamped'](
                header=bag_header, child_frame_id='base_link',
                transform=messages.transform_msg(types, pose))),
        'geometry_msgs/msg/PoseStamped': (
            conversions.pose_stamped(header, pose),
            types['geometry_msgs/msg/PoseStamped'](header=bag_header,
                                                   pose=messages.pose_msg(types, pose))),
        IMAGE_MSGTYPE: (conversions.depth_message(header, depth),
                        messages.image_msg(types, bag_header,
                                           messages.depth_image_content(depth))),
        CAMERA_INFO_MSGTYPE: (conversions.camera_info_message(header, intrinsics),
                              messages.camera_info_msg(types, bag_header, intrinsics)),
    }
    for msgtype, (published, written) in pairs.items():
        _same_fields(store.deserialize_cdr(serialize_message(published), msgtype),
                     store.deserialize_cdr(store.serialize_cdr(written, msgtype), msgtype),
                     msgtype)
