"""Convolutional encoders: RGB features, inverse-depth features and the GRU's context.

All three share one structure, RAFT's feature encoder: a 7x7 stride-2 stem, three
residual stages of two blocks each (stride 1, 2, 2: six blocks, resolution halved every
two blocks after the stem) and a 1x1 projection, so the output lives at 1/8 of the
input resolution. DXQ-Net uses two of them with separate weights (RGB and inverse
depth are different modalities) and a third one for the context.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

#: The encoders' output stride: one feature per 8x8 input pixels.
FEATURE_STRIDE = 8

NORMS = ("instance", "batch", "group", "none")


def make_norm(kind: str, channels: int) -> nn.Module:
    """A normalisation layer by name: ``instance`` | ``batch`` | ``group`` | ``none``.

    ``instance`` has no affine parameters and no running statistics (as RAFT's feature
    encoder); ``group`` uses groups of 8 channels.
    """
    if kind == "instance":
        return nn.InstanceNorm2d(channels)
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(max(1, channels // 8), channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"norm must be one of {NORMS}, got {kind!r}")


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection (a ResNet basic block).

    The skip is a strided 1x1 convolution whenever the block changes resolution or width.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int, norm: str) -> None:
        super().__init__()
        bias = norm == "none"  # a bias right before a normalisation is a no-op parameter
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=bias)
        self.norm1 = make_norm(norm, out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=bias)
        self.norm2 = make_norm(norm, out_channels)
        self.relu = nn.ReLU(inplace=True)
        if stride != 1 or in_channels != out_channels:
            self.skip: nn.Module = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=bias),
                make_norm(norm, out_channels),
            )
        else:
            self.skip = nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
        y = self.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return self.relu(self.skip(x) + y)


class Encoder(nn.Module):
    """RAFT-style encoder with output stride 8.

    Args:
        in_channels: input channels (3 for RGB, 1 for inverse depth, 4 for both).
        output_dim: channels of the output features.
        stage_dims: ``(stem, stage1, stage2, stage3)`` widths; RAFT uses (64, 64, 96, 128).
        norm: normalisation inside the blocks, see :func:`make_norm`.

    Weights are Kaiming-normal initialised (``fan_out``, ReLU gain, as RAFT), biases zero,
    normalisation scales one. Convolutions followed by a normalisation have no bias (it
    would be cancelled by the normalisation; RAFT keeps it as a dead parameter).
    """

    def __init__(
        self,
        in_channels: int,
        output_dim: int,
        stage_dims: Sequence[int] = (64, 64, 96, 128),
        norm: str = "instance",
    ) -> None:
        super().__init__()
        if len(stage_dims) != 4:
            raise ValueError(f"stage_dims must hold 4 widths (stem, 3 stages), got {stage_dims}")
        stem, *stages = (int(d) for d in stage_dims)
        self.in_channels = in_channels
        self.output_dim = output_dim
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, stem, 7, stride=2, padding=3, bias=norm == "none"),
            make_norm(norm, stem),
            nn.ReLU(inplace=True),
        )
        blocks: list[nn.Module] = []
        width = stem
        for dim, stride in zip(stages, (1, 2, 2)):
            blocks += [ResidualBlock(width, dim, stride, norm), ResidualBlock(dim, dim, 1, norm)]
            width = dim
        self.blocks = nn.Sequential(*blocks)
        self.head = nn.Conv2d(width, output_dim, 1)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Kaiming-normal convolutions (``fan_out``, ReLU), zero biases, unit norm scales."""
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, (nn.BatchNorm2d, nn.GroupNorm)) and module.weight is not None:
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, in_channels, H, W), H and W divisible by 8 -> (B, output_dim, H/8, W/8)."""
        if x.dim() != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"Encoder expects (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        return self.head(self.blocks(self.stem(x)))
