"""The paper's light fully convolutional background network (Nehme et al., Sec. III-B.3).

Each block halves the image: a 4x4 convolution with stride 2, BatchNorm, LeakyReLU(0.2). A
128 x 128 x 1 Hough image goes through seven blocks to a 1 x 1 x 128 feature vector; other
power-of-two sizes from 32 to 256 use log2(size) blocks. No layer has a bias term and BatchNorm
has no affine shift: with either, the network could map everything onto the centre c and the
Deep SVDD loss would reach zero without learning anything (Ruff et al., 2018).

The last block is its convolution alone (`head="conv"`, the default), like the final bias-free
linear layer of Ruff et al.'s networks. With BatchNorm there (`head="block"`, the paper's figure
read literally), the 1 x 1 features are standardised over each training batch, which forbids the
very contraction towards c that the loss asks for; on our simulated vineyards that version ended
10 epochs at validation AUC 0.77-0.95 where the conv head held 0.98-0.995 (docs/benchmarks.md).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from agrilog.errors import ConfigError

FEATURES = 128
BN_EPS = 1e-4
HEADS = ("conv", "block")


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

    def __init__(
        self, size: int = 128, width: int = 8, features: int = FEATURES, head: str = "conv"
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = 1
        plan = channel_plan(size, width, features)
        for k, out in enumerate(plan):
            layers.append(nn.Conv2d(channels, out, kernel_size=4, stride=2, padding=1, bias=False))
            if k < len(plan) - 1 or head == "block":
                layers += [nn.BatchNorm2d(out, eps=BN_EPS, affine=False), nn.LeakyReLU(0.2)]
            channels = out
        self.body = nn.Sequential(*layers)
        if head not in HEADS:
            raise ConfigError(f"network head {head!r}: expected conv or block")
        self.size, self.width, self.features, self.head = size, width, features, head
        for module in self.modules():
            # A network on the meta device only describes shapes; drawing its weights there
            # would load torch's compiler stack (seconds) for nothing.
            if isinstance(module, nn.Conv2d) and not module.weight.is_meta:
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
