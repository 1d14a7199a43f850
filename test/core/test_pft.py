"""Test-time parameter fine-tuning: what it changes, what it keeps, and that it helps."""

import torch

from tcsfm_ros.core.checkpoint import build_networks
from tcsfm_ros.core.config import LossConfig, ModelConfig, PFTConfig
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.objective import self_supervised_objective
from tcsfm_ros.core.pft import DepthFineTuner, pft_loss_config
from tcsfm_ros.data.street import StreetScene

MODEL = ModelConfig(image_height=64, image_width=192, encoder_width=16,
                    egomotion_channels=(16, 16, 32, 32, 64, 64, 64))
INTRINSICS = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376).scaled(192, 64)


def _window():
    scene = StreetScene(seed=0, half_width_m=3.0)
    target, _ = scene.render(INTRINSICS, torch.eye(4, dtype=torch.float64))
    source, _ = scene.render(INTRINSICS, se3.exp(torch.tensor([0.02, 0, -0.5, 0, 0.01, 0.0],
                                                              dtype=torch.float64)))
    return target[None], source[None], INTRINSICS.batch_matrix(1)


def _photometric(depth_network, egomotion_network, window):
    target, source, k = window
    with torch.no_grad():
        out = self_supervised_objective(depth_network, egomotion_network, target, [source], k,
                                        MODEL, pft_loss_config(LossConfig.paper()), 4)
    return out.terms['photometric_forward'].item()


def test_continual_pft_lowers_the_window_loss_and_keeps_the_trained_weights():
    torch.manual_seed(0)
    depth, egomotion = build_networks(MODEL)
    depth.eval()
    egomotion.eval()
    trained = {k: v.clone() for k, v in depth.state_dict().items()}
    window = _window()
    target, source, k = window
    tuner = DepthFineTuner(depth, egomotion, MODEL, LossConfig.paper(),
                           PFTConfig(mode='continual', epochs=15, average_last=5), 4)
    refined = tuner.refine(target, [source], k)
    assert refined.shape == (1, 1, 64, 192)
    assert 0 < refined.min() and refined.max() < 1
    for key, value in depth.state_dict().items():
        assert torch.equal(value, trained[key]), f'PFT changed the trained {key}'
    adapted = tuner._adapted
    changed = {k for k, v in adapted.state_dict().items() if not torch.equal(v, trained[k])}
    assert changed and all(k.startswith('encoder.') for k in changed), sorted(changed)[:5]
    assert all(p.requires_grad for p in egomotion.parameters())
    before = _photometric(depth, egomotion, window)
    after = _photometric(adapted, egomotion, window)
    assert after < before, f'PFT did not lower the window loss: {before:.4f} -> {after:.4f}'


def test_per_frame_starts_fresh_every_window():
    torch.manual_seed(0)
    depth, egomotion = build_networks(MODEL)
    depth.eval()
    egomotion.eval()
    target, source, k = _window()
    tuner = DepthFineTuner(depth, egomotion, MODEL, LossConfig.paper(),
                           PFTConfig(mode='per_frame', epochs=3, average_last=2), 4)
    first = tuner.refine(target, [source], k)
    second = tuner.refine(target, [source], k)
    assert tuner._adapted is None
    assert torch.allclose(first, second, atol=1e-6)  # same start, same data: same answer
    assert not torch.allclose(first, depth(target), atol=1e-6)
