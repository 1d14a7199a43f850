"""Benchmark metrics: KITTI odometry, ATE/RPE, Eigen-split depth and ScanNet two-view pose.

Pure numpy, no ROS:

* :mod:`~tcsfm_ros.evaluation.trajectory`: KITTI / TUM trajectory files, rotations, Umeyama
  SE(3) / Sim(3) and scale-only alignment.
* :mod:`~tcsfm_ros.evaluation.kitti_odometry`: the official devkit segment errors
  (t_err %, r_err deg/100 m) and kitti-odom-eval's ATE / mean RPE with its ``none``,
  ``scale``, ``scale_7dof``, ``7dof`` and ``6dof`` alignments.
* :mod:`~tcsfm_ros.evaluation.ate_rpe`: evo-style APE / RPE with rmse, mean, median, std, min,
  max and sse.
* :mod:`~tcsfm_ros.evaluation.depth`: Eigen metrics, Garg crop, 80 m cap, per-image median
  scaling, flip post-processing.
* :mod:`~tcsfm_ros.evaluation.scannet`: two-view depth (plus scale-invariant log error) and
  rotation / translation-angle / scale-fitted translation errors.
"""

__all__ = ['ate_rpe', 'depth', 'kitti_odometry', 'scannet', 'trajectory']
