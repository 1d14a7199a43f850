"""Depth network: ResNet18 encoder, nearest-upsampling decoder with added skips, DCP head.

Parameter names follow the authors' ``depth_model`` (num_scales = 1) so their checkpoints load
unchanged: ``encoder.encoder.*``, ``depth_upconvs.{i}.1.conv``, ``iconvs.{i}.0.conv``,
``feature_convs.0.0.conv``, ``predict_disps.0.0.conv``.

The dense connected prediction (DCP) head of DNet concatenates per-scale prediction features
across scales; with the single (highest) output scale the design trains on, it reduces to the
32->8 feature convolution followed by the 8->1 prediction, which is what is built here.
"""

import math
from typing import List, Tuple

import torch
from torch import nn
import torch.nn.functional as F

from tcsfm_ros.core.networks.resnet import ResNet18

# Both networks normalise internally with one scalar mean/std for all channels (authors' code).
INPUT_MEAN = 0.45
INPUT_STD = 0.22


class ConvBlock(nn.Module):
    """3x3 convolution after reflection padding 1, then an activation (ELU, sigmoid or none)."""

    def __init__(self, in_channels: int, out_channels: int, activation: str = 'elu'):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 3, 1, 0, bias=True)
        if activation not in ('elu', 'sigmoid', 'none'):
            raise ValueError(f'unknown activation {activation!r}')
        self.activation = activation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``[B,C_in,H,W]`` to ``[B,C_out,H,W]``."""
        y = self.conv(F.pad(x, (1, 1, 1, 1), mode='reflect'))
        if self.activation == 'elu':
            return F.elu(y)
        if self.activation == 'sigmoid':
            return torch.sigmoid(y)
        return y


class Upsample2x(nn.Module):
    """Nearest-neighbour x2 upsampling (parameter-free; index 0 of each up-convolution)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``[B,C,H,W]`` to ``[B,C,2H,2W]``."""
        return F.interpolate(x, scale_factor=2.0, mode='nearest')


class ResnetEncoder(nn.Module):
    """Wrapper that owns the trunk under the name ``encoder`` (authors' key prefix)."""

    def __init__(self, base_width: int = 64):
        super().__init__()
        self.encoder = ResNet18(base_width)
        self.channels = self.encoder.channels

    def forward(self, image: torch.Tensor) -> List[torch.Tensor]:
        """Map an RGB image in [0,1] ``[B,3,H,W]`` to features f0..f4 (normalises inside)."""
        return self.encoder((image - INPUT_MEAN) / INPUT_STD)


class DepthNetwork(nn.Module):
    """``sigma = f_D(I)``: per-pixel sigmoid disparity ``[B,1,H,W]`` for an image ``[B,3,H,W]``.

    H and W must be multiples of 32. Convert with :func:`disparity_to_depth`.
    """

    def __init__(self, base_width: int = 64):
        super().__init__()
        self.encoder = ResnetEncoder(base_width)
        f = self.encoder.channels  # [f0, f1, f2, f3, f4]
        skips = [f[3], f[2], f[1], f[0], None]
        outs = [f[3], f[2], f[1], f[0], f[0] // 2]
        ins = [f[4]] + outs[:-1]
        self.depth_upconvs = nn.ModuleList(
            nn.Sequential(Upsample2x(), ConvBlock(i, o)) for i, o in zip(ins, outs))
        self.iconvs = nn.ModuleList(nn.Sequential(ConvBlock(o, o)) for o in outs)
        self.feature_convs = nn.ModuleList([nn.Sequential(ConvBlock(outs[-1], 8))])
        self.predict_disps = nn.ModuleList([nn.Sequential(ConvBlock(8, 1, 'sigmoid'))])
        self._skips = [s is not None for s in skips]

    @torch.no_grad()
    def initialise_output_depth(self, depth: float, min_depth: float, max_depth: float):
        """Set the head's bias so that a fresh network predicts about ``depth`` everywhere.

        A random head starts near sigma = 0.5, i.e. at ~2 min_depth: far too close for a street,
        and from there view synthesis pulls the motion the wrong way. Starting at the geometric
        mean of the range (the middle in log depth) is a neutral prior.
        """
        sigma = min(max(depth_to_sigma(depth, min_depth, max_depth), 1e-4), 1 - 1e-4)
        head = self.predict_disps[0][0].conv
        head.weight.mul_(0.1)
        head.bias.fill_(math.log(sigma / (1.0 - sigma)))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Return the sigmoid disparity ``[B,1,H,W]`` for an RGB image in [0,1] ``[B,3,H,W]``."""
        height, width = image.shape[-2:]
        if height % 32 or width % 32:
            raise ValueError(f'depth network input must be a multiple of 32 in H and W, '
                             f'got {height}x{width}')
        features = self.encoder(image)
        y = features[4]
        for i, (up, iconv) in enumerate(zip(self.depth_upconvs, self.iconvs)):
            y = up(y)
            if self._skips[i]:
                y = y + features[3 - i]
            y = iconv(y)
        return self.predict_disps[0](self.feature_convs[0](y))


def disparity_to_depth(sigma: torch.Tensor, min_depth: float,
                       max_depth: float) -> Tuple[torch.Tensor, torch.Tensor]:
    """Map sigmoid output ``[B,1,H,W]`` to ``(scaled disparity, depth)``, each ``[B,1,H,W]``.

    ``disp = 1/max + (1/min - 1/max) sigma`` and ``depth = 1/disp``, so depth lies in
    ``[min_depth, max_depth]`` (the unit of the two bounds: metres for our models, the
    authors' ~30 m network unit for theirs).
    """
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    disparity = min_disp + (max_disp - min_disp) * sigma
    return disparity, 1.0 / disparity


def flip_post_process(disparity: torch.Tensor, disparity_of_flipped: torch.Tensor) -> torch.Tensor:
    """Blend a disparity with the prediction for the mirrored image (monodepth's flip trick).

    ``disparity_of_flipped`` is the network's output for the horizontally flipped input, still
    in the flipped frame; it is flipped back here. The result takes the flipped-back prediction
    near the left border (first 5 % of columns, ramping to the average over the next 5 %), the
    original prediction near the right border, and the average of the two elsewhere
    (monodepth2's ``batch_post_process_disparity``). The borders are taken from one side only
    because a disparity network's errors concentrate at the left border (occluded in the
    source), which the mirror image moves to the right. Any affine function of disparity (the
    sigmoid output, the scaled disparity) may be blended, since the blend commutes with it.

    Args:
        disparity: ``[..., H, W]`` disparity (or sigmoid output) of the original image.
        disparity_of_flipped: the same for the flipped image, same shape, dtype and device.

    Returns:
        ``[..., H, W]`` blended disparity, dtype and device of the input.
    """
    if disparity.shape != disparity_of_flipped.shape or disparity.dim() < 2:
        raise ValueError(f'need two [..., H, W] disparities of one shape: '
                         f'{tuple(disparity.shape)} vs {tuple(disparity_of_flipped.shape)}')
    width = disparity.shape[-1]
    ramp = torch.linspace(0.0, 1.0, width, dtype=disparity.dtype, device=disparity.device)
    left = 1.0 - torch.clamp(20.0 * (ramp - 0.05), 0.0, 1.0)
    right = torch.flip(left, [0])
    other = torch.flip(disparity_of_flipped, [-1])
    mean = 0.5 * (disparity + other)
    return right * disparity + left * other + (1.0 - left - right) * mean


def depth_to_sigma(depth, min_depth: float, max_depth: float):
    """Return the sigmoid output that :func:`disparity_to_depth` maps to ``depth``.

    ``depth``: a float or a tensor (any shape), in the unit of the two bounds; the inverse of
    ``disp = 1/max + (1/min - 1/max) sigma``, so depths in ``[min_depth, max_depth]`` give
    ``sigma`` in ``[0, 1]`` (nothing is clipped here).
    """
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    return (1.0 / depth - min_disp) / (max_disp - min_disp)
