"""``vo_node``'s outputs of one tracked frame: ``odom``, TF, ``path``, depth, points.

:class:`FramePublishers` creates the publishers and turns a tracked
:class:`tcsfm_ros.pipeline.Frame` into their messages (built by :mod:`tcsfm_ros.ros.conversions`),
each stamped with the input image's stamp. The Path message is the pipeline's one path
(:attr:`tcsfm_ros.pipeline.FramePipeline.path`), whose entries are already the PoseStamped
messages (:meth:`FramePublishers.path_entry`), so no pose is converted twice.
"""

from typing import Callable, List

from nav_msgs.msg import Odometry, Path
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header

from tcsfm_ros.pipeline import Frame
from tcsfm_ros.ros import conversions

try:  # tf2_ros is not in the PyPI wheels; a full ROS install has it
    from tf2_ros import TransformBroadcaster
except ImportError:  # pragma: no cover - depends on the installation
    TransformBroadcaster = None

#: ``queue.mode: all``'s QoS (nothing dropped), for its inputs and outputs alike.
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


class FramePublishers:
    """The publishers of a tracked frame's messages, on ``node``.

    Args:
        node: the rclpy node that owns them (``odom``, ``depth/image``, ``depth/camera_info``,
            ``path``, ``depth/points`` with ``publish_points``, TF with ``publish_tf`` where
            tf2_ros is importable).
        params: the node's :class:`~tcsfm_ros.ros.params.NodeParameters` (frames, queue mode,
            points).

    Attributes:
        listeners: callables :meth:`publish` calls with each frame it published, after its
            messages went out, on the publishing thread (``vo_node``'s worker): a program that
            embeds the node reads its published records there (``tcsfm bench`` the frames'
            ``track_ms``). Empty at first; a listener must be quick and must not raise.

    """

    def __init__(self, node, params):
        """Create the publishers (reliable and unbounded in ``all`` queue mode)."""
        self.params = params
        qos = QoSProfile(depth=10) if params.queue_mode == 'latest' else RELIABLE_ALL
        self.odom = node.create_publisher(Odometry, 'odom', qos)
        self.depth = node.create_publisher(Image, 'depth/image', qos)
        self.depth_info = node.create_publisher(CameraInfo, 'depth/camera_info', qos)
        self.path = node.create_publisher(Path, 'path', qos)
        self.points = node.create_publisher(PointCloud2, 'depth/points', qos) \
            if params.publish_points else None
        self.tf = TransformBroadcaster(node) \
            if TransformBroadcaster is not None and params.publish_tf else None
        # Filled for every frame: building an Odometry's nested messages costs more than
        # filling them, and a publisher copies what it publishes.
        self._odom_msg = Odometry()
        self.listeners: List[Callable[[Frame], None]] = []

    def path_entry(self, stamp_ns: int, odom_T_base):
        """Return the PoseStamped (in ``odom_frame``) the pipeline's path keeps of a pose."""
        header = Header(stamp=conversions.time_message(stamp_ns), frame_id=self.params.odom_frame)
        return conversions.pose_stamped(header, odom_T_base)

    def publish(self, frame: Frame, frame_id: str, path) -> None:
        """Publish a tracked ``frame`` and ``path`` (the pipeline's PoseStamped, oldest first).

        The depth and its camera info go out in ``frame_id``, the image's own.
        """
        params, stamp = self.params, conversions.time_message(frame.stamp_ns)
        odom_header = Header(stamp=stamp, frame_id=params.odom_frame)
        pose = frame.odom_T_base
        self.odom.publish(conversions.odometry_message(
            odom_header, params.base_frame, pose, frame.covariance, frame.linear,
            frame.angular, into=self._odom_msg))
        if self.tf is not None:
            self.tf.sendTransform(conversions.transform_stamped(
                odom_header, params.base_frame, pose))
        self.path.publish(Path(header=odom_header, poses=list(path)))
        depth_header = Header(stamp=stamp, frame_id=frame_id)
        self.depth.publish(conversions.depth_message(depth_header, frame.depth))
        self.depth_info.publish(conversions.camera_info_message(
            depth_header, frame.depth_intrinsics))
        if self.points is not None:
            self.points.publish(conversions.point_cloud_message(
                depth_header, frame.depth, frame.depth_intrinsics, params.points_decimation))
        for listener in self.listeners:
            listener(frame)
