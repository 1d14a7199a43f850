"""Message <-> numpy conversions shared by the bag reader, the bag writers and the node.

Reading works on any object with the fields of the message (rosbags messages, rclpy messages,
a plain namespace), ROS 2 or ROS 1 field names.

Building is in two steps. The *content* functions compute what goes into each field of the
messages the node publishes and the bags hold (a pose's position and quaternion, the
covariance layout, REP-118 depth as a 32FC1 image, a CameraInfo's K, R, P and D, a stamp's
seconds and nanoseconds) as plain values, once; the two message families only wrap them into
their classes: the rosbags typestore messages here (``types``, the ``types`` mapping of a
typestore: message type name -> class; used by :mod:`.writer`), the rclpy messages in
:mod:`tcsfm_ros.ros.conversions`. A published message and the one replay writes to its bag
therefore hold the same numbers.

Quaternions are ``x y z w`` and go through :mod:`tcsfm_ros.core.geometry.rotations`.
"""

from typing import NamedTuple, Sequence, Tuple, Union

import numpy as np

from tcsfm_ros.camera.images import IMAGE_MSGTYPE
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.rotations import matrix_to_quaternion, pose_to_matrix
from tcsfm_ros.data.bags.records import (CAMERA_INFO_MSGTYPE, CameraFrame, CameraInfoData,
                                         DEPTH_ENCODING, ODOMETRY_MSGTYPE,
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


# --- content: numpy -> the values of a message's fields (both families) ---------------------

_WRITE_ENCODINGS = {  # encoding -> (dtype, channels, bytes per pixel)
    'mono8': (np.uint8, 1, 1), 'mono16': (np.uint16, 1, 2), 'rgb8': (np.uint8, 3, 3),
    'bgr8': (np.uint8, 3, 3), 'rgba8': (np.uint8, 4, 4), 'bgra8': (np.uint8, 4, 4),
}


class PoseContent(NamedTuple):
    """A ``geometry_msgs`` Pose's (or Transform's) numbers: position (m), quaternion."""

    position: Tuple[float, float, float]
    orientation: Tuple[float, float, float, float]   # x y z w, w >= 0


class OdometryContent(NamedTuple):
    """A ``nav_msgs/Odometry``'s numbers (REP-105: the child frame's pose in the header's).

    ``covariance``: ``[36]`` float64, row-major 6x6 over ``(x, y, z, rot x, rot y, rot z)``
    (m^2, rad^2), the pose's and the twist's; ``linear`` (m/s) and ``angular`` (rad/s): the
    child's twist in the child frame.
    """

    pose: PoseContent
    covariance: np.ndarray
    linear: Tuple[float, float, float]
    angular: Tuple[float, float, float]


class ImageContent(NamedTuple):
    """A raw little-endian ``sensor_msgs/Image``'s fields; ``data``: the bytes, uint8 ``[N]``."""

    encoding: str
    height: int
    width: int
    step: int
    data: np.ndarray


class CameraInfoContent(NamedTuple):
    """A ``sensor_msgs/CameraInfo``'s calibration fields (float64 arrays, row-major)."""

    height: int
    width: int
    distortion_model: str
    d: np.ndarray      # [N]
    k: np.ndarray      # [9]
    r: np.ndarray      # [9]
    p: np.ndarray      # [12]


def stamp_content(stamp_ns: int) -> Tuple[int, int]:
    """Return ``(sec, nanosec)`` of a stamp in ns (``builtin_interfaces/Time``)."""
    return int(stamp_ns) // 1_000_000_000, int(stamp_ns) % 1_000_000_000


def vector_content(values: Sequence[float]) -> Tuple[float, float, float]:
    """Return three numbers as the floats of a ``geometry_msgs/Vector3``."""
    x, y, z = (float(v) for v in values)
    return x, y, z


def pose_content(transform: np.ndarray) -> PoseContent:
    """Return the Pose of a ``[4,4]`` rigid transform: its translation and quaternion."""
    matrix = np.asarray(transform, dtype=np.float64)
    x, y, z = matrix[:3, 3].tolist()
    qx, qy, qz, qw = matrix_to_quaternion(matrix[:3, :3]).tolist()
    return PoseContent((x, y, z), (qx, qy, qz, qw))


def odometry_content(parent_T_child: np.ndarray, covariance: Sequence[float],
                     linear: Sequence[float] = (0.0, 0.0, 0.0),
                     angular: Sequence[float] = (0.0, 0.0, 0.0)) -> OdometryContent:
    """Return the Odometry of a pose ``[4,4]`` (m), its covariance ``[36]`` and the twist."""
    return OdometryContent(pose_content(parent_T_child),
                           np.asarray(covariance, dtype=np.float64).reshape(36),
                           vector_content(linear), vector_content(angular))


def depth_image_content(depth: np.ndarray) -> ImageContent:
    """Return the 32FC1 Image of REP-118 depth ``[H,W]`` (m; NaN: no measurement, +Inf: far)."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f'a depth image is [H,W], got shape {depth.shape}')
    data = np.ascontiguousarray(depth.astype('<f4', copy=False)).reshape(-1).view(np.uint8)
    return ImageContent(DEPTH_ENCODING, depth.shape[0], depth.shape[1], 4 * depth.shape[1],
                        data)


def image_content(frame: CameraFrame) -> ImageContent:
    """Return the Image of a frame's pixels (mono16 little endian, ``step = width * bpp``).

    An empty ``frame.encoding`` is inferred from the array (mono8, mono16, rgb8).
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
    return ImageContent(encoding, height, width, width * bpp, data.reshape(-1).view(np.uint8))


def camera_info_content(camera: Union[Intrinsics, CameraInfoData]) -> CameraInfoContent:
    """Return the CameraInfo of a calibration, or of plain intrinsics.

    Plain intrinsics describe an undistorted image: plumb_bob, D = 0, R = I, P = [K | 0].
    """
    info = camera if isinstance(camera, CameraInfoData) else \
        CameraInfoData.from_intrinsics(camera)
    return CameraInfoContent(int(info.height), int(info.width), info.distortion_model,
                             np.asarray(info.d, dtype=np.float64).reshape(-1),
                             np.asarray(info.k, dtype=np.float64).reshape(9),
                             np.asarray(info.r, dtype=np.float64).reshape(9),
                             np.asarray(info.p, dtype=np.float64).reshape(12))


# --- building: content -> rosbags typestore messages ---------------------------------------


def time_msg(types, stamp_ns: int):
    """Return a ``builtin_interfaces/msg/Time`` of a stamp in ns."""
    sec, nanosec = stamp_content(stamp_ns)
    return types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)


def header_msg(types, stamp_ns: int, frame_id: str):
    """Return a ``std_msgs/msg/Header``."""
    return types['std_msgs/msg/Header'](stamp=time_msg(types, stamp_ns), frame_id=frame_id)


def vector_msg(types, values):
    """Return a ``geometry_msgs/msg/Vector3`` of three numbers."""
    x, y, z = vector_content(values)
    return types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


def _quaternion_msg(types, orientation):
    x, y, z, w = orientation
    return types['geometry_msgs/msg/Quaternion'](x=x, y=y, z=z, w=w)


def _pose_msg(types, content: PoseContent):
    (x, y, z), orientation = content
    position = types['geometry_msgs/msg/Point'](x=x, y=y, z=z)
    return types['geometry_msgs/msg/Pose'](position=position,
                                           orientation=_quaternion_msg(types, orientation))


def pose_msg(types, transform: np.ndarray):
    """Return a ``geometry_msgs/msg/Pose`` of a 4x4 rigid transform (``w >= 0``)."""
    return _pose_msg(types, pose_content(transform))


def transform_msg(types, transform: np.ndarray):
    """Return a ``geometry_msgs/msg/Transform`` of a 4x4 rigid transform (``w >= 0``)."""
    position, orientation = pose_content(transform)
    return types['geometry_msgs/msg/Transform'](translation=vector_msg(types, position),
                                                rotation=_quaternion_msg(types, orientation))


def odometry_msg(types, header, child_frame_id: str, content: OdometryContent):
    """Return a ``nav_msgs/msg/Odometry`` of :func:`odometry_content`."""
    twist = types['geometry_msgs/msg/Twist'](linear=vector_msg(types, content.linear),
                                             angular=vector_msg(types, content.angular))
    return types[ODOMETRY_MSGTYPE](
        header=header, child_frame_id=child_frame_id,
        pose=types['geometry_msgs/msg/PoseWithCovariance'](pose=_pose_msg(types, content.pose),
                                                           covariance=content.covariance),
        twist=types['geometry_msgs/msg/TwistWithCovariance'](twist=twist,
                                                             covariance=content.covariance))


def camera_info_msg(types, header, camera: Union[Intrinsics, CameraInfoData]):
    """Return a ``sensor_msgs/msg/CameraInfo`` of :func:`camera_info_content` (empty ROI)."""
    roi = types['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                    width=0, do_rectify=False)
    return types[CAMERA_INFO_MSGTYPE](header=header, **camera_info_content(camera)._asdict(),
                                      binning_x=0, binning_y=0, roi=roi)


def image_msg(types, header, content: ImageContent):
    """Return a little-endian raw ``sensor_msgs/msg/Image`` of an :class:`ImageContent`."""
    return types[IMAGE_MSGTYPE](header=header, is_bigendian=0, **content._asdict())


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
    header = header_msg(types, int(pose.stamp_ns), pose.frame_id)
    if gt_msgtype == POSE_STAMPED_MSGTYPE:
        return types[POSE_STAMPED_MSGTYPE](header=header, pose=pose_msg(types, matrix))
    # The ground truth has no twist and no covariance: zeros, not known.
    return odometry_msg(types, header, pose.child_frame_id, odometry_content(matrix,
                                                                             np.zeros(36)))
