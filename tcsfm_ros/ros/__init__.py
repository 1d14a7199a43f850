"""ROS 2 node, message conversions and parameters: the only code that imports rclpy."""

from tcsfm_ros.core.threads import prefer_passive_waiting as _prefer_passive_waiting

# Before rclpy or torch load OpenMP, which reads its waiting policy once: the node's pools
# sleep instead of spinning against other processes (an OMP_WAIT_POLICY set by the user wins).
_prefer_passive_waiting()
