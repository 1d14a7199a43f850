"""ROS 2 (rclpy) messages built from the pipeline's numpy/Intrinsics values (messages only).

The values (twist, covariance, REP-118 depth, the path) are computed once, by
:class:`tcsfm_ros.pipeline.FramePipeline`; what goes into each field (a pose's position and
quaternion, the covariance layout, the 32FC1 bytes, the CameraInfo's K, R, P, D, a stamp's
seconds and nanoseconds) is
:mod:`tcsfm_ros.data.bags.messages`' content functions, which the bag writer wraps into rosbags
messages the same way: these functions only put it into rclpy's classes.
"""

import functools
from typing import Optional, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.bags.messages import (camera_info_content, depth_image_content,
                                          odometry_content, pose_content, PoseContent,
                                          stamp_content)
from tcsfm_ros.data.bags.typestores import newest_typestore

#: Encapsulation ids of plain CDR (big, little endian), the format of rmw_fastrtps and
#: rmw_cyclonedds for ROS 2 types and of ROS 2 bags: what rosbags' parser reads.
PLAIN_CDR = (b'\x00\x00', b'\x00\x01')


@functools.lru_cache(maxsize=None)
def _typestore():
    return newest_typestore()


def from_cdr(serialized: bytes, msgtype: str, msg_class):
    """Return the message of a raw subscription's sample (``raw=True``: serialized CDR).

    Plain CDR goes through rosbags' parser, whose arrays are read-only numpy views of
    ``serialized``: rclpy's own take builds a Python message and copies an image's bytes
    twice on the way (0.4-0.9 ms for a 340 kB rgb8 frame on a 2-core CPU, against 0.06 ms).
    Any other encapsulation goes through rclpy's deserializer (``msg_class``). Either way the
    result has the message's field names (``header.stamp.sec``, ``data``, ``k``...).

    Args:
        serialized: the sample, 4 bytes of encapsulation header first.
        msgtype: its ROS 2 type name, ``'sensor_msgs/msg/Image'``.
        msg_class: its rclpy class (``sensor_msgs.msg.Image``), for the fallback.

    Raises:
        ValueError: the bytes are not a ``msgtype`` (names the type and the size).
    """
    try:
        if serialized[:2] in PLAIN_CDR:
            return _typestore().deserialize_cdr(serialized, msgtype)
        return deserialize_message(serialized, msg_class)
    except Exception as error:  # noqa: B902 - whatever the parser raises, the frame is bad
        raise ValueError(f'undecodable {msgtype} ({len(serialized)} bytes): '
                         f'{type(error).__name__}: {error}') from None


def time_message(stamp_ns: int) -> Time:
    """Return the builtin_interfaces Time of a stamp in ns."""
    sec, nanosec = stamp_content(stamp_ns)
    return Time(sec=sec, nanosec=nanosec)


def _fill_pose(pose: Pose, content: PoseContent) -> Pose:
    position, orientation = pose.position, pose.orientation
    position.x, position.y, position.z = content.position
    orientation.x, orientation.y, orientation.z, orientation.w = content.orientation
    return pose


def pose_message(transform: np.ndarray, into: Optional[Pose] = None) -> Pose:
    """Return a geometry_msgs Pose for a ``[4,4]`` transform (m); fills ``into`` if given."""
    return _fill_pose(Pose() if into is None else into, pose_content(transform))


def odometry_message(header, child_frame: str, odom_T_base: np.ndarray,
                     covariance: Sequence[float], linear: Sequence[float],
                     angular: Sequence[float], into: Optional[Odometry] = None) -> Odometry:
    """Build the Odometry (REP-105: pose of ``child_frame`` in ``header.frame_id``).

    ``covariance`` (36, row-major 6x6) goes to the pose and the twist; ``linear`` (m/s) and
    ``angular`` (rad/s) are the base's twist in the base frame
    (:class:`tcsfm_ros.pipeline.Frame`). ``into``: a message to overwrite instead of building
    one (every field is set; a publisher copies a message when it publishes, so one message
    can be reused: constructing an Odometry's nested messages costs more than filling them).
    """
    content = odometry_content(odom_T_base, covariance, linear, angular)
    msg = Odometry() if into is None else into
    msg.header = header
    msg.child_frame_id = child_frame
    _fill_pose(msg.pose.pose, content.pose)
    msg.pose.covariance = content.covariance
    msg.twist.covariance = content.covariance
    twist = msg.twist.twist
    twist.linear.x, twist.linear.y, twist.linear.z = content.linear
    twist.angular.x, twist.angular.y, twist.angular.z = content.angular
    return msg


def depth_message(header, depth: np.ndarray) -> Image:
    """Build a 32FC1 Image of REP-118 depth ``[H,W]`` float32 m (NaN invalid, +Inf far)."""
    content = depth_image_content(depth)
    msg = Image()
    msg.header = header
    msg.height, msg.width, msg.encoding = content.height, content.width, content.encoding
    msg.is_bigendian = 0
    msg.step = content.step
    msg.data = content.data.tobytes()
    return msg


def camera_info_message(header, intrinsics: Intrinsics) -> CameraInfo:
    """Build the CameraInfo of an undistorted image with ``intrinsics``."""
    content = camera_info_content(intrinsics)
    msg = CameraInfo()
    msg.header = header
    msg.width, msg.height = content.width, content.height
    msg.distortion_model = content.distortion_model
    msg.d, msg.k, msg.r, msg.p = (content.d.tolist(), content.k.tolist(), content.r.tolist(),
                                  content.p.tolist())
    return msg


def pose_stamped(header, transform: np.ndarray) -> PoseStamped:
    """Build a PoseStamped of ``transform`` in ``header.frame_id``."""
    msg = PoseStamped()
    msg.header = header
    pose_message(transform, msg.pose)
    return msg


def transform_stamped(header, child_frame: str, transform: np.ndarray) -> TransformStamped:
    """Build the TF of ``child_frame`` in ``header.frame_id``."""
    position, orientation = pose_content(transform)
    msg = TransformStamped()
    msg.header = header
    msg.child_frame_id = child_frame
    translation, rotation = msg.transform.translation, msg.transform.rotation
    translation.x, translation.y, translation.z = position
    rotation.x, rotation.y, rotation.z, rotation.w = orientation
    return msg


def point_cloud_message(header, depth_m: np.ndarray, intrinsics: Intrinsics,
                        decimation: int) -> PointCloud2:
    """Build a decimated XYZ PointCloud2 (float32, optical frame) of the valid depth pixels."""
    step = max(1, int(decimation))
    v, u = np.mgrid[0:depth_m.shape[0]:step, 0:depth_m.shape[1]:step]
    z = depth_m[::step, ::step].astype(np.float32)
    valid = np.isfinite(z) & (z > 0)
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    points = np.stack([x[valid], y[valid], z[valid]], axis=-1).astype(np.float32)
    msg = PointCloud2()
    msg.header = header
    msg.height, msg.width = 1, points.shape[0]
    msg.fields = [PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, name in enumerate('xyz')]
    msg.is_bigendian = False
    msg.point_step = 12
    msg.row_step = 12 * points.shape[0]
    msg.is_dense = True
    msg.data = points.tobytes()
    return msg


def diagnostic_array(stamp, name: str, hardware_id: str, level: bytes, message: str,
                     values: dict) -> DiagnosticArray:
    """Build a DiagnosticArray of one status with ``values`` (str -> str) as key/value pairs."""
    status = DiagnosticStatus()
    status.name, status.hardware_id = name, hardware_id
    status.level, status.message = level, message
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    array = DiagnosticArray()
    array.header.stamp = stamp
    array.status = [status]
    return array
