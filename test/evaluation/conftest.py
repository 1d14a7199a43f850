"""Fixtures of the evaluation tests: the tiny 4-pass model the ``tcsfm eval`` runs track."""

import pytest
import torch

from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import Config, EgomotionConfig, ModelConfig

#: A 64x192 model small enough for a few-second ``tcsfm eval`` (fixed random weights, seed 4).
TINY_MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=8,
                         egomotion_channels=(8, 8, 16, 16, 32, 32, 32))


@pytest.fixture(scope='module')
def tiny_model(tmp_path_factory):
    """Return the path of a 4-pass checkpoint of :data:`TINY_MODEL` (weights of seed 4)."""
    torch.manual_seed(4)
    config = Config(model=TINY_MODEL, egomotion=EgomotionConfig(iterations=4))
    path = tmp_path_factory.mktemp('models') / 'tiny_4iter.pt'
    save_checkpoint(path, config, *build_networks(config.model), {'step': 0})
    return path
