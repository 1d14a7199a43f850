"""Datasets, rosbag reading and writing, converters and augmentation (not implemented yet)."""
