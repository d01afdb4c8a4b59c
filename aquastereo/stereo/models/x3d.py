"""An X3D video backbone (stem and four stages) with PyTorchVideo's module names.

The names follow ``pytorchvideo.models.x3d.create_x3d`` exactly, so the
state dict of PyTorchVideo's Kinetics checkpoints (``X3D_L.pyth``:
``{"model_state": ...}``) loads with strict key matching; the classification
head (``blocks.5.*``) is not built, and its keys are set aside by
:func:`load_x3d_weights`. X3D-L is width factor 2.0, depth factor 5.0.

Shapes: ``B x 3 x T x H x W`` -> after stage k, ``B x C_k x T x H/2^(k+1) x W/2^(k+1)``
(no temporal striding).
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from ...errors import InputError
from .layers import Conv3d
from .weights import load_strict, read_state_dict

KINETICS_MEAN = (0.45, 0.45, 0.45)
KINETICS_STD = (0.225, 0.225, 0.225)


def round_width(width: float, multiplier: float, min_width: int = 8, divisor: int = 8) -> int:
    """PyTorchVideo's channel rounding (nearest multiple of ``divisor``, not below 90 %)."""
    width *= multiplier
    out = max(min_width, int(width + divisor / 2) // divisor * divisor)
    if out < 0.9 * width:
        out += divisor
    return int(out)


class Conv2plus1d(nn.Module):
    """PyTorchVideo's stem convolution. Its names are swapped against their roles:
    ``conv_t`` is the spatial 1x3x3 convolution and ``conv_xy`` the depthwise 5x1x1
    temporal one; ``conv_t`` runs first."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 2) -> None:
        super().__init__()
        self.conv_t = Conv3d(in_ch, out_ch, (1, 3, 3), stride=(1, stride, stride), padding=(0, 1, 1), bias=False)
        self.conv_xy = Conv3d(out_ch, out_ch, (5, 1, 1), padding=(2, 0, 0), groups=out_ch, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv_xy(self.conv_t(x))


class Stem(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, stride: int = 2) -> None:
        super().__init__()
        self.conv = Conv2plus1d(in_ch, out_ch, stride)
        self.norm = nn.BatchNorm3d(out_ch)
        self.activation = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.activation(self.norm(self.conv(x)))


class SqueezeExcitation(nn.Module):
    """fvcore's 3D squeeze-and-excitation (``block``: conv, ReLU, conv, sigmoid on the T,H,W mean)."""

    def __init__(self, channels: int, reduced: int) -> None:
        super().__init__()
        self.block = nn.Sequential(Conv3d(channels, reduced, 1), nn.ReLU(),
                                   Conv3d(reduced, channels, 1), nn.Sigmoid())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.block(x.mean(dim=(2, 3, 4), keepdim=True))


class Bottleneck(nn.Module):
    """1x1x1 -> depthwise 3x3x3 (+ SE) -> 1x1x1, BatchNorm after each; ReLU, Swish (SiLU) inside."""

    def __init__(self, dim_in: int, dim_inner: int, dim_out: int, stride: int, se_ratio: float) -> None:
        super().__init__()
        self.conv_a = Conv3d(dim_in, dim_inner, 1, bias=False)
        self.norm_a = nn.BatchNorm3d(dim_inner)
        self.act_a = nn.ReLU()
        self.conv_b = Conv3d(dim_inner, dim_inner, 3, stride=(1, stride, stride), padding=1,
                                groups=dim_inner, bias=False)
        se = SqueezeExcitation(dim_inner, round_width(dim_inner, se_ratio)) if se_ratio > 0 else nn.Identity()
        self.norm_b = nn.Sequential(nn.BatchNorm3d(dim_inner), se)
        self.act_b = nn.SiLU()
        self.conv_c = Conv3d(dim_inner, dim_out, 1, bias=False)
        self.norm_c = nn.BatchNorm3d(dim_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.act_a(self.norm_a(self.conv_a(x)))
        x = self.act_b(self.norm_b(self.conv_b(x)))
        return self.norm_c(self.conv_c(x))


class ResBlock(nn.Module):
    def __init__(self, dim_in: int, dim_inner: int, dim_out: int, stride: int, se_ratio: float) -> None:
        super().__init__()
        # PyTorchVideo: a shortcut conv when the shape changes, a shortcut norm only when the width does
        self.branch1_conv = (Conv3d(dim_in, dim_out, 1, stride=(1, stride, stride), bias=False)
                             if dim_in != dim_out or stride > 1 else None)
        self.branch1_norm = nn.BatchNorm3d(dim_out) if dim_in != dim_out else None
        self.branch2 = Bottleneck(dim_in, dim_inner, dim_out, stride, se_ratio)
        self.activation = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x
        if self.branch1_conv is not None:
            shortcut = self.branch1_conv(x)
            if self.branch1_norm is not None:
                shortcut = self.branch1_norm(shortcut)
        return self.activation(shortcut + self.branch2(x))


class ResStage(nn.Module):
    def __init__(self, depth: int, dim_in: int, dim_inner: int, dim_out: int, se_ratio: float = 0.0625) -> None:
        super().__init__()
        self.res_blocks = nn.ModuleList(
            ResBlock(dim_in if i == 0 else dim_out, dim_inner, dim_out, 2 if i == 0 else 1,
                     se_ratio if (i + 1) % 2 else 0.0)
            for i in range(depth))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.res_blocks:
            x = block(x)
        return x


class X3D(nn.Module):
    """``blocks[0]`` the stem (1/2), ``blocks[1..4]`` the stages (1/4 .. 1/32); :attr:`channels` per stage.

    ``stem_stride=1`` (the AquaStereo authors' setting) keeps the stem at full
    resolution, so the stages run at 1/2 .. 1/16; the weights are the same shapes.
    """

    def __init__(self, width_factor: float = 2.0, depth_factor: float = 5.0, bottleneck_factor: float = 2.25,
                 stem_stride: int = 2) -> None:
        super().__init__()
        stem_dim = round_width(12, width_factor)
        dims = [12]
        for _ in range(3):
            dims.append(round_width(dims[-1], 2.0))
        blocks: list[nn.Module] = [Stem(3, stem_dim, stem_stride)]
        dim_in, channels = stem_dim, []
        for base, depth in zip(dims, (1, 2, 5, 3)):
            dim_out = round_width(base, width_factor)
            blocks.append(ResStage(int(math.ceil(depth_factor * depth)), dim_in, int(bottleneck_factor * dim_out), dim_out))
            channels.append(dim_out)
            dim_in = dim_out
        self.blocks = nn.ModuleList(blocks)
        self.stem_channels = stem_dim
        self.channels = tuple(channels)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.blocks[0](x)
        out = []
        for stage in self.blocks[1:]:
            x = stage(x)
            out.append(x)
        return out


HEAD_PREFIX = "blocks.5."


def load_x3d_weights(x3d: X3D, path: str | Path) -> list[str]:
    """Strictly load PyTorchVideo X3D weights; returns the classification-head keys set aside."""
    state = read_state_dict(path, "PyTorchVideo X3D weights (X3D_L.pyth, {'model_state': ...})")
    head = sorted(k for k in state if k.startswith(HEAD_PREFIX))
    state = {k: v for k, v in state.items() if not k.startswith(HEAD_PREFIX)}
    if not state:
        raise InputError(f"{path} holds no X3D backbone keys (blocks.0 .. blocks.4)")
    load_strict(x3d, state, f"X3D backbone (width {x3d.channels})", path)
    return head
