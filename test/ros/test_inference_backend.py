"""vo_node with ``inference.backend``: what runs what is reported; a bad backend is refused."""

import importlib.util
import sys

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402,I100 (after the importorskip)
import torch  # noqa: E402

from tcsfm_ros.core.checkpoint import build_networks  # noqa: E402
from tcsfm_ros.core.config import Config, ModelConfig  # noqa: E402
from tcsfm_ros.ros.vo_node import StartupError, VoNode  # noqa: E402

MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=8,
                    egomotion_channels=(8,) * 7)


def _node(context, **parameters):
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return VoNode(networks=build_networks(MODEL), model_config=Config(model=MODEL),
                  context=context, parameter_overrides=overrides)


@pytest.mark.skipif(importlib.util.find_spec('onnxruntime') is None
                    or importlib.util.find_spec('onnx') is None,
                    reason="the optional extra 'onnx' is not installed")
def test_node_runs_the_backend_and_reports_its_threads():
    context = rclpy.Context()
    rclpy.init(context=context)
    before = torch.get_num_threads()
    try:
        node = _node(context, **{'inference.backend': 'onnxruntime', 'inference.threads': 1})
        try:
            forwards = node.tracker.forwards
            assert forwards['depth']['backend'] == 'onnxruntime' == \
                forwards['egomotion']['backend']
            assert forwards['egomotion']['intra_op'] == 1
            assert forwards['egomotion']['intra_op_allow_spinning'] == '0'
            assert torch.get_num_threads() == 1  # the same setting sized torch's pool
        finally:
            node.stop()
            node.destroy_node()
    finally:
        torch.set_num_threads(before)
        rclpy.shutdown(context=context)


def test_absent_extra_or_unknown_backend_stops_the_node_naming_it(monkeypatch):
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(StartupError, match='inference.backend'):
            _node(context, **{'inference.backend': 'tensorrt'})
        monkeypatch.setitem(sys.modules, 'openvino', None)  # as if the extra were absent
        with pytest.raises(StartupError, match=r"pip install 'tcsfm_ros\[openvino\]'"):
            _node(context, **{'inference.backend': 'openvino'})
    finally:
        rclpy.shutdown(context=context)
