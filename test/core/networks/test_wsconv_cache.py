"""The egomotion network's cached standardised weight: same outputs, refreshed on every change."""

import copy

import torch

from tcsfm_ros.core.networks.egomotion import EgomotionNetwork, standardise, WSConv2d


def _fresh(conv, x):
    return torch.nn.functional.conv2d(x, standardise(conv.weight.detach()), conv.bias,
                                      conv.stride, conv.padding)


def test_cached_weight_gives_the_uncached_output_in_every_mode():
    torch.manual_seed(0)
    conv = WSConv2d(6, 16, 3, 2, 1)
    x = torch.rand(2, 6, 16, 16)
    expected = _fresh(conv, x)
    with torch.inference_mode():
        torch.testing.assert_close(conv(x), expected, rtol=0, atol=0)
    with torch.no_grad():
        torch.testing.assert_close(conv(x), expected, rtol=0, atol=0)
    torch.testing.assert_close(conv(x), expected, rtol=0, atol=0)  # training: computed fresh


def test_cache_follows_in_place_updates_state_dicts_and_copies():
    torch.manual_seed(0)
    conv = WSConv2d(6, 8, 3, 1, 1)
    x = torch.rand(1, 6, 8, 8)
    with torch.no_grad():
        before = conv(x)
        conv.weight.mul_(torch.rand_like(conv.weight))  # an optimiser step does this
        after = conv(x)
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, _fresh(conv, x))
    other = WSConv2d(6, 8, 3, 1, 1)
    other.load_state_dict({'weight': torch.randn(8, 6, 3, 3), 'bias': torch.zeros(8)})
    conv.load_state_dict(other.state_dict())
    with torch.inference_mode():
        torch.testing.assert_close(conv(x), _fresh(other, x))
    clone = copy.deepcopy(conv)
    with torch.no_grad():
        clone.weight.add_(0.5)
        torch.testing.assert_close(clone(x), _fresh(clone, x))
        torch.testing.assert_close(conv(x), _fresh(other, x))


def test_gradients_reach_the_weight_when_it_is_trained():
    torch.manual_seed(0)
    network = EgomotionNetwork()
    x = torch.rand(1, 6, 128, 128)
    with torch.inference_mode():
        network(x)  # fills the caches
    network(x).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0
               for name, p in network.named_parameters() if name.endswith('0.weight'))


def test_frozen_network_after_inference_still_differentiates_its_input():
    """PFT: egomotion frozen, gradients flow through it to the depth; caches from inference."""
    torch.manual_seed(0)
    network = EgomotionNetwork().eval()
    x = torch.rand(1, 6, 128, 128)
    with torch.inference_mode():
        network(x)
    for parameter in network.parameters():
        parameter.requires_grad_(False)
    leaf = x.clone().requires_grad_(True)
    network(leaf).sum().backward()
    assert leaf.grad is not None and torch.isfinite(leaf.grad).all()
    reference = EgomotionNetwork().eval()
    reference.load_state_dict(network.state_dict())
    leaf_ref = x.clone().requires_grad_(True)
    reference(leaf_ref).sum().backward()
    torch.testing.assert_close(leaf.grad, leaf_ref.grad)


def test_switching_the_cache_off_recomputes_with_the_same_result():
    torch.manual_seed(0)
    conv = WSConv2d(6, 8, 3, 1, 1)
    x = torch.rand(1, 6, 8, 8)
    with torch.no_grad():
        cached = conv(x)
        WSConv2d.cache_standardised = False
        try:
            torch.testing.assert_close(conv(x), cached, rtol=0, atol=0)
        finally:
            WSConv2d.cache_standardised = True
