"""Read and write camera bags without ROS: ROS 1 ``.bag`` and ROS 2 (sqlite3 and MCAP).

Everything goes through ``rosbags`` (its typestore (de)serialises the messages; the bag's own
message definitions are used, falling back to the ROS 2 Kilted definitions), never rclpy.

Reading (:class:`BagReader`):

* images: ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage``, decoded by
  :mod:`tcsfm_ros.camera.images` into ``HxWx3`` uint8 RGB or ``HxW`` uint8/uint16 mono;
* ``sensor_msgs/CameraInfo``: each frame gets the latest CameraInfo whose stamp is at or before
  its own (K, or P when K is zero; distortion model and D are kept in ``camera_info``);
* ground truth: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
  ``TransformStamped``, ``nav_msgs/Odometry``, or a parent -> child chain through
  ``tf2_msgs/TFMessage`` topics (``/tf`` plus ``/tf_static``).

Stamps are the messages' ``header.stamp`` (the bag's receive time only where the header stamp
is zero). Decoding problems raise :class:`BagError` naming the bag, topic and message index,
after every earlier frame was delivered. An MCAP file cut short (rosbags refuses it: its
summary is gone) is read again record by record with the ``mcap`` stream reader; the complete
leading messages are delivered and then a :class:`BagError` says where the bag is truncated.
A sqlite3 file with a damaged page (rosbags refuses it: it counts every message on opening) is
read row by row the same way, up to the damaged page. A corrupt MCAP chunk (bad framing or
compression, a checksum mismatch where the writer stored one) ends reading the same way after
the chunks before it; rosbags writes no chunk checksums, so overwritten pixel bytes inside an
intact chunk are not detectable and are decoded as they are.

Writing (:func:`write_bag`): a rosbag2 folder (MCAP by default, sqlite3 optional, metadata
version 8, message definitions embedded) with ``sensor_msgs/msg/Image``,
``sensor_msgs/msg/CameraInfo``, the ground truth as ``geometry_msgs/msg/PoseStamped`` (default;
``nav_msgs/msg/Odometry`` on request) and ``/clock`` (``rosgraph_msgs/msg/Clock``), every
message stamped (header and bag time) with its frame's or pose's stamp. :class:`BagWriter`
writes any message message by message (builders for Odometry, Path, 32FC1 Image, CameraInfo
and TF; ``/clock`` as the stamps advance).

:meth:`BagReader.frames_with_errors` is :meth:`BagReader.frames` that yields a
:class:`FrameError` for a message it cannot deserialise or decode and goes on with the next.

Modules: :mod:`.records` (the dataclasses, message type names, :class:`BagError`),
:mod:`.storage` (opening any storage format; :mod:`.mcap_recovery` and
:mod:`.sqlite_recovery` read damaged MCAP / sqlite3 files, sharing :mod:`.recovery`;
:mod:`.typestores` the message
definitions), :mod:`.reader` (:class:`BagReader`), :mod:`.tf_chain` (TF chain resolution),
:mod:`.messages` (message <-> numpy conversions, including :func:`pose_msg_to_matrix`, the one
pose message -> matrix conversion, and the content of every message built, which the node's
rclpy messages share) and :mod:`.writer` (:func:`write_bag`, :class:`BagWriter`).
Every public name is importable from ``tcsfm_ros.data.bags``.
"""

from tcsfm_ros.camera.images import decode_image, to_rgb
from tcsfm_ros.data.bags.messages import pose_msg_to_matrix
from tcsfm_ros.data.bags.reader import BagReader
from tcsfm_ros.data.bags.records import (BagError, CAMERA_INFO_MSGTYPE, CameraFrame,
                                         CameraInfoData, CLOCK_MSGTYPE, DEPTH_ENCODING,
                                         FrameError, IMAGE_MSGTYPES, ODOMETRY_MSGTYPE,
                                         PATH_MSGTYPE, POSE_MSGTYPES, POSE_STAMPED_MSGTYPE,
                                         PoseSample, TF_MSGTYPE, TRANSFORM_STAMPED_MSGTYPE)
from tcsfm_ros.data.bags.writer import BagWriter, write_bag

__all__ = ['BagError', 'BagReader', 'BagWriter', 'CameraFrame', 'CameraInfoData', 'FrameError',
           'PoseSample', 'decode_image', 'pose_msg_to_matrix', 'to_rgb', 'write_bag',
           'CAMERA_INFO_MSGTYPE', 'CLOCK_MSGTYPE', 'DEPTH_ENCODING', 'IMAGE_MSGTYPES',
           'ODOMETRY_MSGTYPE', 'PATH_MSGTYPE', 'POSE_MSGTYPES', 'POSE_STAMPED_MSGTYPE',
           'TF_MSGTYPE', 'TRANSFORM_STAMPED_MSGTYPE']
