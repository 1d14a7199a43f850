"""Message <-> numpy conversions shared by the bag reader and the writers.

Reading works on any object with the fields of the message (rosbags messages, rclpy messages,
a plain namespace), ROS 2 or ROS 1 field names. Building takes ``types``, the ``types``
mapping of a rosbags typestore (message type name -> class).

Quaternions are ``x y z w`` and go through :mod:`tcsfm_ros.core.geometry.rotations`.
"""

from typing import Tuple

import numpy as np

from tcsfm_ros.camera.images import IMAGE_MSGTYPE
from tcsfm_ros.core.geometry.rotations import matrix_to_quaternion, pose_to_matrix
from tcsfm_ros.data.bags.records import (CameraFrame, CameraInfoData, ODOMETRY_MSGTYPE,
                                         POSE_STAMPED_MSGTYPE)

# --- reading: message -> numpy -------------------------------------------------------------


def stamp_ns(stamp) -> int:
    """Return a ROS 2 (``sec``, ``nanosec``) or ROS 1 (``sec``, ``nsec``) time in ns."""
    nanosec = getattr(stamp, 'nanosec', None)
    if nanosec is None:
        nanosec = getattr(stamp, 'nsec', 0)
    return int(stamp.sec) * 1_000_000_000 + int(nanosec)


def header_stamp(msg, bag_time_ns: int) -> int:
    """Return ``msg.header.stamp`` in ns, or the bag's receive time where the stamp is zero."""
    stamp = stamp_ns(msg.header.stamp)
    return stamp if stamp != 0 else int(bag_time_ns)


def _field(msg, *names):
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise AttributeError(f'message has none of the fields {names}')


def camera_info_from_msg(msg, bag_time_ns: int) -> CameraInfoData:
    """Convert a ROS 2 (``k``, ``p``, ``d``, ``r``) or ROS 1 (``K``...) CameraInfo."""
    return CameraInfoData(
        k=np.asarray(_field(msg, 'k', 'K'), dtype=np.float64).reshape(3, 3).copy(),
        p=np.asarray(_field(msg, 'p', 'P'), dtype=np.float64).reshape(3, 4).copy(),
        d=np.asarray(_field(msg, 'd', 'D'), dtype=np.float64).reshape(-1).copy(),
        distortion_model=str(msg.distortion_model), width=int(msg.width),
        height=int(msg.height),
        r=np.asarray(_field(msg, 'r', 'R'), dtype=np.float64).reshape(3, 3).copy(),
        frame_id=str(msg.header.frame_id), stamp_ns=header_stamp(msg, bag_time_ns))


def pose_msg_to_matrix(pose) -> np.ndarray:
    """Convert a ``geometry_msgs`` Pose or Transform to a 4x4 float64 matrix.

    Takes a Pose (``position``, ``orientation``) or a Transform (``translation``,
    ``rotation``); the quaternion is normalised. The one pose message -> matrix conversion
    of the package (bag reading, the demo).

    Raises:
        ValueError: the quaternion is not finite or has norm below 1e-9.
    """
    if hasattr(pose, 'position'):
        t, q = pose.position, pose.orientation
    else:
        t, q = pose.translation, pose.rotation
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    norm = np.linalg.norm(quat)
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f'quaternion {quat.tolist()} is not a rotation')
    return pose_to_matrix([t.x, t.y, t.z], quat)


# --- building: numpy -> message ------------------------------------------------------------

_WRITE_ENCODINGS = {  # encoding -> (dtype, channels, bytes per pixel)
    'mono8': (np.uint8, 1, 1), 'mono16': (np.uint16, 1, 2), 'rgb8': (np.uint8, 3, 3),
    'bgr8': (np.uint8, 3, 3), 'rgba8': (np.uint8, 4, 4), 'bgra8': (np.uint8, 4, 4),
}


def time_msg(types, stamp_ns: int):
    """Return a ``builtin_interfaces/msg/Time`` of a stamp in ns."""
    return types['builtin_interfaces/msg/Time'](sec=int(stamp_ns) // 1_000_000_000,
                                                nanosec=int(stamp_ns) % 1_000_000_000)


def header_msg(types, stamp_ns: int, frame_id: str):
    """Return a ``std_msgs/msg/Header``."""
    return types['std_msgs/msg/Header'](stamp=time_msg(types, stamp_ns), frame_id=frame_id)


def vector_msg(types, values):
    """Return a ``geometry_msgs/msg/Vector3`` of three numbers."""
    x, y, z = (float(v) for v in values)
    return types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


def _quaternion_msg(types, rotation: np.ndarray):
    q = matrix_to_quaternion(rotation)
    return types['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3])


def pose_msg(types, transform: np.ndarray):
    """Return a ``geometry_msgs/msg/Pose`` of a 4x4 rigid transform (``w >= 0``)."""
    matrix = np.asarray(transform, dtype=np.float64)
    return types['geometry_msgs/msg/Pose'](
        position=types['geometry_msgs/msg/Point'](x=matrix[0, 3], y=matrix[1, 3],
                                                  z=matrix[2, 3]),
        orientation=_quaternion_msg(types, matrix[:3, :3]))


def transform_msg(types, transform: np.ndarray):
    """Return a ``geometry_msgs/msg/Transform`` of a 4x4 rigid transform (``w >= 0``)."""
    matrix = np.asarray(transform, dtype=np.float64)
    return types['geometry_msgs/msg/Transform'](translation=vector_msg(types, matrix[:3, 3]),
                                                rotation=_quaternion_msg(types, matrix[:3, :3]))


def camera_info_msg(types, header, info: CameraInfoData):
    """Return a ``sensor_msgs/msg/CameraInfo`` of a calibration (no binning, empty ROI)."""
    roi = types['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                    width=0, do_rectify=False)
    return types['sensor_msgs/msg/CameraInfo'](
        header=header, height=int(info.height), width=int(info.width),
        distortion_model=info.distortion_model,
        d=np.asarray(info.d, dtype=np.float64).reshape(-1),
        k=np.asarray(info.k, dtype=np.float64).reshape(9),
        r=np.asarray(info.r, dtype=np.float64).reshape(9),
        p=np.asarray(info.p, dtype=np.float64).reshape(12), binning_x=0, binning_y=0,
        roi=roi)


def image_msg(types, header, encoding: str, height: int, width: int, step: int, data):
    """Return a little-endian raw ``sensor_msgs/msg/Image`` (``data``: uint8 bytes)."""
    return types[IMAGE_MSGTYPE](header=header, height=height, width=width, encoding=encoding,
                                is_bigendian=0, step=step, data=data)


def image_fields(frame: CameraFrame) -> Tuple[str, int, int, int, np.ndarray]:
    """Return ``(encoding, height, width, step, data)`` for an Image message of a frame.

    ``data`` is the uint8 view of the pixels (mono16 little endian), ``step = width * bpp``;
    an empty ``frame.encoding`` is inferred from the array (mono8, mono16, rgb8).
    """
    image = np.asarray(frame.image)
    encoding = frame.encoding
    if not encoding:
        encoding = {(2, 'uint8'): 'mono8', (2, 'uint16'): 'mono16',
                    (3, 'uint8'): 'rgb8'}.get((image.ndim, image.dtype.name), '')
    if encoding not in _WRITE_ENCODINGS:
        raise ValueError(f'frame {frame.index}: cannot write encoding {encoding!r} '
                         f'({image.dtype} {image.shape}); write one of {list(_WRITE_ENCODINGS)}')
    dtype, channels, bpp = _WRITE_ENCODINGS[encoding]
    if channels == 1:
        shape_ok = image.ndim == 2
    else:
        shape_ok = image.ndim == 3 and image.shape[2] == channels
    if image.dtype != dtype or not shape_ok or image.size == 0:
        raise ValueError(f'frame {frame.index}: a {encoding} image must be a non-empty '
                         f'{np.dtype(dtype).name} array with {channels} channel(s), got '
                         f'{image.dtype} {image.shape}')
    height, width = image.shape[:2]
    data = np.ascontiguousarray(image.astype('<u2') if dtype == np.uint16 else image)
    return encoding, height, width, width * bpp, data.reshape(-1).view(np.uint8)


def ground_truth_msg(types, pose, gt_msgtype: str):
    """Return a PoseStamped or (zero twist and covariances) Odometry of a :class:`PoseSample`.

    Raises:
        ValueError: the pose is not a finite 4x4 rigid transform (naming its stamp).
    """
    matrix = np.asarray(pose.parent_T_child, dtype=np.float64)
    rot = matrix[:3, :3] if matrix.shape == (4, 4) else None
    if rot is None or not np.all(np.isfinite(matrix)) or \
            not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise ValueError(f'pose at {pose.stamp_ns} ns is not a finite 4x4 rigid transform')
    geometry = pose_msg(types, matrix)
    header = header_msg(types, int(pose.stamp_ns), pose.frame_id)
    if gt_msgtype == POSE_STAMPED_MSGTYPE:
        return types[POSE_STAMPED_MSGTYPE](header=header, pose=geometry)
    zero = vector_msg(types, (0.0, 0.0, 0.0))
    twist = types['geometry_msgs/msg/Twist'](linear=zero, angular=vector_msg(types, (0, 0, 0)))
    return types[ODOMETRY_MSGTYPE](
        header=header, child_frame_id=pose.child_frame_id,
        pose=types['geometry_msgs/msg/PoseWithCovariance'](pose=geometry,
                                                           covariance=np.zeros(36)),
        twist=types['geometry_msgs/msg/TwistWithCovariance'](twist=twist,
                                                             covariance=np.zeros(36)))
