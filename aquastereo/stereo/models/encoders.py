"""Feature extractors: each maps a pair to left and right features at 1/4, 1/8, 1/16, 1/32.

Interface: ``forward(left, right) -> (left_feats, right_feats)``, images
``B x 3 x H x W`` display sRGB in [0, 1] (H, W multiples of 32), each list
holding ``B x channels[i] x H/2^(i+2) x W/2^(i+2)``. Each extractor normalises
its input the way its pretrained weights expect.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .backbones import cnn_features, create_timm
from .dinov2 import DinoFeatures
from .layers import ConvBlock, UpConcat
from .x3d import KINETICS_MEAN, KINETICS_STD, X3D, load_x3d_weights


class MobileNetV2Features(nn.Module):
    """IGEV++'s extractor: timm MobileNetV2 to 1/32, then a decoder back to 1/4.

    Inputs go to the backbone in [-1, 1] as in IGEV++. With ``mobilenetv2_100``
    the channels are (48, 64, 192, 160).
    """

    def __init__(self, name: str = "mobilenetv2_100", weights: str | None = None) -> None:
        super().__init__()
        m = create_timm(name, weights)
        self.conv_stem, self.bn1 = m.conv_stem, m.bn1  # timm >= 0.9: bn1 is BatchNormAct2d (BN + ReLU6)
        blocks = list(m.blocks)
        self.stages = nn.ModuleList(nn.Sequential(*blocks[a:b]) for a, b in ((0, 1), (1, 2), (2, 3), (3, 5), (5, 6)))
        c = [self._width(s) for s in self.stages]  # 1/2, 1/4, 1/8, 1/16, 1/32
        self.up16, self.up8, self.up4 = UpConcat(c[4], c[3]), UpConcat(2 * c[3], c[2]), UpConcat(2 * c[2], c[1])
        self.conv4 = ConvBlock(2 * c[1], 2 * c[1], 3, 1, 1)
        self.channels = (2 * c[1], 2 * c[2], 2 * c[3], c[4])

    @staticmethod
    def _width(stage: nn.Sequential) -> int:
        convs = [m for m in stage.modules() if isinstance(m, nn.Conv2d)]
        return convs[-1].out_channels

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        x = self.bn1(self.conv_stem(torch.cat([left, right], 0) * 2 - 1))
        x2 = self.stages[0](x)
        x4 = self.stages[1](x2)
        x8 = self.stages[2](x4)
        x16 = self.stages[3](x8)
        x32 = self.stages[4](x16)
        x16 = self.up16(x32, x16)
        x8 = self.up8(x16, x8)
        x4 = self.conv4(self.up4(x8, x4))
        feats = [x4, x8, x16, x32]
        return [f.chunk(2, 0)[0] for f in feats], [f.chunk(2, 0)[1] for f in feats]


class CNNFeatures(nn.Module):
    """A timm ResNet or VGG on both views (shared weights), ImageNet-normalised input."""

    def __init__(self, name: str, weights: str | None = None) -> None:
        super().__init__()
        self.net = cnn_features(name, weights)
        self.channels = self.net.channels
        self.register_buffer("mean", torch.tensor((0.485, 0.456, 0.406)).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor((0.229, 0.224, 0.225)).view(1, 3, 1, 1), persistent=False)

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        feats = self.net((torch.cat([left, right], 0) - self.mean) / self.std)
        return [f.chunk(2, 0)[0] for f in feats], [f.chunk(2, 0)[1] for f in feats]


def resize_perception(frames: torch.Tensor, batch: int, size: tuple[int, int]) -> torch.Tensor:
    """Learnable perception frames ``1 x 3 x T x h x w`` at ``size`` (bilinear per frame): ``batch x 3 x T x H x W``."""
    p = frames[0].transpose(0, 1)  # T x 3 x h x w
    if tuple(p.shape[-2:]) != tuple(size):
        p = F.interpolate(p, size=tuple(size), mode="bilinear", align_corners=False)
    return p.transpose(0, 1).unsqueeze(0).expand(batch, -1, -1, -1, -1)


class PerceptionVideoFeatures(nn.Module):
    """The perception-enhanced video encoder: X3D over two learnable frames and the pair.

    ``frame_order="paper"`` stacks [P1, L, R, P2]; ``"reference"`` stacks
    [L, P1, P2, R] (the authors' code). In both the left and right features
    are those of frames 1 and 2: the views themselves in the paper's order, the
    perception slots in the reference's. The perception frames are parameters
    (``1 x 3 x 2 x h x w``, in the backbone's normalised units, small random
    init), resized bilinearly to the input.
    """

    def __init__(self, width: float = 2.0, depth: float = 5.0, frame_order: str = "paper",
                 perception_size: tuple[int, int] = (512, 512), init_std: float = 0.02,
                 weights: str | None = None) -> None:
        super().__init__()
        self.x3d = X3D(width, depth)
        if weights:
            load_x3d_weights(self.x3d, weights)
        self.frame_order = frame_order
        self.perception_frames = nn.Parameter(torch.randn(1, 3, 2, *perception_size) * init_std)
        self.channels = self.x3d.channels
        self.register_buffer("mean", torch.tensor(KINETICS_MEAN).view(1, 3, 1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(KINETICS_STD).view(1, 3, 1, 1, 1), persistent=False)

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        views = (torch.stack([left, right], 2) - self.mean) / self.std  # B x 3 x 2 x H x W
        p = resize_perception(self.perception_frames, left.shape[0], left.shape[-2:]).to(views.dtype)
        if self.frame_order == "paper":
            frames = torch.cat([p[:, :, :1], views, p[:, :, 1:]], 2)
        else:
            frames = torch.cat([views[:, :, :1], p, views[:, :, 1:]], 2)
        feats = self.x3d(frames)
        return [f[:, :, 1] for f in feats], [f[:, :, 2] for f in feats]


class FusedEncoder(nn.Module):
    """Backbone features fused with frozen DINOv2 semantics: ``g([f; F_sem])``, g a 1x1 conv per scale.

    Without DINOv2 the 1x1 projection alone maps the backbone's channels to
    ``channels`` (the matcher's expected layout).
    """

    def __init__(self, backbone: nn.Module, dino: DinoFeatures | None, channels: tuple[int, ...]) -> None:
        super().__init__()
        self.backbone, self.dino = backbone, dino
        extra = dino.channels if dino is not None else 0
        self.fuse = nn.ModuleList(nn.Conv2d(c + extra, out, 1) for c, out in zip(backbone.channels, channels))
        self.channels = tuple(channels)

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        fl, fr = self.backbone(left, right)
        sem = self.dino(torch.cat([left, right], 0)) if self.dino is not None else None
        out_l, out_r = [], []
        for g, a, b in zip(self.fuse, fl, fr):
            x = torch.cat([a, b], 0)
            if sem is not None:
                s = F.interpolate(sem, size=x.shape[-2:], mode="bilinear", align_corners=False).to(x.dtype)
                x = torch.cat([x, s], 1)
            y = g(x)
            out_l.append(y.chunk(2, 0)[0])
            out_r.append(y.chunk(2, 0)[1])
        return out_l, out_r
