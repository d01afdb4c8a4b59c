"""``build_model(config)``: the matcher for a :class:`ModelConfig`, pretrained parts loaded from local files."""

from __future__ import annotations

import dataclasses

from torch import nn

from ...errors import InputError
from .config import ModelConfig, preset
from .dinov2 import DinoFeatures, registers_in
from .encoders import CNNFeatures, FusedEncoder, MobileNetV2Features, PerceptionVideoFeatures
from .igev import IGEVStereo
from .weights import read_state_dict


def resolve(config: ModelConfig | dict | str | None) -> ModelConfig:
    """A resolved :class:`ModelConfig` from a config, a mapping, a preset name or None (IGEV++)."""
    if config is None:
        config = ModelConfig()
    elif isinstance(config, str):
        config = preset(config)
    elif isinstance(config, dict):
        config = ModelConfig.from_dict(config)
    config = config.resolved()
    if config.variant == "aquastereo-reference":
        config = dataclasses.replace(config, dino_registers=0)  # none built: a reg4 file's are dropped
    elif config.variant != "igev" and config.dino != "none" and config.dino_registers is None:
        regs = registers_in(read_state_dict(config.dino_weights, "DINOv2 weights")) if config.dino_weights else 0
        config = dataclasses.replace(config, dino_registers=regs)
    return config


def _encoder(cfg: ModelConfig, pretrained: bool) -> nn.Module:
    w = (lambda path: path) if pretrained else (lambda path: None)
    if cfg.variant in ("igev", "stereobase"):
        if cfg.dino != "none":
            raise InputError(f"model config: the {cfg.variant} variant takes no DINOv2 (use resnet+dinov2, "
                             "vgg19+dinov2 or aquastereo)")
        return MobileNetV2Features(cfg.backbone, w(cfg.backbone_weights))
    if cfg.variant == "aquastereo-reference":
        from .reference import ReferencePerceptionEncoder

        return ReferencePerceptionEncoder(cfg.dino, cfg.feature_channels, cfg.x3d_width, cfg.x3d_depth,
                                          cfg.perception_size, cfg.perception_init_std, w(cfg.x3d_weights),
                                          w(cfg.dino_weights))
    if cfg.variant == "aquastereo":
        backbone = PerceptionVideoFeatures(cfg.x3d_width, cfg.x3d_depth, cfg.frame_order, cfg.perception_size,
                                           cfg.perception_init_std, w(cfg.x3d_weights))
    else:
        want = "resnet" if cfg.variant == "resnet+dinov2" else "vgg"
        if want not in cfg.backbone:
            raise InputError(f"model config: variant {cfg.variant} needs a {want} backbone, got {cfg.backbone!r}")
        backbone = CNNFeatures(cfg.backbone, w(cfg.backbone_weights))
    dino = None
    if cfg.dino != "none":
        dino = DinoFeatures(cfg.dino, cfg.dino_registers or 0, w(cfg.dino_weights))
    return FusedEncoder(backbone, dino, cfg.feature_channels)


def build_model(config: ModelConfig | dict | str | None = None, pretrained: bool = True) -> IGEVStereo:
    """The matcher for ``config`` (a :class:`ModelConfig`, mapping, preset name, or None for IGEV++).

    With ``pretrained`` the weights files the config names are loaded (backbone,
    DINOv2, X3D, then a full checkpoint in ``weights``); checkpoint loading
    passes ``pretrained=False`` since the checkpoint holds every tensor.
    ``model.config`` is the resolved config.
    """
    cfg = resolve(config)
    if cfg.variant == "psmnet":
        from .psmnet import PSMNet

        if cfg.dino != "none":
            raise InputError("model config: psmnet takes no DINOv2")
        model = PSMNet(cfg)
    elif cfg.variant == "stereobase":
        from .stereobase import StereoBase

        model = StereoBase(cfg, _encoder(cfg, pretrained))
    else:
        model = IGEVStereo(cfg, _encoder(cfg, pretrained))
    if pretrained and cfg.weights:
        from .foreign import load_weights_into

        load_weights_into(model, cfg.weights)
    return model


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
