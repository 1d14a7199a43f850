"""Flip post-processing of depth: the blend, its config rules, and the tracker option."""

import numpy as np
import pytest
import torch
from torch import nn

from tcsfm_ros.core.checkpoint import build_networks
from tcsfm_ros.core.config import Config, ConfigError, InputConfig, ModelConfig
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.networks.depth import disparity_to_depth, flip_post_process
from tcsfm_ros.core.tracker import Tracker
from tcsfm_ros.evaluation.depth import post_process_disparity

HEIGHT, WIDTH = 32, 64


def _blend_weights(width):
    ramp = np.linspace(0, 1, width)
    left = 1 - np.clip(20 * (ramp - 0.05), 0, 1)
    return left, left[::-1]


def test_known_answer_for_constant_predictions():
    # The original predicts 2 everywhere, the flipped image's prediction is 4 everywhere.
    out = flip_post_process(torch.full((2, 1, 5, 40), 2.0), torch.full((2, 1, 5, 40), 4.0))
    left, right = _blend_weights(40)
    expected = right * 2 + left * 4 + (1 - left - right) * 3
    np.testing.assert_allclose(out.numpy(), np.broadcast_to(expected, (2, 1, 5, 40)), rtol=1e-6)
    assert out[0, 0, 0, 0] == 4.0 and out[0, 0, 0, -1] == 2.0 and out[0, 0, 0, 20] == 3.0


def test_flip_equivariant_prediction_is_unchanged_and_numpy_agrees():
    disparity = torch.rand(3, 1, 6, 30, dtype=torch.float64)
    # A network that commutes with the flip predicts the mirror of its prediction.
    out = flip_post_process(disparity, torch.flip(disparity, [-1]))
    torch.testing.assert_close(out, disparity)
    other = torch.rand(3, 1, 6, 30, dtype=torch.float64)
    expected = flip_post_process(disparity, other)[:, 0].numpy()
    np.testing.assert_allclose(
        post_process_disparity(disparity[:, 0].numpy(), other[:, 0].numpy()), expected)


def test_shape_mismatch_is_named():
    with pytest.raises(ValueError, match=r'one shape: \(1, 1, 4, 8\) vs \(1, 1, 4, 9\)'):
        flip_post_process(torch.zeros(1, 1, 4, 8), torch.zeros(1, 1, 4, 9))


def test_config_rules():
    assert Config().input.flip_post_process is False
    with pytest.raises(ConfigError, match='input.flip_post_process: must be true or false'):
        InputConfig(flip_post_process='yes')
    with pytest.raises(ConfigError, match='cannot be combined with pft.mode=per_frame'):
        Config().with_overrides({'input.flip_post_process': True, 'pft.mode': 'per_frame'})
    assert Config().with_overrides({'input.flip_post_process': True}).input.flip_post_process


class _ColumnRamp(nn.Module):
    """A depth network that ignores the image: sigmoid output = column / (W - 1)."""

    def forward(self, images):
        b, _, h, w = images.shape
        return torch.linspace(0.0, 1.0, w).expand(b, 1, h, w).clone()


class _Brightness(nn.Module):
    """A flip-equivariant depth network: sigmoid output = per-pixel grey level."""

    def forward(self, images):
        return images.mean(dim=1, keepdim=True)


@pytest.mark.parametrize('network', ['ramp', 'brightness'])
def test_tracker_publishes_the_blended_depth(network):
    model = ModelConfig(image_height=HEIGHT, image_width=WIDTH, encoder_width=8,
                        egomotion_channels=(8, 8, 8, 8, 8, 8, 8))
    _, egomotion = build_networks(model)
    depth_network = _ColumnRamp() if network == 'ramp' else _Brightness()
    intrinsics = Intrinsics(40.0, 40.0, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT)
    image = np.random.default_rng(0).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    depths = {}
    for flip in (False, True):
        config = Config(model=model, input=InputConfig(flip_post_process=flip))
        tracker = Tracker(config, (depth_network, egomotion.eval()), 'cpu')
        depths[flip] = tracker.track(1, image, intrinsics).depth
    sigma = depth_network(torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255)
    _, expected_plain = disparity_to_depth(sigma, model.min_depth, model.max_depth)
    np.testing.assert_allclose(depths[False], expected_plain[0, 0].numpy(), rtol=1e-5)
    if network == 'brightness':
        # Commutes with the flip: the option changes nothing.
        np.testing.assert_allclose(depths[True], depths[False], rtol=1e-5)
    else:
        # The ramp and its mirror average to sigma 0.5 in the middle columns; each border
        # takes the prediction of the side that sees it (sigma 1: the nearest depth).
        _, middle = disparity_to_depth(torch.tensor(0.5), model.min_depth, model.max_depth)
        np.testing.assert_allclose(depths[True][:, 8:56], float(middle), rtol=1e-5)
        np.testing.assert_allclose(depths[True][:, [0, -1]], model.min_depth, rtol=1e-5)
        assert not np.allclose(depths[True], depths[False])
