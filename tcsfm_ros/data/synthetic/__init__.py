"""The procedural synthetic driving world: towns, drives through them, KITTI-layout output.

Public API:

* :class:`SyntheticConfig`, :class:`TownConfig`: what to render and the town's layout ranges.
* :class:`SyntheticSequence`: a deterministic drive through the town of a seed; frames
  (:class:`SyntheticFrame`) are rendered on demand or streamed.
* :func:`write_kitti_odometry`: write a sequence in KITTI odometry layout plus depth PNGs.
* :func:`write_depth_png`, :func:`read_depth_png`, :func:`read_poses`, :func:`read_calib`:
  the KITTI files.
* :func:`tcsfm_ros.data.synthetic.bag.write_synthetic_bag`: stream a sequence into a rosbag2
  (imported on use: it needs :mod:`tcsfm_ros.data.bags`).
"""

from tcsfm_ros.data.synthetic.kitti import (read_calib, read_depth_png, read_poses,
                                            write_depth_png, write_kitti_odometry)
from tcsfm_ros.data.synthetic.sequence import (KITTI_00, relative_pose, SyntheticConfig,
                                               SyntheticFrame, SyntheticSequence)
from tcsfm_ros.data.synthetic.town import TownConfig

__all__ = ['KITTI_00', 'read_calib', 'read_depth_png', 'read_poses', 'relative_pose',
           'SyntheticConfig', 'SyntheticFrame', 'SyntheticSequence', 'TownConfig',
           'write_depth_png', 'write_kitti_odometry']
