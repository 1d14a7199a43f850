"""Play a bag into an in-process ``vo_node`` over DDS and collect its odometry (ROS tests).

A plain module shared by the equivalence tests (pytest's conftest is not importable), with the
synthetic bag and tiny checkpoint they play.
"""

import time
import uuid

from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from tcsfm_ros.ros.play import play
from tcsfm_ros.ros.spinning import Spinner
from tcsfm_ros.ros.vo_node import VoNode

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def synthetic_bag_and_checkpoint(folder, frames: int, width: int, height: int, model,
                                 what: str):
    """Write a synthetic drive bag (seed 3) and a checkpoint of ``model`` (weights of seed 0).

    Returns ``(bag folder, checkpoint path)`` under ``folder``; ``what`` goes into the
    checkpoint's metadata.
    """
    import torch

    from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
    from tcsfm_ros.core.config import Config
    from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence
    from tcsfm_ros.data.synthetic.bag import write_synthetic_bag
    bag = folder / 'synthetic'
    write_synthetic_bag(SyntheticSequence(3, SyntheticConfig(frames=frames, width=width,
                                                             height=height)), bag)
    torch.manual_seed(0)
    checkpoint = folder / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=model), *build_networks(model),
                    metadata={'what': what})
    return bag, checkpoint


def odometry_pose(msg) -> np.ndarray:
    """Return the ``[4,4]`` pose of an Odometry message."""
    from tcsfm_ros.core.geometry.rotations import quaternion_to_matrix
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    pose = np.eye(4)
    pose[:3, :3] = quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    pose[:3, 3] = [p.x, p.y, p.z]
    return pose


def play_into_node(bag, parameters: dict, image_topic: str, info_topic: str, frames: int,
                   expected: int, rate: float = 4.0, timeout_s: float = 120.0,
                   read_back=()):
    """Play ``bag``'s image and CameraInfo topics into a vo_node (queue ``all``, CPU).

    Args:
        bag: the bag to play.
        parameters: the node's parameter overrides (``{'model_path': ...}``).
        image_topic, info_topic: the bag's topics (remapped onto the node's).
        frames: image messages the bag holds (checked against what was played).
        expected: Odometry messages to wait for (up to ``timeout_s`` s after playing) before
            the node is stopped (and publishes the frame a centred window holds back).
        rate: playback speed factor.
        read_back: parameter names whose values the node had after start-up.

    Returns:
        ``(odometry messages, {name: value} of read_back)``.

    """
    context = rclpy.Context()
    rclpy.init(context=context)
    namespace = '/live' + uuid.uuid4().hex[:8]
    overrides = dict({'queue.mode': 'all', 'device': 'cpu'}, **parameters)
    node = VoNode(context=context, namespace=namespace,
                  cli_args=['--ros-args', '-r', f'image:={image_topic}',
                            '-r', f'camera_info:={info_topic}'],
                  parameter_overrides=[Parameter(n, value=v) for n, v in overrides.items()])
    values = {name: node.get_parameter(name).value for name in read_back}
    listener = rclpy.create_node('listener', context=context, namespace=namespace)
    odometry = []
    listener.create_subscription(Odometry, 'odom', odometry.append, RELIABLE)
    spinner = Spinner(context, [node, listener]).start()
    try:
        # Wait until the listener has matched the node's publisher as well.
        deadline = time.monotonic() + 10
        while listener.count_publishers(f'{namespace}/odom') == 0 and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        stats = play(bag, rate=rate, wait_for_subscribers_s=10.0, delay_s=0.3,
                     topics=[image_topic, info_topic], log=lambda *_: None)
        assert stats.published[image_topic] == frames
        deadline = time.monotonic() + timeout_s
        while len(odometry) < expected and time.monotonic() < deadline:
            time.sleep(0.05)
        # Stop the node as its main does on SIGINT, while the listener still spins: it
        # publishes what a centred window holds back (pipeline.finish()), as replay does.
        assert node.stop(timeout_s), 'the node did not stop'
        time.sleep(0.5)  # anything extra would arrive now
    finally:
        spinner.stop()
        node.destroy_node()
        listener.destroy_node()
        rclpy.try_shutdown(context=context)
    return odometry, values
