"""Stable Diffusion 1.5 and ControlNet components from local files; nothing is downloaded.

``--sd``: a diffusers folder (``unet/ vae/ text_encoder/ tokenizer/ scheduler/``),
or one ``.safetensors``/``.ckpt`` file in the original layout with ``--sd-config``
naming a diffusers SD 1.5 folder that holds the configs. ``--controlnet``: a
diffusers folder (``config.json`` + weights), e.g. ``control_v11f1p_sd15_depth``,
or a single file with ``--controlnet-config``. The scheduler is DDIM (eta 0),
from the folder's scheduler config when there is one.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from ..errors import InputError

SD_PARTS = {"unet": "the UNet", "vae": "the VAE", "text_encoder": "the CLIP text encoder",
            "tokenizer": "the CLIP tokenizer"}
SINGLE = (".safetensors", ".ckpt", ".pth", ".bin")
WHERE = ("a diffusers Stable Diffusion 1.5 folder (unet/ vae/ text_encoder/ tokenizer/ scheduler/, e.g. "
         "stable-diffusion-v1-5 as saved by diffusers), given with --sd")


# what each part's config must say it is: (key, accepted values)
PART_CLASSES = {"unet": ("_class_name", ("UNet2DConditionModel",)), "vae": ("_class_name", ("AutoencoderKL",)),
                "text_encoder": ("architectures", ("CLIPTextModel",)), "controlnet": ("_class_name", ("ControlNetModel",))}


def _config(path: Path, flag: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{flag}: {path} is not a readable JSON config ({type(exc).__name__})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{flag}: {path} is not a JSON object")
    return doc


def _check_class(doc: dict[str, Any], part: str, path: Path, flag: str) -> None:
    key, accepted = PART_CLASSES[part]
    got = doc.get(key)
    names = got if isinstance(got, list) else [got]
    if not any(n in accepted for n in names):
        raise InputError(f"{flag}: {path} is a {got or 'model of unknown type'}, not {accepted[0]} "
                         f"({'the ControlNet' if part == 'controlnet' else SD_PARTS[part]})")


def check_configs(sd: str, controlnet: str, sd_config: str | None = None,
                  controlnet_config: str | None = None) -> None:
    """The parts' configs name the right model types and fit together (read from JSON, nothing loaded).

    A UNet given as the ControlNet, or a ControlNet built for another UNet or text encoder (SD 2 or
    SDXL beside SD 1.5), is refused here, before anything is rendered.
    """
    sd_p = Path(sd).expanduser()
    sd_dir = sd_p if sd_p.is_dir() else Path(sd_config).expanduser()
    flag = "--sd" if sd_p.is_dir() else "--sd-config"
    docs: dict[str, dict[str, Any]] = {}
    for part in ("unet", "vae", "text_encoder"):
        cfg = sd_dir / part / "config.json"
        if not cfg.is_file():
            if sd_p.is_dir():
                raise InputError(f"--sd {sd_p} has no {part}/config.json ({SD_PARTS[part]}'s config)")
            continue  # a single-file checkpoint may carry parts whose configs the library derives
        docs[part] = _config(cfg, flag)
        _check_class(docs[part], part, cfg, flag)
    cn_p = Path(controlnet).expanduser()
    cn_cfg = cn_p / "config.json" if cn_p.is_dir() else Path(controlnet_config).expanduser() / "config.json"
    cn_flag = "--controlnet" if cn_p.is_dir() else "--controlnet-config"
    if not cn_cfg.is_file():
        raise InputError(f"{cn_flag} {cn_cfg.parent} has no config.json (the ControlNet's config)")
    cn = _config(cn_cfg, cn_flag)
    _check_class(cn, "controlnet", cn_cfg, cn_flag)
    unet = docs.get("unet")
    if unet is not None:
        for key in ("in_channels", "cross_attention_dim", "block_out_channels"):
            if key in cn and key in unet and cn[key] != unet[key]:
                raise InputError(f"the ControlNet ({cn_cfg}) does not fit the UNet ({sd_dir / 'unet'}): {key} "
                                 f"{cn[key]} against {unet[key]}; give a ControlNet trained for this SD 1.5")
    text = docs.get("text_encoder")
    if unet is not None and text is not None and "hidden_size" in text:
        if unet.get("cross_attention_dim") not in (None, text["hidden_size"]):
            raise InputError(f"the UNet's cross_attention_dim {unet['cross_attention_dim']} does not match the text "
                             f"encoder's hidden_size {text['hidden_size']} in {sd_dir}: the parts are of two models")


def check_weight_files(sd: str, controlnet: str) -> None:
    """Every ``.safetensors`` file the parts will load has a readable header (read without torch, so a
    truncated or foreign file is refused before the dataset is opened, not after the first render)."""
    from safetensors import SafetensorError, safe_open

    files: list[Path] = []
    for given in (Path(sd).expanduser(), Path(controlnet).expanduser()):
        files += [given] if given.is_file() else sorted(given.rglob("*.safetensors"))
    for f in files:
        if f.suffix != ".safetensors":
            continue
        try:
            with safe_open(str(f), framework="numpy") as fh:
                if not list(fh.keys()):
                    raise InputError(f"{f} holds no tensors: the weights are missing")
        except (SafetensorError, OSError, ValueError) as exc:
            raise InputError(f"{f} is not a readable safetensors file ({str(exc).splitlines()[0][:120]}): "
                             "download it again") from None


def check_paths(sd: str, controlnet: str, sd_config: str | None = None, controlnet_config: str | None = None) -> None:
    """Cheap checks of the weights' paths and configs, before anything is imported or written."""
    sd_p, cn_p = Path(sd).expanduser(), Path(controlnet).expanduser()
    if not sd_p.exists():
        raise InputError(f"--sd {sd_p} not found: put {WHERE} there")
    if sd_p.is_dir():
        for part, what in SD_PARTS.items():
            if not (sd_p / part).is_dir():
                raise InputError(f"--sd {sd_p} has no {part}/ ({what}); expected {WHERE}")
    elif sd_p.suffix not in SINGLE:
        raise InputError(f"--sd {sd_p}: expected a folder or a {'/'.join(SINGLE)} file")
    elif not sd_config:
        raise InputError(f"--sd {sd_p} is a single file: give --sd-config DIR, a diffusers SD 1.5 folder with the "
                         "configs (model_index.json and each part's config)")
    if sd_config and not Path(sd_config).expanduser().is_dir():
        raise InputError(f"--sd-config {sd_config} is not a folder")
    if not cn_p.exists():
        raise InputError(f"--controlnet {cn_p} not found: put control_v11f1p_sd15_depth (a diffusers folder with "
                         "config.json and diffusion_pytorch_model.safetensors) there")
    if cn_p.is_dir():
        if not (cn_p / "config.json").is_file():
            raise InputError(f"--controlnet {cn_p} has no config.json; expected a diffusers ControlNet folder")
        if not any(cn_p.glob("diffusion_pytorch_model*")):
            raise InputError(f"--controlnet {cn_p} has no diffusion_pytorch_model.safetensors (the weights)")
    elif not controlnet_config:
        raise InputError(f"--controlnet {cn_p} is a single file: give --controlnet-config DIR (the ControlNet's "
                         "config.json)")
    elif not Path(controlnet_config).expanduser().is_dir():
        raise InputError(f"--controlnet-config {controlnet_config} is not a folder")
    check_configs(sd, controlnet, sd_config, controlnet_config)
    check_weight_files(sd, controlnet)


def _digest(path: Path) -> str:
    """sha256 of a file, or of a folder's weight files (names and bytes, sorted)."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(f.relative_to(path.parent if path.is_file() else path).as_posix().encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 22), b""):
                h.update(chunk)
    return h.hexdigest()


def is_random(path: Path) -> bool:
    """Whether ``path`` holds the tiny random weights of :mod:`.tiny`."""
    from .tiny import MARKER

    return (path / MARKER).is_file() if path.is_dir() else False


@dataclass
class Components:
    vae: Any
    unet: Any
    text_encoder: Any
    tokenizer: Any
    scheduler: Any
    controlnet: Any
    record: dict[str, Any] = field(default_factory=dict)

    @property
    def vae_factor(self) -> int:
        return 2 ** (len(self.vae.config.block_out_channels) - 1)

    @property
    def size_multiple(self) -> int:
        """Image sizes must be multiples of this: the VAE's factor times the UNet's downsampling."""
        return self.vae_factor * 2 ** (len(self.unet.config.block_out_channels) - 1)


@lru_cache(maxsize=2)
def load_components(sd: str, controlnet: str, sd_config: str | None = None, controlnet_config: str | None = None,
                    device: str = "cpu") -> Components:
    """Every part, in eval mode on ``device`` (cached per process)."""
    check_paths(sd, controlnet, sd_config, controlnet_config)
    from ..compat import prepare_torchvision

    prepare_torchvision()
    import diffusers
    import torch
    import transformers
    from diffusers import AutoencoderKL, ControlNetModel, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPTextModel, CLIPTokenizer

    for lib in (diffusers, transformers):  # their advice and progress bars are not this command's output
        lib.utils.logging.set_verbosity_error()
        lib.utils.logging.disable_progress_bar()

    sd_p, cn_p = Path(sd).expanduser(), Path(controlnet).expanduser()
    try:
        if sd_p.is_dir():
            kw = {"local_files_only": True}
            unet = UNet2DConditionModel.from_pretrained(sd_p / "unet", **kw)
            vae = AutoencoderKL.from_pretrained(sd_p / "vae", **kw)
            text = CLIPTextModel.from_pretrained(sd_p / "text_encoder", **kw)
            tok = CLIPTokenizer.from_pretrained(sd_p / "tokenizer", **kw)
            sched_dir = sd_p / "scheduler"
        else:
            from diffusers import StableDiffusionPipeline

            pipe = StableDiffusionPipeline.from_single_file(str(sd_p), config=str(Path(sd_config).expanduser()),
                                                            local_files_only=True, safety_checker=None)
            unet, vae, text, tok = pipe.unet, pipe.vae, pipe.text_encoder, pipe.tokenizer
            sched_dir = Path(sd_config).expanduser() / "scheduler"
        if cn_p.is_dir():
            cn = ControlNetModel.from_pretrained(cn_p, local_files_only=True)
        else:
            cn = ControlNetModel.from_single_file(str(cn_p), config=str(Path(controlnet_config).expanduser()),
                                                  local_files_only=True)
    except Exception as exc:  # noqa: BLE001 - diffusers and transformers raise many types for a bad file
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"the diffusion weights do not load ({first[:200]}); expected {WHERE} and a ControlNet "
                         "folder given with --controlnet") from None
    if (sched_dir / "scheduler_config.json").is_file():
        scheduler = DDIMScheduler.from_pretrained(sched_dir, local_files_only=True)
    else:  # SD 1.5's schedule
        scheduler = DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                                  clip_sample=False, set_alpha_to_one=False, steps_offset=1)
    dev = torch.device(device)
    for m in (unet, vae, text, cn):
        m.to(dev).eval().requires_grad_(False)
    record = {"sd": str(sd_p), "controlnet": str(cn_p), "sd_sha256": _digest(sd_p), "controlnet_sha256": _digest(cn_p),
              "random_weights": is_random(sd_p) or is_random(cn_p), "scheduler": "DDIM (eta 0)"}
    return Components(vae, unet, text, tok, scheduler, cn, record)
