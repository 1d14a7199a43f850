"""The records a bag reads into and writes from, the message type names, and the errors.

Plain dataclasses (numpy arrays, no rosbags types): :class:`CameraInfoData`,
:class:`CameraFrame`, :class:`PoseSample` and :class:`FrameError`; :class:`BagError`.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from tcsfm_ros.camera.images import COMPRESSED_MSGTYPE, IMAGE_MSGTYPE
from tcsfm_ros.core.geometry.camera import Intrinsics

CAMERA_INFO_MSGTYPE = 'sensor_msgs/msg/CameraInfo'
TF_MSGTYPE = 'tf2_msgs/msg/TFMessage'
CLOCK_MSGTYPE = 'rosgraph_msgs/msg/Clock'
POSE_STAMPED_MSGTYPE = 'geometry_msgs/msg/PoseStamped'
ODOMETRY_MSGTYPE = 'nav_msgs/msg/Odometry'
TRANSFORM_STAMPED_MSGTYPE = 'geometry_msgs/msg/TransformStamped'
PATH_MSGTYPE = 'nav_msgs/msg/Path'
IMAGE_MSGTYPES = (IMAGE_MSGTYPE, COMPRESSED_MSGTYPE)
POSE_MSGTYPES = (POSE_STAMPED_MSGTYPE, 'geometry_msgs/msg/PoseWithCovarianceStamped',
                 TRANSFORM_STAMPED_MSGTYPE, ODOMETRY_MSGTYPE)
DEPTH_ENCODING = '32FC1'


class BagError(RuntimeError):
    """A bag that cannot be opened or a message that cannot be decoded.

    The message names the bag path and, where known, the topic and message index (counted
    from 0 per topic); the same are attributes. ``partial`` holds what was read before the
    error where a list is returned instead of yielded (:meth:`BagReader.poses`).
    """

    def __init__(self, path, reason: str, topic: Optional[str] = None,
                 index: Optional[int] = None, partial=None):
        where = str(path)
        if topic is not None:
            where += f': topic {topic!r}'
        if index is not None:
            where += f', message index {index}'
        super().__init__(f'{where}: {reason}')
        self.path = path
        self.topic = topic
        self.index = index
        self.reason = reason
        self.partial = partial


@dataclass
class CameraInfoData:
    """The calibration of a ``sensor_msgs/CameraInfo`` (row-major arrays as numpy)."""

    k: np.ndarray                      # 3x3 camera matrix
    p: np.ndarray                      # 3x4 projection matrix
    d: np.ndarray                      # distortion coefficients (any length)
    distortion_model: str
    width: int
    height: int
    r: np.ndarray = field(default_factory=lambda: np.eye(3))   # 3x3 rectification
    frame_id: str = ''
    stamp_ns: int = 0

    def intrinsics(self, width: Optional[int] = None,
                   height: Optional[int] = None) -> Optional[Intrinsics]:
        """Build pinhole Intrinsics from K, or from P when K is zero; None if neither is usable.

        ``width``/``height`` stand in for a CameraInfo that leaves its size at zero.
        """
        w = self.width or width
        h = self.height or height
        if not w or not h:
            return None
        try:
            return Intrinsics.from_camera_info(self.k.reshape(-1), self.p.reshape(-1), w, h)
        except ValueError:
            return None

    @classmethod
    def from_intrinsics(cls, intrinsics: Intrinsics, frame_id: str = '',
                        stamp_ns: int = 0) -> 'CameraInfoData':
        """Describe an undistorted pinhole camera (plumb_bob, D = 0, R = I, P = [K | 0])."""
        k = np.array([[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy],
                      [0.0, 0.0, 1.0]])
        return cls(k=k, p=np.hstack([k, np.zeros((3, 1))]), d=np.zeros(5),
                   distortion_model='plumb_bob', width=intrinsics.width,
                   height=intrinsics.height, frame_id=frame_id, stamp_ns=stamp_ns)


@dataclass
class CameraFrame:
    """One decoded image.

    ``image`` is ``HxWx3`` uint8 RGB (``encoding == 'rgb8'``) or ``HxW`` uint8 / uint16
    (``'mono8'`` / ``'mono16'``); ``source_encoding`` is what the message carried (``'bgr8'``,
    ``'bayer_rggb8'``, ``'jpeg'`` ...). ``index`` counts the image topic's messages from 0.
    ``intrinsics`` come from the latest CameraInfo at or before ``stamp_ns`` (None if there
    is none yet, or it has neither a usable K nor P).
    """

    index: int
    stamp_ns: int
    image: np.ndarray
    encoding: str
    frame_id: str
    intrinsics: Optional[Intrinsics]
    camera_info: Optional[CameraInfoData] = None
    source_encoding: str = ''


@dataclass
class PoseSample:
    """A pose ``parent_T_child`` (4x4 float64, maps child-frame points into the parent)."""

    stamp_ns: int
    parent_T_child: np.ndarray
    frame_id: str
    child_frame_id: str


@dataclass
class FrameError:
    """An image message that did not give a frame (see :meth:`BagReader.frames_with_errors`).

    ``stamp_ns`` is the header stamp where the message could be deserialised, else the bag's
    receive time; ``fatal`` says that nothing after it can be read (storage error, truncation).
    """

    index: int
    stamp_ns: int
    topic: str
    reason: str
    fatal: bool = False
