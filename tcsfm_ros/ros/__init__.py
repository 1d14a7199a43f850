"""ROS 2 node, message conversions and parameters: the only code that imports rclpy."""
