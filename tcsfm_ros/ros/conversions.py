"""Conversions between ROS 2 messages and the core's numpy/Intrinsics types (no cv_bridge)."""

import math
from typing import Optional, Tuple

import cv2
from geometry_msgs.msg import Pose, PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
import numpy as np
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.session import pose_covariance
from tcsfm_ros.data.images import decode_compressed, decode_raw
from tcsfm_ros.data.undistort import Undistorter


def image_to_array(msg) -> np.ndarray:
    """Decode a sensor_msgs Image or CompressedImage to ``HxWx3`` RGB or ``HxW`` uint8.

    mono16 keeps its high byte. Raises ``ValueError`` naming the encoding problem.
    """
    if hasattr(msg, 'encoding'):
        image, kind = decode_raw(msg.height, msg.width, msg.encoding, msg.step, msg.data,
                                 bool(msg.is_bigendian))
    else:
        image, kind = decode_compressed(msg.format, msg.data)
    if kind == 'mono16':
        image = (image >> 8).astype(np.uint8)
    return image


def camera_model(msg: CameraInfo) -> Undistorter:
    """Return the :class:`Undistorter` of a CameraInfo (``ValueError`` if it is unusable)."""
    return Undistorter(msg.k, msg.p, msg.d, msg.distortion_model, msg.width, msg.height)


def rotation_to_quaternion(rotation: np.ndarray) -> Tuple[float, float, float, float]:
    """Return ``(x, y, z, w)`` of a rotation matrix ``[3,3]`` (Shepperd's method)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return x / norm, y / norm, z / norm, w / norm


def matrix_to_pose(transform: np.ndarray) -> Pose:
    """Return a geometry_msgs Pose for a ``[4,4]`` transform."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in transform[:3, 3])
    q = rotation_to_quaternion(transform[:3, :3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
    return pose


def odometry_message(header, child_frame: str, odom_T_base: np.ndarray,
                     previous_T_base: Optional[np.ndarray], dt_s: float, quality: float,
                     lost_quality: float) -> Tuple[Odometry, bool]:
    """Build the Odometry (REP-105: pose of ``child_frame`` in ``header.frame_id``).

    The twist is the frame-to-frame motion of the base expressed in the base frame, divided by
    ``dt_s``; zero (with the same covariance) for the first frame.
    """
    msg = Odometry()
    msg.header = header
    msg.child_frame_id = child_frame
    msg.pose.pose = matrix_to_pose(odom_T_base)
    values, lost = pose_covariance(quality, lost_quality)
    msg.pose.covariance = [float(v) for v in values]
    msg.twist.covariance = [float(v) for v in values]
    if previous_T_base is not None and dt_s > 0:
        delta = np.linalg.inv(previous_T_base) @ odom_T_base
        msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = (
            float(v) / dt_s for v in delta[:3, 3])
        rotation_vector, _ = cv2.Rodrigues(delta[:3, :3])
        msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z = (
            float(v) / dt_s for v in rotation_vector.reshape(-1))
    return msg, lost


def depth_message(header, depth_m: np.ndarray, max_range_m: float) -> Image:
    """Build a REP-118 depth image: 32FC1 metres, NaN invalid, +Inf beyond ``max_range_m``."""
    depth = depth_m.astype(np.float32).copy()
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    depth[depth >= max_range_m] = np.inf
    msg = Image()
    msg.header = header
    msg.height, msg.width = depth.shape
    msg.encoding = '32FC1'
    msg.is_bigendian = 0
    msg.step = 4 * depth.shape[1]
    msg.data = depth.tobytes()
    return msg


def camera_info_message(header, intrinsics: Intrinsics) -> CameraInfo:
    """Build the CameraInfo of an undistorted image with ``intrinsics``."""
    msg = CameraInfo()
    msg.header = header
    msg.width, msg.height = intrinsics.width, intrinsics.height
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [intrinsics.fx, 0.0, intrinsics.cx, 0.0, intrinsics.fy, intrinsics.cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [intrinsics.fx, 0.0, intrinsics.cx, 0.0, 0.0, intrinsics.fy, intrinsics.cy, 0.0,
             0.0, 0.0, 1.0, 0.0]
    return msg


def pose_stamped(header, transform: np.ndarray) -> PoseStamped:
    """Build a PoseStamped of ``transform`` in ``header.frame_id``."""
    msg = PoseStamped()
    msg.header = header
    msg.pose = matrix_to_pose(transform)
    return msg


def transform_stamped(header, child_frame: str, transform: np.ndarray) -> TransformStamped:
    """Build the TF of ``child_frame`` in ``header.frame_id``."""
    msg = TransformStamped()
    msg.header = header
    msg.child_frame_id = child_frame
    pose = matrix_to_pose(transform)
    msg.transform.translation.x = pose.position.x
    msg.transform.translation.y = pose.position.y
    msg.transform.translation.z = pose.position.z
    msg.transform.rotation = pose.orientation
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
