"""The ``vo_node`` process (``ros2 run tcsfm_ros vo_node``, ``-m tcsfm_ros.ros.vo_node_main``).

Its own module, light on purpose: OpenMP (PyTorch's CPU pool) reads its waiting policy once,
when torch loads, and :mod:`tcsfm_ros.ros.vo_node` loads torch as it is imported. So
:func:`main` asks for passive waiting first
(:func:`~tcsfm_ros.core.threads.prefer_passive_waiting`: the node's pools sleep instead of
spinning against the robot's other processes; an ``OMP_WAIT_POLICY`` the user set wins) and
imports the node after. Nothing happens at import.
"""

import sys

from tcsfm_ros.core.threads import prefer_passive_waiting


def main(args=None):
    """Run ``vo_node`` until SIGINT/SIGTERM, with OpenMP's waiting policy set before torch loads.

    ``args``: the process arguments (``--ros-args ...``) as rclpy takes them; None: ``sys.argv``.
    Returns the node's exit status (:func:`tcsfm_ros.ros.vo_node.main`).
    """
    prefer_passive_waiting()
    from tcsfm_ros.ros.vo_node import main as run_node
    return run_node(args)


if __name__ == '__main__':
    sys.exit(main())
