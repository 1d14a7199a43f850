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

Built on them (torch, the tracker; still no ROS):

* :mod:`~tcsfm_ros.evaluation.runner`: the engine's public names, from
  :mod:`~tcsfm_ros.evaluation.tracking` (the tracker over a whole sequence),
  :mod:`~tcsfm_ros.evaluation.odometry` (devkit errors and ATE, raw and scale-aligned) and
  :mod:`~tcsfm_ros.evaluation.depth_maps` (depth maps against ground truth, the floor).
* :mod:`~tcsfm_ros.evaluation.protocol`: ``tcsfm eval`` (modes, datasets, tables).
* :mod:`~tcsfm_ros.bench`: ``tcsfm bench`` (speed, node overhead, accuracy; its ROS
  part is :mod:`tcsfm_ros.ros.bench_node`).
* :mod:`~tcsfm_ros.experiments`: the paper's experiments, one module each.
* :mod:`~tcsfm_ros.evaluation.baselines`, :mod:`~tcsfm_ros.evaluation.heldout`: the baselines
  and the held-out synthetic set.
"""

__all__ = ['ate_rpe', 'depth', 'kitti_odometry', 'scannet', 'trajectory']
