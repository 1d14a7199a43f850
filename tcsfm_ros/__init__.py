"""Tightly-coupled self-supervised structure from motion as a ROS 2 visual-odometry package."""

__version__ = '0.1.0'
