"""The context network: RAFT-Stereo's multi-level encoder (BatchNorm), run on the left image."""

from __future__ import annotations

import torch
from torch import nn

from .layers import ResidualBlock


def _stage(in_ch: int, out_ch: int, stride: int) -> nn.Sequential:
    return nn.Sequential(ResidualBlock(in_ch, out_ch, "batch", stride), ResidualBlock(out_ch, out_ch, "batch", 1))


class ContextNet(nn.Module):
    """Hidden-state initialisations and GRU context at 1/4, 1/8, 1/16.

    Shapes: ``image: B x 3 x H x W`` -> per level ``(net, inp)``, each
    ``B x hidden x H/4/2^i x W/4/2^i`` (``levels`` levels, finest first).
    ``channels`` are the widths of the full-, 1/2- and 1/4-resolution stages.
    """

    def __init__(self, hidden: int, levels: int = 3, channels: tuple[int, int, int] = (64, 96, 128)) -> None:
        super().__init__()
        c1, c2, c3 = channels
        self.levels = levels
        self.conv1 = nn.Conv2d(3, c1, 7, padding=3)
        self.norm1 = nn.BatchNorm2d(c1)
        self.relu1 = nn.ReLU(inplace=True)
        self.layer1, self.layer2, self.layer3 = _stage(c1, c1, 1), _stage(c1, c2, 2), _stage(c2, c3, 2)
        self.layer4 = _stage(c3, c3, 2) if levels > 1 else None
        self.layer5 = _stage(c3, c3, 2) if levels > 2 else None

        def heads(with_block: bool) -> nn.ModuleList:
            return nn.ModuleList(
                nn.Sequential(ResidualBlock(c3, c3, "batch", 1), nn.Conv2d(c3, hidden, 3, padding=1)) if with_block
                else nn.Conv2d(c3, hidden, 3, padding=1) for _ in range(2))

        self.out04 = heads(True)
        self.out08 = heads(True) if levels > 1 else None
        self.out16 = heads(False) if levels > 2 else None
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, image: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        x = self.layer3(self.layer2(self.layer1(self.relu1(self.norm1(self.conv1(image))))))
        out = [tuple(f(x) for f in self.out04)]
        if self.levels > 1:
            x = self.layer4(x)
            out.append(tuple(f(x) for f in self.out08))
        if self.levels > 2:
            x = self.layer5(x)
            out.append(tuple(f(x) for f in self.out16))
        return out
