"""The AquaStereo authors' released model: the ``aquastereo-reference`` presets, and their checkpoints.

The released checkpoints (``AquaStereo_vits_best.pth``, ``AquaStereo_vitb_best.pth``,
qz-wei/AquaStereo) are IGEV++ (the official network, layer for layer: the
``igev`` preset) with its MobileNetV2 extractor replaced by the encoder below.
It was written from the authors' code (``core/AquaStereo.py`` and
``core/change3d/encoder.py`` at commit 6091725); none of that code is used or
shipped here. It differs from the paper's description, which the
``aquastereo`` preset follows (:class:`.encoders.PerceptionVideoFeatures` +
:class:`.encoders.FusedEncoder`). Each difference is tagged where it is made:

* **REF-STRIDE.** The X3D stem has stride 1, so the four stages run at 1/2 to
  1/16 (paper preset: PyTorchVideo's stride 2, stages at 1/4 to 1/32). A 1x1
  convolution without bias lifts each stage to the matcher's width, then a
  3x3 stride-2 convolution (with bias) brings it to 1/4 to 1/32.
* **REF-DINO.** DINOv2 enters once, after the stem: ``|proj(D_L) - proj(D_R)|``
  (``proj`` a 1x1 convolution to the stem's 24 channels, ``D`` the patch tokens
  resized to the stem's size) is added to the middle frame. After each later
  X3D block ``fc(|frame_0 - frame_3|)`` (1x1 convolution without bias, ReLU)
  is added to the middle frame. The paper's ``g([f; F_sem])`` per scale is not
  used.
* **REF-FRAMES.** The clip is [L, P1, P2, R]; both views' features are read
  from slots 1 and 2 (the two perception slots), the middle frame is slot 2.
* **REF-INPUT.** X3D and DINOv2 see the matcher's ``2x - 1`` input (no Kinetics,
  no ImageNet normalisation); the perception frames live in those units.
  DINOv2 is built without register tokens: the authors load
  ``*_reg4_pretrain.pth`` files with ``strict=False``, which drops them; here
  they are dropped by name and reported. The image goes to DINOv2 resized
  (bilinear) to the next multiples of 14, at most 1232 px a side, and the
  positional embedding is interpolated as DINOv2's own code does (bicubic with
  its +0.1 offset, no antialiasing; timm's ``dynamic_img_size`` antialiases).
* **REF-UNUSED.** Their module holds weights its forward never uses: the X3D
  classification head (``encoder.x3d.blocks.5.*``, 1.79 M parameters), the
  ``fc`` of block 0 (block 0 takes DINOv2 instead) and DINOv2's
  ``mask_token`` (masked pretraining only). They are not built; importing a
  checkpoint drops them and prints their names.
* **REF-PRECISION.** Their ``_process_dino_frame`` runs under CUDA fp16
  autocast even in a float32 evaluation. Here DINOv2 runs in the model's
  precision (float32 unless ``--amp``), so on a GPU the features differ from
  theirs by fp16 rounding.

Parameters: 41,137,858 with ViT-S/14 (the authors' module: 42,926,962; the
difference is REF-UNUSED), with ViT-B/14 105,670,594 (theirs 107,460,082).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ...errors import InputError
from .dinov2 import create_vit, load_dino_weights
from .encoders import resize_perception
from .official import convert_official, looks_official, official_key, strip_module
from .x3d import X3D, load_x3d_weights

#: The widest side DINOv2 is given (the authors' ``get_resize_keep_aspect_ratio`` limit).
DINO_MAX_SIDE = 1232
#: The authors' module names for the parts that are theirs alone (everything else is official IGEV++).
_THEIRS = ("encoder.", "conv1x1_layers.", "down_convs.")
#: Keys their forward never uses (REF-UNUSED): dropped on import.
_UNUSED = re.compile(r"^encoder\.(x3d\.blocks\.5\.|fc\.0\.|dvt_vitb14\.0\.mask_token$)")
SIGNATURE = ("encoder.dvt_vitb14.0.cls_token", "conv1x1_layers.0.weight")
#: What to do with an authors' release file given where something else was expected.
USE_REFERENCE = "use aquastereo-reference (ViT-S) or aquastereo-reference-vitb (each a preset and an import-weights kind)"
#: DINOv2 embedding width -> our dino kind and the matching preset.
_VIT_BY_WIDTH = {384: ("vits14", "aquastereo-reference"), 768: ("vitb14", "aquastereo-reference-vitb")}


def dino_input_size(h: int, w: int, patch: int = 14, max_side: int = DINO_MAX_SIDE) -> tuple[int, int]:
    """Where the authors resize an ``h x w`` image for DINOv2 (REF-INPUT): next multiples of
    ``patch``; a side over ``max_side`` is set to it and the other scaled to keep the aspect."""
    def up(x: float) -> int:
        return int(math.ceil(x / patch) * patch)

    rh, rw = up(h), up(w)
    if rh > max_side or rw > max_side:
        if rh > rw:
            rh, rw = max_side, up(rw * max_side / rh)
        else:
            rh, rw = up(rh * max_side / rw), max_side
    return rh, rw


def dinov2_pos_embed(pos_embed: torch.Tensor, h: int, w: int, offset: float = 0.1) -> torch.Tensor:
    """The class + patch positional embedding for an ``h x w`` token grid, interpolated as
    DINOv2's own ``interpolate_pos_encoding`` does: bicubic by the scale ``(n + offset) / M``
    (M the trained grid side), no antialiasing; unchanged for the trained square grid."""
    m = int(round(math.sqrt(pos_embed.shape[1] - 1)))
    if h == w == m:
        return pos_embed
    pos = pos_embed.float()
    grid = pos[:, 1:].reshape(1, m, m, -1).permute(0, 3, 1, 2)
    grid = F.interpolate(grid, scale_factor=((h + offset) / m, (w + offset) / m), mode="bicubic", antialias=False)
    if tuple(grid.shape[-2:]) != (h, w):
        raise RuntimeError(f"positional embedding resized to {tuple(grid.shape[-2:])}, expected {(h, w)}")
    grid = grid.permute(0, 2, 3, 1).reshape(1, h * w, -1)
    return torch.cat([pos[:, :1], grid], 1).to(pos_embed.dtype)


class ReferencePerceptionEncoder(nn.Module):
    """The authors' encoder (see the module notes): ``forward(left, right)`` -> features at 1/4..1/32.

    Images ``B x 3 x H x W`` in [0, 1]; outputs per view ``channels[i]`` maps at
    ``H / 2^(i+2)``. ``dino`` is vits14, vitb14 or tiny (tests).
    """

    def __init__(self, dino: str = "vits14", channels: tuple[int, ...] = (48, 64, 192, 160),
                 width: float = 2.0, depth: float = 5.0, perception_size: tuple[int, int] = (512, 512),
                 init_std: float = 0.02, x3d_weights: str | None = None, dino_weights: str | None = None) -> None:
        super().__init__()
        self.x3d = X3D(width, depth, stem_stride=1)  # REF-STRIDE
        if x3d_weights:
            load_x3d_weights(self.x3d, x3d_weights)
        self.perception_frames = nn.Parameter(torch.randn(1, 3, 2, *perception_size) * init_std)
        self.vit = create_vit(dino, 0)  # REF-INPUT: no register tokens
        if dino_weights:
            load_dino_weights(self.vit, dino_weights, drop_registers=True)
        for p in self.vit.parameters():
            p.requires_grad_(False)
        self.vit.eval()
        stem = self.x3d.stem_channels
        self.dino_proj = nn.Conv2d(int(self.vit.embed_dim), stem, 1)  # REF-DINO
        self.diff_fc = nn.ModuleList(nn.Sequential(nn.Conv2d(c, c, 1, bias=False), nn.ReLU())
                                     for c in self.x3d.channels)  # blocks 1..4; block 0's is REF-UNUSED
        self.lift = nn.ModuleList(nn.Conv2d(c, out, 1, bias=False) for c, out in zip(self.x3d.channels, channels))
        self.down = nn.ModuleList(nn.Conv2d(out, out, 3, 2, 1) for out in channels)  # REF-STRIDE
        self.channels = tuple(channels)

    def train(self, mode: bool = True) -> "ReferencePerceptionEncoder":
        super().train(mode)
        self.vit.eval()  # frozen, as in their code (dvt_vitb14.eval() on every forward)
        return self

    def semantics(self, views: torch.Tensor) -> torch.Tensor:
        """DINOv2 patch tokens of ``views`` (in [-1, 1], REF-INPUT) as maps on their token grid."""
        n, _, h, w = views.shape
        rh, rw = dino_input_size(h, w)
        vit = self.vit
        with torch.no_grad():
            x = F.interpolate(views, size=(rh, rw), mode="bilinear", align_corners=False)
            t = vit.patch_embed(x)  # n x h/14 x w/14 x D (timm's dynamic-size layout)
            gh, gw = t.shape[1:3]
            t = torch.cat([vit.cls_token.expand(n, -1, -1).to(t.dtype), t.reshape(n, gh * gw, -1)], 1)
            t = t + dinov2_pos_embed(vit.pos_embed, gh, gw).to(t.dtype)
            t = vit.norm(vit.blocks(t))[:, 1:]
            return t.transpose(1, 2).reshape(n, -1, gh, gw)

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        b = left.shape[0]
        views = torch.cat([left, right], 0) * 2 - 1  # REF-INPUT: the matcher's input, unnormalised
        p = resize_perception(self.perception_frames, b, left.shape[-2:]).to(views.dtype)
        x = torch.cat([views[:b].unsqueeze(2), p, views[b:].unsqueeze(2)], 2)  # REF-FRAMES: [L, P1, P2, R]
        mid = x.shape[2] // 2
        out_l, out_r = [], []
        for i, block in enumerate(self.x3d.blocks):
            x = block(x)
            if i == 0:  # REF-DINO: semantics once, the views' difference after the stem
                # The authors resize the tokens to the stem's size, then project; a 1x1 convolution commutes
                # with bilinear resizing (its weights sum to 1), so projecting first is the same map, at a
                # 16x smaller cost (24 channels resized instead of 384 or 768).
                sem = self.dino_proj(self.semantics(views).to(x.dtype))
                sem = F.interpolate(sem, size=x.shape[-2:], mode="bilinear", align_corners=False)
                add = (sem[:b] - sem[b:]).abs()
            else:
                add = self.diff_fc[i - 1]((x[:, :, 0] - x[:, :, -1]).abs())
            x = torch.cat([x[:, :, :mid], (x[:, :, mid] + add).unsqueeze(2), x[:, :, mid + 1:]], 2)
            if i:
                f = self.down[i - 1](self.lift[i - 1](torch.cat([x[:, :, 1], x[:, :, 2]], 0)))  # REF-FRAMES
                out_l.append(f[:b])
                out_r.append(f[b:])
        return out_l, out_r


# --- the authors' checkpoints ------------------------------------------------------------------

def looks_reference(state: dict[str, torch.Tensor]) -> bool:
    keys = set(strip_module(state))
    return all(k in keys for k in SIGNATURE)


def looks_paper_preset(state: dict[str, torch.Tensor]) -> bool:
    """An AquaStereo checkpoint of the paper-faithful ``aquastereo`` preset (our own layout)."""
    return any(k.startswith("encoder.backbone.x3d.") for k in state) and any(k.startswith("encoder.fuse.") for k in state)


def vit_of(state: dict[str, torch.Tensor]) -> tuple[str, str]:
    """(dino kind, preset) of an authors' checkpoint, from its DINOv2 width."""
    width = int(strip_module(state)["encoder.dvt_vitb14.0.cls_token"].shape[-1])
    if width not in _VIT_BY_WIDTH:
        raise InputError(f"the checkpoint's DINOv2 is {width} wide: only ViT-S/14 (384) and ViT-B/14 (768) "
                         "are released")
    return _VIT_BY_WIDTH[width]


def reference_key(key: str) -> str | None:
    """Our name for an authors' key; None for REF-UNUSED keys and the context network's norm3 aliases."""
    if key.startswith("module."):
        key = key[len("module."):]
    if _UNUSED.match(key):
        return None
    if not key.startswith(_THEIRS):
        return official_key(key)
    if key.startswith("conv1x1_layers."):
        return "encoder.lift." + key[len("conv1x1_layers."):]
    if key.startswith("down_convs."):
        return "encoder.down." + key[len("down_convs."):]
    rest = key[len("encoder."):]
    if rest.startswith("dvt_vitb14.0."):
        return "encoder.vit." + rest[len("dvt_vitb14.0."):]
    if rest.startswith("dino_proj.0."):
        return "encoder.dino_proj." + rest[len("dino_proj.0."):]
    m = re.match(r"^fc\.(\d)\.(.*)$", rest)
    if m:
        return f"encoder.diff_fc.{int(m.group(1)) - 1}.{m.group(2)}"
    return "encoder." + rest  # x3d.blocks.0-4.*, perception_frames


def convert_reference(state: dict[str, torch.Tensor], path: str | Path = "weights"
                      ) -> tuple[dict[str, torch.Tensor], list[str]]:
    """An authors' state dict renamed for the ``aquastereo-reference`` presets, and the REF-UNUSED keys dropped.

    The IGEV++ context network's ``norm3`` aliases are dropped too (checked
    equal to their twins, as for official IGEV++ files) and not listed.
    """
    state = strip_module(state)
    if not looks_reference(state):
        raise InputError(f"{path} is not an AquaStereo release (qz-wei/AquaStereo): it lacks "
                         f"{', '.join(k for k in SIGNATURE if k not in state)}")
    dropped = sorted(k for k in state if _UNUSED.match(k))
    out = {reference_key(k): v for k, v in state.items() if k.startswith(_THEIRS) and not _UNUSED.match(k)}
    body = convert_official({k: v for k, v in state.items() if not k.startswith(_THEIRS)}, path)
    clash = set(out) & set(body)
    if clash:
        raise InputError(f"{path}: keys map twice: {', '.join(sorted(clash)[:3])}")
    return {**out, **body}, dropped


def describe_mismatch(state: dict[str, torch.Tensor], path: str | Path, asked: str) -> str | None:
    """Why ``state`` is not an authors' checkpoint for preset ``asked``, or None when it is."""
    state = strip_module(state)
    if looks_reference(state):
        kind, preset = vit_of(state)
        if preset != asked:
            return (f"{path} holds the authors' model with DINOv2 {kind} but {asked} is "
                    f"{'ViT-B/14' if asked.endswith('vitb') else 'ViT-S/14'}: use {preset}")
        return None
    if looks_paper_preset(state):
        return (f"{path} looks like a checkpoint of the paper-faithful 'aquastereo' preset (encoder.backbone.x3d.*, "
                "encoder.fuse.*), not the authors' release: it needs no import, use it as it is")
    if looks_official(state):
        return f"{path} is an official IGEV++ file, not an AquaStereo release: use import-weights igev++"
    return (f"{path} is not an AquaStereo release (qz-wei/AquaStereo): none of {', '.join(SIGNATURE)} "
            f"is in it (first keys: {', '.join(sorted(state)[:3])})")


