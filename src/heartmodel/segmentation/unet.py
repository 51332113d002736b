"""2D U-Net of the SPEC (Kong & Shadden 2020), with configurable width and depth.

`depth` is the number of resolution levels ("down blocks", the last one being the bottleneck,
which is not pooled); there are `depth - 1` up blocks. Filters double per level from
`base_filters`. SPEC default: depth 5. The paper's network (32 -> 512 filters, 1024 in the
bottleneck) is `base_filters=32, depth=6`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

NORMS = ("batch", "group", "none")


@dataclass(frozen=True)
class UNetConfig:
    base_filters: int = 8
    depth: int = 5
    n_classes: int = 8
    in_channels: int = 1
    norm: str = "batch"  # batch | group | none; batch is folded into the convs for inference

    def __post_init__(self):
        if self.depth < 2:
            raise ValueError(f"U-Net depth must be >= 2, got {self.depth}")
        if self.base_filters < 1:
            raise ValueError(f"base_filters must be >= 1, got {self.base_filters}")
        if self.norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {self.norm!r}")

    @property
    def divisor(self) -> int:
        """Input height and width must be multiples of this."""
        return 2 ** (self.depth - 1)

    def to_dict(self) -> dict:
        return asdict(self)


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(min(4, channels), channels)
    return nn.Identity()


class DoubleConv(nn.Sequential):
    """Two 3x3 convolutions, each followed by normalisation and ReLU."""

    def __init__(self, c_in: int, c_out: int, norm: str):
        bias = norm == "none"
        super().__init__(
            nn.Conv2d(c_in, c_out, 3, padding=1, bias=bias), _norm(norm, c_out), nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=bias), _norm(norm, c_out), nn.ReLU(inplace=True),
        )


class UNet2D(nn.Module):
    def __init__(self, config: UNetConfig = UNetConfig()):
        super().__init__()
        self.config = config
        widths = [config.base_filters * 2 ** i for i in range(config.depth)]
        self.down = nn.ModuleList()
        c_in = config.in_channels
        for width in widths:
            self.down.append(DoubleConv(c_in, width, config.norm))
            c_in = width
        self.pool = nn.MaxPool2d(2)
        self.upsample = nn.ModuleList()
        self.up = nn.ModuleList()
        for width in reversed(widths[:-1]):
            self.upsample.append(nn.ConvTranspose2d(width * 2, width, 2, stride=2))
            self.up.append(DoubleConv(width * 2, width, config.norm))
        self.head = nn.Conv2d(widths[0], config.n_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (N, n_classes, H, W) for input (N, in_channels, H, W)."""
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else self.pool(x))
            skips.append(x)
        x = skips.pop()
        for upsample, block in zip(self.upsample, self.up):
            x = block(torch.cat([skips.pop(), upsample(x)], dim=1))
        return self.head(x)


def fold_batchnorm(model: UNet2D) -> UNet2D:
    """Fold every BatchNorm into its preceding conv (eval mode): same output, fewer passes."""
    model.eval()
    for block in list(model.down) + list(model.up):
        layers = list(block)
        fused = []
        i = 0
        while i < len(layers):
            if isinstance(layers[i], nn.Conv2d) and i + 1 < len(layers) and isinstance(layers[i + 1], nn.BatchNorm2d):
                fused.append(fuse_conv_bn_eval(layers[i], layers[i + 1]))
                i += 2
            else:
                fused.append(layers[i])
                i += 1
        for name in list(block._modules):
            del block._modules[name]
        for j, layer in enumerate(fused):
            block.add_module(str(j), layer)
    return model


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
