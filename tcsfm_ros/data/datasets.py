"""Dataset loaders behind one interface; import them from here.

Every loader is a :class:`~tcsfm_ros.data.frames.FrameSource` (a ``torch`` ``Dataset`` of
:class:`~tcsfm_ros.data.frames.DatasetFrame` s at native resolution) for one sequence;
:class:`~tcsfm_ros.data.windows.WindowDataset` turns any of them into resized network samples
(``[T,3,H,W]`` windows with rescaled intrinsics, stamps, poses and depth).

=========================  ==========================================================
``KittiOdometrySequence``  KITTI odometry ``sequences/NN`` (cameras 0-3, P, poses, times)
``KittiRawDrive``          KITTI raw drive; depth-benchmark PNGs or projected Velodyne scans
``load_eigen_split``       KITTI raw split lists (``DATE/DRIVE FRAME SIDE`` or image paths)
``RobotCarSequence``       Oxford RobotCar folder (Bayer, SDK undistortion, bonnet, INS/VO)
``ScanNetScene``           exported ScanNet scene (colour, depth, pose, intrinsics)
``ImageFolder``            images + intrinsics file (+ timestamps, KITTI-format poses)
``BagSequence``            a camera topic of a ROS 1/2 bag (+ ground-truth pose topic)
=========================  ==========================================================
"""

from tcsfm_ros.data.bag_sequence import BagSequence
from tcsfm_ros.data.folder import ImageFolder, load_intrinsics_file
from tcsfm_ros.data.frames import DatasetFrame, FrameSource
from tcsfm_ros.data.kitti import (kitti_raw_split_dataset, KittiOdometrySequence,
                                  KittiRawCalibration, KittiRawDrive, load_eigen_split,
                                  project_velodyne, read_kitti_poses, read_velodyne, SplitEntry)
from tcsfm_ros.data.robotcar import CameraModel, RobotCarSequence
from tcsfm_ros.data.scannet import ScanNetScene
from tcsfm_ros.data.windows import resize_depth, WindowDataset

__all__ = [
    'BagSequence', 'CameraModel', 'DatasetFrame', 'FrameSource', 'ImageFolder',
    'kitti_raw_split_dataset',
    'KittiOdometrySequence', 'KittiRawCalibration', 'KittiRawDrive', 'load_eigen_split',
    'load_intrinsics_file', 'project_velodyne', 'read_kitti_poses', 'read_velodyne',
    'resize_depth', 'RobotCarSequence', 'ScanNetScene', 'SplitEntry', 'WindowDataset',
]
