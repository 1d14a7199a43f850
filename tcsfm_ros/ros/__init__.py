"""ROS 2 node, message conversions and parameters; the only rclpy code (not implemented yet)."""
