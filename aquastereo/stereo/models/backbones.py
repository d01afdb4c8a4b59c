"""2D CNN backbones from timm, as four feature maps at 1/4, 1/8, 1/16, 1/32.

Models are always built with ``pretrained=False``; pretrained weights come
only from a local file (:func:`~.weights.read_state_dict`), loaded strictly
into timm's own module names.
"""

from __future__ import annotations

import torch
from torch import nn

from ...errors import InputError
from ...compat import import_timm
from .weights import load_strict, read_state_dict


def create_timm(name: str, weights: str | None = None) -> nn.Module:
    """A timm model by name, randomly initialised or strictly loaded from ``weights``."""
    timm = import_timm()
    if not timm.is_model(name):
        raise InputError(f"unknown timm model {name!r}")
    model = timm.create_model(name, pretrained=False)
    if weights:
        load_strict(model, read_state_dict(weights, f"timm {name} weights"), f"timm model {name}", weights)
    return model


class ResNetFeatures(nn.Module):
    """timm ResNet stages 1-4. Shapes: ``B x 3 x H x W`` -> four maps at 1/4 .. 1/32 with :attr:`channels`."""

    def __init__(self, name: str, weights: str | None = None) -> None:
        super().__init__()
        m = create_timm(name, weights)
        self.conv1, self.bn1, self.act1, self.maxpool = m.conv1, m.bn1, m.act1, m.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = m.layer1, m.layer2, m.layer3, m.layer4
        self.channels = tuple(info["num_chs"] for info in m.feature_info[1:5])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.maxpool(self.act1(self.bn1(self.conv1(x))))
        out = []
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            out.append(x)
        return out


class VGGFeatures(nn.Module):
    """A VGG's convolutional part with timm's (and torchvision's) layer indices.

    Built from timm's layer table, without the 4096-wide classifier (which
    timm's VGG always allocates); weights load strictly into ``features.*``,
    and a file's classifier keys are ignored. Outputs: before pools 3, 4, 5
    (1/4, 1/8, 1/16) and after pool 5 (1/32).
    """

    def __init__(self, name: str, weights: str | None = None) -> None:
        super().__init__()
        import_timm()
        from timm.models.vgg import cfgs

        base = name.removesuffix("_bn")
        if base not in cfgs:
            raise InputError(f"unknown VGG {name!r}: use one of {', '.join(sorted(cfgs))} (optionally _bn)")
        layers: list[nn.Module] = []
        prev = 3
        for v in cfgs[base]:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers.append(nn.Conv2d(prev, v, 3, padding=1))
                if name.endswith("_bn"):
                    layers.append(nn.BatchNorm2d(v))
                layers.append(nn.ReLU(inplace=True))
                prev = v
        self.features = nn.Sequential(*layers)
        widths = [v for v in cfgs[base] if v != "M"]
        pools = [i for i, v in enumerate(cfgs[base]) if v == "M"]
        # the width before each pool: the last conv before it in the table
        before = [[v for v in cfgs[base][:p] if v != "M"][-1] for p in pools]
        self.channels = (before[2], before[3], before[4], widths[-1])
        if weights:
            state = read_state_dict(weights, f"{name} weights")
            state = {k: v for k, v in state.items() if k.startswith("features.")}
            load_strict(self, state, f"{name} convolutional layers", weights)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out, pools = [], 0
        for layer in self.features:
            if isinstance(layer, nn.MaxPool2d):
                pools += 1
                if pools >= 3:
                    out.append(x)
            x = layer(x)
        out.append(x)
        return out


def cnn_features(name: str, weights: str | None = None) -> nn.Module:
    if name.startswith("vgg"):
        return VGGFeatures(name, weights)
    if "resnet" in name:
        return ResNetFeatures(name, weights)
    raise InputError(f"backbone {name!r} is not supported here: use a timm resnet* or vgg* name")
