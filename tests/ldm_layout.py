"""Write a diffusers Stable Diffusion folder as one checkpoint in the original (LDM) layout.

Only for tests: it lets the single-file loading path (diffusers' ``from_single_file``)
be tested offline with the tiny random weights. The naming follows the original
layout that diffusers' own converters read (``DIFFUSERS_TO_LDM_MAPPING`` for the
fixed layers); this is the reverse direction, for the block types the tiny model uses.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import torch

_RESNET = (("norm1", "in_layers.0"), ("conv1", "in_layers.2"), ("norm2", "out_layers.0"), ("conv2", "out_layers.3"),
           ("time_emb_proj", "emb_layers.1"), ("conv_shortcut", "skip_connection"))
_VAE_ATTN = (("group_norm", "norm"), ("to_q", "q"), ("to_k", "k"), ("to_v", "v"), ("to_out.0", "proj_out"))


def _resnet(rest: str, table=_RESNET) -> str:
    for new, old in table:
        if rest.startswith(new + "."):
            return old + rest[len(new):]
    return rest


def unet_to_ldm(state: dict, config: dict) -> dict:
    from diffusers.loaders.single_file_utils import DIFFUSERS_TO_LDM_MAPPING

    fixed = DIFFUSERS_TO_LDM_MAPPING["unet"]["layers"]
    per = config["layers_per_block"] + 1
    with_attn = {i for i, t in enumerate(config["up_block_types"]) if "CrossAttn" in t}
    out = {}
    for k, v in state.items():
        if k in fixed:
            new = fixed[k]
        elif m := re.match(r"down_blocks\.(\d+)\.resnets\.(\d+)\.(.*)", k):
            new = f"input_blocks.{1 + int(m[1]) * per + int(m[2])}.0.{_resnet(m[3])}"
        elif m := re.match(r"down_blocks\.(\d+)\.attentions\.(\d+)\.(.*)", k):
            new = f"input_blocks.{1 + int(m[1]) * per + int(m[2])}.1.{m[3]}"
        elif m := re.match(r"down_blocks\.(\d+)\.downsamplers\.0\.conv\.(.*)", k):
            new = f"input_blocks.{(int(m[1]) + 1) * per}.0.op.{m[2]}"
        elif m := re.match(r"mid_block\.resnets\.(\d+)\.(.*)", k):
            new = f"middle_block.{2 * int(m[1])}.{_resnet(m[2])}"
        elif m := re.match(r"mid_block\.attentions\.0\.(.*)", k):
            new = f"middle_block.1.{m[1]}"
        elif m := re.match(r"up_blocks\.(\d+)\.resnets\.(\d+)\.(.*)", k):
            new = f"output_blocks.{int(m[1]) * per + int(m[2])}.0.{_resnet(m[3])}"
        elif m := re.match(r"up_blocks\.(\d+)\.attentions\.(\d+)\.(.*)", k):
            new = f"output_blocks.{int(m[1]) * per + int(m[2])}.1.{m[3]}"
        elif m := re.match(r"up_blocks\.(\d+)\.upsamplers\.0\.conv\.(.*)", k):
            b = int(m[1])
            new = f"output_blocks.{b * per + per - 1}.{2 if b in with_attn else 1}.conv.{m[2]}"
        else:
            raise KeyError(f"no original name for UNet key {k}")
        out["model.diffusion_model." + new] = v
    return out


def vae_to_ldm(state: dict, config: dict) -> dict:
    from diffusers.loaders.single_file_utils import DIFFUSERS_TO_LDM_MAPPING

    fixed = DIFFUSERS_TO_LDM_MAPPING["vae"]
    n_up = len(config["up_block_types"])
    vae_resnet = (("conv_shortcut", "nin_shortcut"),)
    out = {}
    for k, v in state.items():
        if k in fixed:
            new = fixed[k]
        elif m := re.match(r"encoder\.down_blocks\.(\d+)\.resnets\.(\d+)\.(.*)", k):
            new = f"encoder.down.{m[1]}.block.{m[2]}.{_resnet(m[3], vae_resnet)}"
        elif m := re.match(r"encoder\.down_blocks\.(\d+)\.downsamplers\.0\.conv\.(.*)", k):
            new = f"encoder.down.{m[1]}.downsample.conv.{m[2]}"
        elif m := re.match(r"decoder\.up_blocks\.(\d+)\.resnets\.(\d+)\.(.*)", k):
            new = f"decoder.up.{n_up - 1 - int(m[1])}.block.{m[2]}.{_resnet(m[3], vae_resnet)}"
        elif m := re.match(r"decoder\.up_blocks\.(\d+)\.upsamplers\.0\.conv\.(.*)", k):
            new = f"decoder.up.{n_up - 1 - int(m[1])}.upsample.conv.{m[2]}"
        elif m := re.match(r"(encoder|decoder)\.mid_block\.resnets\.(\d+)\.(.*)", k):
            new = f"{m[1]}.mid.block_{int(m[2]) + 1}.{_resnet(m[3], vae_resnet)}"
        elif m := re.match(r"(encoder|decoder)\.mid_block\.attentions\.0\.(.*)", k):
            new = f"{m[1]}.mid.attn_1.{_resnet(m[2], _VAE_ATTN)}"
            if v.ndim == 2:  # the original attention is 1 x 1 convolutions
                v = v[:, :, None, None]
        else:
            raise KeyError(f"no original name for VAE key {k}")
        out["first_stage_model." + new] = v
    return out


def write_ldm_checkpoint(sd_dir: Path, out: Path) -> Path:
    from safetensors.torch import load_file, save_file

    sd_dir = Path(sd_dir)
    state = {}
    unet_cfg = json.loads((sd_dir / "unet/config.json").read_text())
    vae_cfg = json.loads((sd_dir / "vae/config.json").read_text())
    state.update(unet_to_ldm(load_file(str(sd_dir / "unet/diffusion_pytorch_model.safetensors")), unet_cfg))
    state.update(vae_to_ldm(load_file(str(sd_dir / "vae/diffusion_pytorch_model.safetensors")), vae_cfg))
    for k, v in load_file(str(sd_dir / "text_encoder/model.safetensors")).items():
        # the original checkpoints wrap the CLIP text model (transformers >= 5.6 saves it flattened)
        state["cond_stage_model.transformer." + (k if k.startswith("text_model.") else "text_model." + k)] = v
    save_file({k: t.contiguous() for k, t in state.items()}, str(out))
    return out
