"""A small residual backbone with a top-down feature pyramid (FPN), fused down to stride 4.

Shapes: ``Backbone(x)`` takes (B, 3, H, W) float images in [0, 1] with H and W multiples of
32 and returns (B, C, H/4, W/4) features, C = ``BackboneConfig.pyramid_channels``. The
widths are a config so that a user with a GPU trains the same network wider.

Written by hand because torchvision (ResNet, FeaturePyramidNetwork) cannot be imported
beside this machine's CPU torch and no pretrained weights can be downloaded.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class BackboneConfig:
    """Stage widths at strides 4, 8, 16, 32 and residual blocks per stage."""

    widths: tuple[int, int, int, int] = (24, 48, 96, 128)
    blocks: tuple[int, int, int, int] = (1, 1, 2, 1)
    stem_channels: int = 16
    pyramid_channels: int = 48


def conv_bn_relu(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """3x3 convolution, batch norm, ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or pooled 1x1) shortcut, as ResNet's basic block."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = conv_bn_relu(c_in, c_out, stride)
        self.conv2 = nn.Sequential(
            nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.BatchNorm2d(c_out)
        )
        # ResNet-D shortcut: average-pool, then a 1x1 convolution (no strided 1x1, which
        # drops 3/4 of the input; and torch 2.13's CPU backward of a strided 1x1 convolution
        # in channels-last order crashes for narrow inputs).
        if stride == 1 and c_in == c_out:
            self.shortcut = nn.Identity()
        else:
            self.shortcut = nn.Sequential(
                nn.AvgPool2d(stride) if stride > 1 else nn.Identity(),
                nn.Conv2d(c_in, c_out, 1, bias=False),
                nn.BatchNorm2d(c_out),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
        return F.relu(self.conv2(self.conv1(x)) + self.shortcut(x), inplace=True)


class Backbone(nn.Module):
    """Residual stages at strides 4..32, lateral 1x1 convolutions and a top-down pathway;
    the stride-4 level (with every coarser level added in) is the output."""

    def __init__(self, config: BackboneConfig = BackboneConfig()):
        super().__init__()
        self.config = config
        self.stem = conv_bn_relu(3, config.stem_channels, stride=2)
        stages, c_in = [], config.stem_channels
        for width, n_blocks in zip(config.widths, config.blocks, strict=True):
            blocks = [ResidualBlock(c_in, width, stride=2)]
            blocks += [ResidualBlock(width, width) for _ in range(n_blocks - 1)]
            stages.append(nn.Sequential(*blocks))
            c_in = width
        self.stages = nn.ModuleList(stages)
        p = config.pyramid_channels
        self.lateral = nn.ModuleList(nn.Conv2d(w, p, 1) for w in config.widths)
        self.smooth = conv_bn_relu(p, p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, pyramid_channels, H/4, W/4)."""
        features, y = [], self.stem(x)
        for stage in self.stages:
            y = stage(y)
            features.append(y)
        top = self.lateral[-1](features[-1])
        for level in range(len(features) - 2, -1, -1):
            top = self.lateral[level](features[level]) + F.interpolate(
                top, size=features[level].shape[-2:], mode="nearest"
            )
        return self.smooth(top)
