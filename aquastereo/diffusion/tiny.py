"""Tiny random Stable Diffusion + ControlNet weights, for tests and for dry runs without real weights.

``python -m aquastereo.diffusion.tiny DIR`` writes ``DIR/sd`` (a diffusers folder: vae, unet,
text_encoder, tokenizer, scheduler, model_index.json) and ``DIR/controlnet``. The configs are
small versions of SD 1.5's (the same block types, 32/64 channels), the weights random and seeded.
Images refined with them are noise-shaped, not realistic: the output says ``random weights``.
"""

from __future__ import annotations

import json
import string
import sys
from pathlib import Path

MARKER = "AQUASTEREO_RANDOM_WEIGHTS"


def _tokenizer(max_length: int):
    from transformers import CLIPTokenizer

    chars = list(string.ascii_lowercase + string.digits + ".,-'!?:;()")
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in chars:
        vocab.setdefault(c, len(vocab))
        vocab.setdefault(c + "</w>", len(vocab))
    return CLIPTokenizer(vocab=vocab, merges=[], model_max_length=max_length), len(vocab)


def write_tiny(root: str | Path, seed: int = 0) -> tuple[Path, Path]:
    """Write tiny random SD and ControlNet folders under ``root``; returns (sd_dir, controlnet_dir)."""
    import torch

    from ..compat import prepare_torchvision

    prepare_torchvision()
    import diffusers
    import transformers

    for lib in (diffusers, transformers):
        lib.utils.logging.set_verbosity_error()
        lib.utils.logging.disable_progress_bar()
    from diffusers import AutoencoderKL, ControlNetModel, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    root = Path(root)
    sd, cn = root / "sd", root / "controlnet"
    torch.manual_seed(seed)
    blocks = dict(block_out_channels=(32, 64), layers_per_block=1, down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
                  cross_attention_dim=32, attention_head_dim=(2, 4), norm_num_groups=8)
    unet = UNet2DConditionModel(sample_size=16, in_channels=4, out_channels=4,
                                up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"), **blocks)
    controlnet = ControlNetModel(in_channels=4, conditioning_embedding_out_channels=(16, 32), **blocks)
    with torch.no_grad():  # a trained ControlNet's zero convolutions are not zero any more; random ones act
        for conv in [*controlnet.controlnet_down_blocks, controlnet.controlnet_mid_block]:
            conv.weight.normal_(0.0, 0.5)
    vae = AutoencoderKL(block_out_channels=(32, 64), in_channels=3, out_channels=3, latent_channels=4,
                        down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2,
                        norm_num_groups=8)
    tokenizer, vocab_size = _tokenizer(16)
    text = CLIPTextModel(CLIPTextConfig(bos_token_id=0, eos_token_id=1, pad_token_id=1, hidden_size=32,
                                        intermediate_size=37, num_attention_heads=4, num_hidden_layers=2,
                                        vocab_size=vocab_size, max_position_embeddings=16))
    scheduler = DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                              clip_sample=False, set_alpha_to_one=False, steps_offset=1)
    for name, part in (("unet", unet), ("vae", vae), ("text_encoder", text), ("tokenizer", tokenizer),
                       ("scheduler", scheduler)):
        part.save_pretrained(sd / name)
    (sd / "model_index.json").write_text(json.dumps({
        "_class_name": "StableDiffusionControlNetPipeline", "_diffusers_version": "0.30.0",
        "vae": ["diffusers", "AutoencoderKL"], "unet": ["diffusers", "UNet2DConditionModel"],
        "text_encoder": ["transformers", "CLIPTextModel"], "tokenizer": ["transformers", "CLIPTokenizer"],
        "scheduler": ["diffusers", "DDIMScheduler"]}, indent=2))
    controlnet.save_pretrained(cn)
    for folder in (sd, cn):
        (folder / MARKER).write_text("random weights written by aquastereo.diffusion.tiny: not a trained model\n")
    return sd, cn


def main(argv: list[str] | None = None) -> int:
    import os

    os.environ.setdefault("USE_HUB_KERNELS", "0")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m aquastereo.diffusion.tiny DIR", file=sys.stderr)
        return 2
    sd, cn = write_tiny(args[0])
    print(f"wrote tiny RANDOM weights (for tests and dry runs; images will not look real): --sd {sd} --controlnet {cn}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
