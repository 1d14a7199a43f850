"""Egomotion network: seven weight-standardised stride-2 convolutions with GroupNorm.

Parameter names follow the authors' ``pose_model`` (flow_type = none, 6 input channels):
``conv{1..7}.0`` (weight-standardised conv), ``conv{1..7}.1`` (GroupNorm), ``pose_pred``.
"""

from typing import Sequence

import torch
from torch import nn
import torch.nn.functional as F

from tcsfm_ros.core.networks.depth import INPUT_MEAN, INPUT_STD

KERNELS = (7, 5, 3, 3, 3, 3, 3)
AUTHORS_CHANNELS = (16, 32, 64, 128, 256, 256, 256)


def standardise(w: torch.Tensor) -> torch.Tensor:
    """Return ``(w[o] - mean(w[o])) / (std(w[o] - mean(w[o])) + 1e-5)`` per output filter."""
    centred = w - w.mean(dim=(1, 2, 3), keepdim=True)
    std = centred.reshape(w.shape[0], -1).std(dim=1, unbiased=True).reshape(-1, 1, 1, 1)
    return centred / (std + 1e-5)


class WSConv2d(nn.Conv2d):
    """Conv2d with weight standardisation per output filter.

    ``w_hat[o] = (w[o] - mean(w[o])) / (std(w[o] - mean(w[o])) + 1e-5)``, the std with the N-1
    denominator over (in, kh, kw); the bias is added unchanged.

    When no gradient can reach the weight (inference, or the frozen egomotion network under
    PFT), the standardised weight is computed once and reused until the weight changes (its
    storage or version counter: an optimiser step, ``load_state_dict``, ``.to()``); the
    feedback passes call the network 4-8 times per frame with the same weights, and
    standardising them each time cost a quarter of the egomotion time on a CPU.
    """

    _cached = None  # (key, standardised weight)
    #: Class-wide switch; False recomputes every call (what benchmarks compare against).
    cache_standardised = True

    def standardised_weight(self) -> torch.Tensor:
        """Return the standardised weight (cached when it needs no gradient)."""
        w = self.weight
        if (w.requires_grad and torch.is_grad_enabled()) or not WSConv2d.cache_standardised:
            return standardise(w)
        key = (w.data_ptr(), w._version, w.dtype, w.device, tuple(w.shape))
        cached = self._cached
        if cached is None or cached[0] != key:
            # A normal tensor even under inference_mode, so a later autograd pass (PFT
            # differentiates through the frozen network) may save it for backward.
            with torch.inference_mode(False), torch.no_grad():
                cached = (key, standardise(w))
            self._cached = cached
        return cached[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Convolve ``[B,C_in,H,W]`` with the standardised weight."""
        return F.conv2d(x, self.standardised_weight(), self.bias, self.stride, self.padding,
                        self.dilation, self.groups)


class EgomotionNetwork(nn.Module):
    """``xi = f_E([I_t, I_s])``: a 6-vector ``[B,6]`` = [t, r] from a 6-channel stack ``[B,6,H,W]``.

    Channels 0-2 are the target RGB and 3-5 the (warped) source RGB, values in [0,1].
    The spatially averaged output is multiplied by ``translation_scale`` (first three values)
    and ``rotation_scale`` (last three): 0.01 and 0.01 in the authors' models (translation in
    their ~30 m unit), so that a freshly initialised network predicts small motions.
    """

    def __init__(self, channels: Sequence[int] = AUTHORS_CHANNELS,
                 translation_scale: float = 0.01, rotation_scale: float = 0.01,
                 groups: int = 16):
        super().__init__()
        if len(channels) != len(KERNELS):
            raise ValueError(f'egomotion network needs {len(KERNELS)} channel widths, '
                             f'got {list(channels)}')
        in_channels = 6
        for index, (out_channels, kernel) in enumerate(zip(channels, KERNELS), start=1):
            block = nn.Sequential(
                WSConv2d(in_channels, out_channels, kernel, 2, (kernel - 1) // 2, bias=True),
                nn.GroupNorm(min(groups, out_channels), out_channels, eps=1e-5),
                nn.ReLU(inplace=True))
            setattr(self, f'conv{index}', block)
            in_channels = out_channels
        self.pose_pred = nn.Conv2d(in_channels, 6, 1, 1, 0, bias=True)
        # A fresh network predicts almost no motion, so the first reprojections are close to
        # the unwarped source instead of a random jump (imported weights overwrite this).
        nn.init.normal_(self.pose_pred.weight, std=1e-3)
        nn.init.zeros_(self.pose_pred.bias)
        self.translation_scale = float(translation_scale)
        self.rotation_scale = float(rotation_scale)

    def forward(self, stacked: torch.Tensor) -> torch.Tensor:
        """Map ``[B,6,H,W]`` images in [0,1] to ``[B,6]`` pose vectors."""
        x = (stacked - INPUT_MEAN) / INPUT_STD
        for index in range(1, len(KERNELS) + 1):
            x = getattr(self, f'conv{index}')(x)
        raw = self.pose_pred(x).mean(dim=(2, 3))
        return torch.cat([self.translation_scale * raw[:, :3], self.rotation_scale * raw[:, 3:]],
                         dim=1)
