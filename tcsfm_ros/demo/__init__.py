"""``tcsfm demo``: a synthetic drive through ``vo_node`` over real ROS 2, evaluated.

The README's main job, as a robot would run it:

1. render a drive through the procedural synthetic world (:mod:`tcsfm_ros.data.synthetic`) at
   the model's input size into a rosbag2 (``input_bag/``: rgb8 Image + CameraInfo, the exact
   ``world_T_camera`` on ``/ground_truth/pose``, ``/clock``);
2. start ``vo_node`` as its own process (``python -m tcsfm_ros.ros.vo_node_main``) with the model,
   ``queue.mode:=all`` (every frame processed) and the bag's camera topics remapped onto
   ``image``/``camera_info``; its log goes to ``vo_node.log``;
3. play the bag into it over DDS (:func:`tcsfm_ros.ros.play.play`: reliable keep-all,
   ``/clock``, at ``rate`` times real time) while recording what it publishes on its default
   topics (:data:`tcsfm_ros.replay.TOPICS`: ``/odom``, ``/path``, ``/depth/image``,
   ``/depth/camera_info``) as received, plus its ``/diagnostics`` counters;
4. write the report :func:`tcsfm_ros.replay.write_results` writes for ``tcsfm replay``:
   trajectories, ``frames.csv``, ``trajectory.png``, ``metrics.json``, ``report.md``, depth
   previews and ``depth.mp4``, with the metrics computed against the sequence's exact poses;
   the output bag ``bag/`` (MCAP with message schemas) holds the input topics and the node's
   messages as received, plus ``/tf`` (``odom`` -> ``base_link``) built from each ``/odom``.

rclpy is imported only by :func:`run_demo` (through :mod:`tcsfm_ros.ros.record`). Run it in a
loopback-only network namespace when testing (``make demo`` does): DDS discovers on every
interface.

The package: :mod:`~tcsfm_ros.demo.drive` (render, the node's process, play and record),
:mod:`~tcsfm_ros.demo.outputs` (the bag, records, metrics and report) and
:mod:`~tcsfm_ros.demo.run` (:func:`run_demo`, the whole job); ``tcsfm demo``
(:mod:`tcsfm_ros.cli.demo`) is its command line.
"""

from tcsfm_ros.demo.drive import (base_T_camera, CAMERA_SIZE, DEFAULT_FRAMES,
                                  DEFAULT_MOVING_OBJECTS, DEFAULT_SEED, DEMO_FILES, DemoError,
                                  node_command, RECORDED)
from tcsfm_ros.demo.run import DemoResult, run_demo

__all__ = ['base_T_camera', 'CAMERA_SIZE', 'DEFAULT_FRAMES', 'DEFAULT_MOVING_OBJECTS',
           'DEFAULT_SEED', 'DEMO_FILES', 'DemoError', 'DemoResult', 'node_command', 'RECORDED',
           'run_demo']
