"""The bench harness's camera: the messages it sends are ones the node takes as they are.

No DDS traffic: the messages are serialized in process and read back the way vo_node reads
its raw subscriptions (:func:`tcsfm_ros.ros.conversions.from_cdr`), then through the node's
camera model and decoder.
"""

import numpy as np
import pytest

pytest.importorskip('rclpy.serialization')
sensor_msgs = pytest.importorskip('sensor_msgs.msg')

from rclpy.serialization import serialize_message  # noqa: E402,I100 (after the importorskip)

from tcsfm_ros.bench.node import node_camera  # noqa: E402
from tcsfm_ros.bench.timing import texture_frames  # noqa: E402
from tcsfm_ros.camera.images import decode_image, IMAGE_MSGTYPE  # noqa: E402
from tcsfm_ros.camera.undistort import Undistorter  # noqa: E402
from tcsfm_ros.data.bags.records import CAMERA_INFO_MSGTYPE  # noqa: E402
from tcsfm_ros.ros import conversions  # noqa: E402
from tcsfm_ros.ros.bench_node import camera_messages  # noqa: E402


def test_the_bench_camera_sends_a_valid_undistorted_camera_and_its_image():
    rows, columns, camera = node_camera({'image_size': [96, 320]})
    image = texture_frames(1, (rows, columns))[0]
    stamp_ns = 1_700_000_000_987_654_321
    image_msg, info_msg = camera_messages(image, stamp_ns, camera)
    info = conversions.from_cdr(serialize_message(info_msg), CAMERA_INFO_MSGTYPE,
                                sensor_msgs.CameraInfo)
    parsed = conversions.from_cdr(serialize_message(image_msg), IMAGE_MSGTYPE,
                                  sensor_msgs.Image)
    for msg in (info, parsed):
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp_ns
        assert msg.header.frame_id == 'camera_optical_frame'
    # A standard CameraInfo of an undistorted image: R the identity, P = [K | 0], D = 0.
    np.testing.assert_array_equal(np.reshape(info.r, (3, 3)), np.eye(3))
    k = np.reshape(info.k, (3, 3))
    np.testing.assert_array_equal(np.reshape(info.p, (3, 4)), np.hstack([k, np.zeros((3, 1))]))
    assert info.distortion_model == 'plumb_bob' and not np.any(info.d)
    model = Undistorter(info.k, info.p, info.d, info.distortion_model, info.width, info.height,
                        info.r)
    assert model.intrinsics == camera and not model.distorted
    decoded, kind = decode_image(IMAGE_MSGTYPE, parsed)
    assert kind == 'rgb8'
    np.testing.assert_array_equal(model.undistort(decoded), image)
