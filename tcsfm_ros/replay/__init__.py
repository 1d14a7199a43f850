"""``tcsfm replay``: run a bag through the node's pipeline without DDS and evaluate it.

Per image message, exactly what ``vo_node`` does with it (so both give the same trajectory on
the same bag): :class:`tcsfm_ros.pipeline.FramePipeline` (the camera model from the latest
CameraInfo at or before the frame's stamp, cached while it does not change, an unusable one
keeping the previous; ``mono16`` keeps its high byte; undistortion; the tracking session with
its restarts, re-anchoring and non-finite guard). No frame is skipped silently: a frame
without a pose is a *gap* with its reason (undecodable or corrupt message, no CameraInfo,
rejected input, non-finite output, ``input.stride``), and reading goes on with the next message
where the bag allows.

Frames: the odometry frame ``odom`` is the base frame ``base_link`` at the first tracked frame
(REP-105); the camera sits at ``camera.base_T_camera_*`` in the base (default: the REP-103
optical rotation, no offset). Ground truth (:mod:`tcsfm_ros.replay.ground_truth`): a poses
file, a bag topic, or the bag's only pose topic when none is given (named in the report);
metrics are given raw (no alignment: metric scale as the node publishes it), with one
least-squares scale (the KITTI mono protocol) and with a Sim(3) (Umeyama) alignment.

Outputs in the folder ``out`` (:data:`OUTPUT_FILES`): trajectories (KITTI and TUM), a ROS 2
bag with the node's topics stamped as the input, depth previews, a trajectory plot,
``frames.csv``, ``metrics.json`` and ``report.md``.

Modules: :mod:`~tcsfm_ros.replay.settings` (:class:`ReplaySettings`, errors, model and config),
:mod:`~tcsfm_ros.replay.run` (the stages), :mod:`~tcsfm_ros.replay.ground_truth`,
:mod:`~tcsfm_ros.replay.results` (the files), :mod:`~tcsfm_ros.replay.report` (``report.md``),
:mod:`~tcsfm_ros.replay.previews` (depth PNGs, video, plot).
"""

from tcsfm_ros.evaluation.jsonsafe import json_safe
from tcsfm_ros.pipeline import depth_for_message, twist
from tcsfm_ros.replay.ground_truth import (evaluate_against_ground_truth, GroundTruth,
                                           segment_lengths)
from tcsfm_ros.replay.previews import depth_colour, DepthPreviews, plot_trajectories
from tcsfm_ros.replay.results import FrameRecord, ReplayResult, RunInfo, write_results
from tcsfm_ros.replay.run import replay, ReplayWriter
from tcsfm_ros.replay.settings import (BASE_FRAME, find_default_model, ODOM_FRAME,
                                       OUTPUT_FILES, parse_overrides, PATH_MAX_LENGTH,
                                       ReplayError, ReplaySettings, ReplayStopped,
                                       select_device, TOPICS)

__all__ = ['BASE_FRAME', 'depth_colour', 'depth_for_message', 'DepthPreviews',
           'evaluate_against_ground_truth', 'find_default_model', 'FrameRecord', 'GroundTruth',
           'json_safe', 'ODOM_FRAME', 'OUTPUT_FILES', 'parse_overrides',
           'PATH_MAX_LENGTH', 'plot_trajectories', 'replay', 'ReplayError', 'ReplayResult',
           'ReplaySettings', 'ReplayStopped', 'ReplayWriter', 'RunInfo', 'segment_lengths',
           'select_device', 'TOPICS', 'twist', 'write_results']
