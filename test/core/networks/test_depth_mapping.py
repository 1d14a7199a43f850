"""The sigmoid-to-depth mapping and its inverse: known answers and a round trip."""

import pytest
import torch

from tcsfm_ros.core.networks.depth import depth_to_sigma, disparity_to_depth


def test_depth_to_sigma_inverts_disparity_to_depth():
    # The ends of the range are sigma 0 (max depth) and 1 (min depth).
    assert depth_to_sigma(80.0, 1.0, 80.0) == pytest.approx(0.0)
    assert depth_to_sigma(1.0, 1.0, 80.0) == pytest.approx(1.0)
    depth = torch.tensor([[[[1.0, 2.5, 10.0, 79.0]]]], dtype=torch.float64)
    _, back = disparity_to_depth(depth_to_sigma(depth, 1.0, 80.0), 1.0, 80.0)
    assert torch.allclose(back, depth, rtol=1e-12)
