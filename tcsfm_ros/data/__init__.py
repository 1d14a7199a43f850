"""Datasets, the synthetic world, rosbag reading and writing, conversion, undistortion."""
