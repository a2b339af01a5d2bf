"""The paper's light fully convolutional background network (Nehme et al., Sec. III-B.3).

Each block halves the image: a 4x4 convolution with stride 2, BatchNorm, LeakyReLU(0.2). A
128 x 128 x 1 Hough image goes through seven blocks to a 1 x 1 x 128 feature vector; other
power-of-two sizes from 32 to 256 use log2(size) blocks. No layer has a bias term and BatchNorm
has no affine shift: with either, the network could map everything onto the centre c and the
Deep SVDD loss would reach zero without learning anything (Ruff et al., 2018).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from agrilog.errors import ConfigError

FEATURES = 128
BN_EPS = 1e-4


def channel_plan(size: int, width: int = 8, features: int = FEATURES) -> list[int]:
    """Output channels of each block: doubling from `width`, capped at `features`."""
    blocks = round(math.log2(size)) if size > 0 else 0
    if size < 32 or size > 256 or 2**blocks != size:
        raise ConfigError(f"Hough image size {size}: the network takes 32, 64, 128 or 256")
    plan = [min(width * 2**k, features) for k in range(blocks)]
    plan[-1] = features
    return plan


class BackgroundNet(nn.Module):
    """phi: (B, 1, size, size) Hough images to (B, features) vectors."""

    def __init__(self, size: int = 128, width: int = 8, features: int = FEATURES) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = 1
        for out in channel_plan(size, width, features):
            layers += [
                nn.Conv2d(channels, out, kernel_size=4, stride=2, padding=1, bias=False),
                nn.BatchNorm2d(out, eps=BN_EPS, affine=False),
                nn.LeakyReLU(0.2),
            ]
            channels = out
        self.body = nn.Sequential(*layers)
        self.size, self.width, self.features = size, width, features
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, a=0.2, nonlinearity="leaky_relu")

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Feature vector of each image."""
        return self.body(images).flatten(1)


class ScoringModule(nn.Module):
    """phi with its centre: images to the anomaly score ||phi(x) - c||^2 (for export)."""

    def __init__(self, net: BackgroundNet, centre: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("centre", centre.detach().clone())

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Raw anomaly score of each image, shape (B,)."""
        return ((self.net(images) - self.centre) ** 2).sum(dim=1)
