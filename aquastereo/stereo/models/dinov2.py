"""DINOv2 ViT-S/14 or ViT-B/14 (timm's architecture), frozen, as a dense semantic feature map.

Weights come from a local file: Meta's release (``dinov2_vits14_pretrain.pth``,
``*_reg4_pretrain.pth``: keys ``mask_token``, ``register_tokens``, ...) or
timm's (``model.safetensors``); Meta's keys are converted by timm's own
checkpoint filter, then loaded with strict key matching.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ...errors import InputError
from ...compat import import_timm
from .weights import load_strict, read_state_dict

_TIMM_NAMES = {"vits14": "vit_small_patch14_dinov2", "vitb14": "vit_base_patch14_dinov2"}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def registers_in(state: dict[str, torch.Tensor]) -> int:
    """How many register tokens a DINOv2 state dict (Meta's or timm's keys) carries."""
    for key in ("register_tokens", "reg_token"):
        if key in state:
            return int(state[key].shape[1])
    return 0


def create_vit(kind: str, registers: int = 0) -> nn.Module:
    """The DINOv2 ViT (random weights). ``kind``: vits14, vitb14 or tiny (2 blocks of 32 channels, for tests)."""
    timm = import_timm()
    reg = dict(reg_tokens=registers, no_embed_class=True) if registers else {}
    common = dict(img_size=518, num_classes=0, dynamic_img_size=True, **reg)
    if kind == "tiny":
        from timm.models.vision_transformer import VisionTransformer

        return VisionTransformer(patch_size=14, embed_dim=32, depth=2, num_heads=2, init_values=1e-5, **common)
    if kind not in _TIMM_NAMES:
        raise InputError(f"unknown DINOv2 kind {kind!r}: use vits14, vitb14 or tiny")
    return timm.create_model(_TIMM_NAMES[kind], pretrained=False, **common)


def load_dino_weights(vit: nn.Module, path: str | Path, drop_registers: bool = False) -> list[str]:
    """Strictly load Meta's or timm's DINOv2 weights from ``path`` into ``vit``.

    The file's register tokens must match the ViT's (``dino_registers``), or
    with ``drop_registers`` (the authors' reference encoder, which builds none)
    are set aside; returns the keys set aside.
    """
    from timm.models.vision_transformer import checkpoint_filter_fn

    what = "DINOv2 ViT weights (Meta's dinov2_vit*14*_pretrain.pth or timm's safetensors)"
    state = read_state_dict(path, what)
    found, want = registers_in(state), int(getattr(vit, "num_reg_tokens", 0) or 0)
    dropped = []
    if drop_registers and found:
        dropped = [k for k in ("register_tokens", "reg_token") if k in state]
        state = {k: v for k, v in state.items() if k not in dropped}
        found = 0
    if found != want:
        holds = f"{found} register tokens (a *_reg{found}_pretrain file)" if found else "no register tokens"
        raise InputError(f"{path} holds DINOv2 with {holds}, but the model config asks for dino_registers {want}: "
                         f"set dino_registers: {found}, or leave it out to read it from the file")
    try:
        state = checkpoint_filter_fn(state, vit)
    except Exception as exc:  # the filter indexes keys a foreign file may lack
        raise InputError(f"{path} does not look like DINOv2 weights: {type(exc).__name__}: {exc}") from None
    load_strict(vit, state, "DINOv2 ViT", path)
    return dropped


class DinoFeatures(nn.Module):
    """Frozen DINOv2 patch tokens as a map at 1/14 of the input.

    Shapes: ``B x 3 x H x W`` display sRGB in [0, 1] -> ``B x D x h x w`` with
    ``h, w = round(H / 14), round(W / 14)`` (the image is ImageNet-normalised
    and resized to ``14h x 14w`` first). Always in eval mode, no gradients.
    """

    def __init__(self, kind: str, registers: int = 0, weights: str | None = None) -> None:
        super().__init__()
        self.vit = create_vit(kind, registers)
        if weights:
            load_dino_weights(self.vit, weights)
        for p in self.vit.parameters():
            p.requires_grad_(False)
        self.channels = int(self.vit.embed_dim)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.vit.eval()

    def train(self, mode: bool = True) -> "DinoFeatures":
        super().train(mode)
        self.vit.eval()  # frozen: dropout/drop-path stay off whatever the parent does
        return self

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        h, w = max(1, round(image.shape[-2] / 14)), max(1, round(image.shape[-1] / 14))
        with torch.no_grad():
            x = (image - self.mean) / self.std
            x = F.interpolate(x, size=(14 * h, 14 * w), mode="bilinear", align_corners=False)
            tokens = self.vit.forward_features(x)[:, self.vit.num_prefix_tokens:]
        return tokens.transpose(1, 2).reshape(image.shape[0], -1, h, w).float()
