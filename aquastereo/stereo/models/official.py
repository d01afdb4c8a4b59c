"""Official IGEV++ weights (gangweix/IGEV-plusplus releases) in the ``igev`` preset.

The preset is the official model, layer for layer (14,528,290 parameters in
474 tensors); only the module names differ. The official state dict has 737
keys: 717 map one-to-one onto ours by the renaming rules below, and 20 are
aliases, because the official ``ResidualBlock`` of the context network
registers its shortcut BatchNorm twice (``norm3`` and ``downsample.1``, the
same tensors). Released files are saved from ``DataParallel`` (``module.``
prefixes) with ``torch.save(model.state_dict())``; they are read with
``torch.load(weights_only=True)``.

Input range: the official network takes RGB in 0..255 and normalises it to
``2 x / 255 - 1`` inside; ours takes 0..1 and applies ``2 x - 1``, the same
transform. Feed converted weights 0..1 images.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from ...errors import InputError

# (pattern, replacement), applied in this order with re.sub to each key (after "module." is stripped).
_HOURGLASS = r"^(cost_agg\.\d)\."
RULES: tuple[tuple[str, str], ...] = (
    # feature network: timm MobileNetV2 blocks and the upsampling decoder
    (r"^feature\.block(\d)\.", r"encoder.stages.\1."),
    (r"^feature\.deconv32_16\.", "encoder.up16."),
    (r"^feature\.deconv16_8\.", "encoder.up8."),
    (r"^feature\.deconv8_4\.", "encoder.up4."),
    (r"^feature\.", "encoder."),
    # the two convolutions of an upsample-and-concatenate block
    (r"^(encoder\.up(?:16|8|4)|spx_2|spx_2_gru)\.conv1\.", r"\1.up."),
    (r"^(encoder\.up(?:16|8|4)|spx_2|spx_2_gru)\.conv2\.", r"\1.fuse."),
    (r"^(spx|spx_gru)\.0\.", r"\1."),
    # per-interval patch convolutions (interval 1 has none: our index 0 is an identity)
    (r"^patch0\.", "patch.1."),
    (r"^patch1\.", "patch.2."),
    # the three hourglass aggregators
    (r"^cost_agg(\d)\.", r"cost_agg.\1."),
    (_HOURGLASS + r"conv([123])_up\.", r"\1.up\2."),
    (_HOURGLASS + r"conv([123])\.", r"\1.down\2."),
    (_HOURGLASS + r"agg_0\.", r"\1.merge2."),
    (_HOURGLASS + r"agg_1\.", r"\1.merge1."),
    (_HOURGLASS + r"feature_att_up_16\.feat_att\.", r"\1.att2_up.gate."),
    (_HOURGLASS + r"feature_att_up_8\.feat_att\.", r"\1.att1_up.gate."),
    (_HOURGLASS + r"feature_att_4\.feat_att\.", r"\1.att0.gate."),
    (_HOURGLASS + r"feature_att_8\.feat_att\.", r"\1.att1.gate."),
    (_HOURGLASS + r"feature_att_16\.feat_att\.", r"\1.att2.gate."),
    (_HOURGLASS + r"feature_att_32\.feat_att\.", r"\1.att3.gate."),
    # context network
    (r"^cnet\.outputs(04|08|16)\.", r"cnet.out\1."),
    (r"\.downsample\.", ".shortcut."),
    (r"^context_zqr_convs\.", "context_zqr."),
    # the GRU update block
    (r"^update_block\.", "update."),
    (r"^update\.geo_encoder(\d)\.convg1\.", r"update.geo_encoders.\1.0."),
    (r"^update\.geo_encoder(\d)\.convg2\.", r"update.geo_encoders.\1.2."),
    (r"^update\.disp_head\.conv1\.", "update.disp_head.0."),
    (r"^update\.disp_head\.conv2\.", "update.disp_head.2."),
    (r"^update\.mask_feat_4\.", "update.mask_feat."),
)
_COMPILED = tuple((re.compile(p), r) for p, r in RULES)
_ALIAS = re.compile(r"^cnet\.(.*)\.norm3\.(.*)$")
# Keys only the official layout has: how a file is recognised.
SIGNATURE = ("feature.conv_stem.weight", "update_block.mask_feat_4.0.weight", "cost_agg0.conv1.0.conv.weight")


def strip_module(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}


def looks_official(state: dict[str, torch.Tensor]) -> bool:
    keys = set(strip_module(state))
    return any(k in keys for k in SIGNATURE)


def official_key(key: str) -> str | None:
    """Our name for an official key, or None for an alias of another key."""
    if key.startswith("module."):
        key = key[len("module."):]
    if _ALIAS.match(key):
        return None
    for pattern, replacement in _COMPILED:
        key = pattern.sub(replacement, key)
    return key


def convert_official(state: dict[str, torch.Tensor], path: str | Path = "weights") -> dict[str, torch.Tensor]:
    """An official IGEV++ state dict renamed for the ``igev`` preset (aliases checked, then dropped)."""
    state = strip_module(state)
    out: dict[str, torch.Tensor] = {}
    source: dict[str, str] = {}
    for key, value in state.items():
        alias = _ALIAS.match(key)
        if alias:
            twin = f"cnet.{alias.group(1)}.downsample.1.{alias.group(2)}"
            if twin in state and not torch.equal(state[twin], value):
                raise InputError(f"{path}: {key} should equal {twin} (the same BatchNorm in the official model)")
            continue
        new = official_key(key)
        if new in out:
            raise InputError(f"{path}: {source[new]} and {key} both map to {new}")
        out[new], source[new] = value, key
    return out


