"""A model trained on a bag (``data.source: bag``) is loaded by ``vo_node model_path:=``."""

from pathlib import Path
import sys

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402,I100 (after the importorskip)
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'training'))
from test_bag_training import _config, _images, _write  # noqa: E402,I100

from tcsfm_ros.core.checkpoint import load_checkpoint  # noqa: E402
from tcsfm_ros.ros.vo_node import VoNode  # noqa: E402
from tcsfm_ros.training.trainer import train  # noqa: E402


def test_vo_node_runs_the_checkpoint_trained_on_a_bag(tmp_path):
    bag = _write(tmp_path / 'drive', _images(14))
    result = train(_config(**{'data.root': str(bag), 'train.steps': 1}), tmp_path / 'run',
                   progress=False)
    checkpoint = result.last_checkpoint
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = VoNode(context=context, namespace='/bag_trained',
                      parameter_overrides=[Parameter('model_path', value=str(checkpoint)),
                                           Parameter('device', value='cpu')])
        try:
            saved = load_checkpoint(checkpoint)
            assert node.tracker.config.model == saved.config.model
            for name, value in saved.depth_state_dict.items():
                assert torch.equal(node.tracker.depth_network.state_dict()[name].cpu(), value)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
