"""A ResNet18 encoder with torchvision-compatible parameter names (no torchvision needed).

The module tree (``conv1``, ``bn1``, ``layer1.0.conv1`` ... ``fc``) matches
``torchvision.models.resnet18`` so that torchvision and the authors' state dicts load unchanged.
``base_width`` narrows every stage proportionally (64 gives the standard network).
"""

from typing import List

import torch
from torch import nn


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (torchvision ``BasicBlock``)."""

    def __init__(self, in_channels: int, channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.downsample = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride, bias=False), nn.BatchNorm2d(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``[B,C_in,H,W]`` to ``[B,C,H/stride,W/stride]``."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet18 trunk returning the five feature maps a U-Net style decoder needs.

    ``avgpool`` and ``fc`` exist only so that torchvision-layout checkpoints (which include the
    classifier) load strictly; :meth:`forward` never uses them.
    """

    def __init__(self, base_width: int = 64, num_classes: int = 1000):
        super().__init__()
        widths = [base_width, base_width, 2 * base_width, 4 * base_width, 8 * base_width]
        self.channels = widths
        self.conv1 = nn.Conv2d(3, base_width, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(base_width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._stage(widths[0], widths[1], 1)
        self.layer2 = self._stage(widths[1], widths[2], 2)
        self.layer3 = self._stage(widths[2], widths[3], 2)
        self.layer4 = self._stage(widths[3], widths[4], 2)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(widths[4], num_classes)

    @staticmethod
    def _stage(in_channels: int, channels: int, stride: int) -> nn.Sequential:
        return nn.Sequential(BasicBlock(in_channels, channels, stride),
                             BasicBlock(channels, channels, 1))

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        """Map a normalised image ``[B,3,H,W]`` to features f0..f4.

        Shapes: f0 ``[B,w,H/2,W/2]``, f1 ``[B,w,H/4,W/4]``, f2 ``[B,2w,H/8,W/8]``,
        f3 ``[B,4w,H/16,W/16]``, f4 ``[B,8w,H/32,W/32]`` for ``w = base_width``.
        """
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]
