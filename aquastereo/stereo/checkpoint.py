"""Matcher checkpoints: ``NAME.safetensors`` (every tensor) + ``NAME.yaml`` (the resolved config) beside it.

The YAML holds ``model`` (a :class:`~.models.config.ModelConfig` mapping),
and optionally ``train`` (the training config) and ``meta`` (step, metrics,
versions). The same YAML text is also stored in the safetensors metadata
(key ``aquastereo_config``), so a checkpoint whose YAML went missing still
loads. Files are written to a temporary name and renamed into place.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
import yaml
from torch import nn

from ..errors import InputError
from .models.foreign import load_weights_into  # noqa: F401  (the one loader of a full checkpoint, re-exported)

FORMAT = "aquastereo-matcher-v1"


def config_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".yaml")


def save_checkpoint(path: str | Path, model: nn.Module, train: dict[str, Any] | None = None,
                    meta: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``model`` (an :class:`~.models.igev.IGEVStereo`, DDP-wrapped or not) and its config."""
    from safetensors.torch import save_file

    model = getattr(model, "module", model)
    path = Path(path).with_suffix(".safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"format": FORMAT, "model": model.config.to_dict()}
    if train is not None:
        doc["train"] = train
    if meta is not None:
        doc["meta"] = meta
    text = yaml.safe_dump(doc, sort_keys=False)
    # clone: safetensors refuses tensors that share storage
    state = {k: v.detach().to("cpu").clone().contiguous() for k, v in model.state_dict().items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(state, str(tmp), metadata={"format": FORMAT, "aquastereo_config": text})
    os.replace(tmp, path)
    cfg = config_path(path)
    tmp = cfg.with_name(cfg.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, cfg)
    return path, cfg


def read_checkpoint_config(path: str | Path) -> dict[str, Any]:
    """The config document of a checkpoint: the YAML beside it, else the copy in its metadata."""
    path = Path(path)
    cfg = config_path(path)
    text = None
    if cfg.is_file():
        text = cfg.read_text()
    elif path.suffix == ".safetensors":
        from safetensors import safe_open

        try:
            with safe_open(str(path), framework="pt") as f:
                text = (f.metadata() or {}).get("aquastereo_config")
        except Exception as exc:  # a damaged header
            raise InputError(f"checkpoint does not load: {path}: {str(exc).splitlines()[0][:200]}") from None
    if text is None:
        raise InputError(f"checkpoint {path} has no config: expected {cfg} (the model config YAML written beside it)")
    try:
        doc = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise InputError(f"checkpoint config {cfg} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("model"), dict):
        raise InputError(f"checkpoint config {cfg} has no 'model' mapping")
    return doc


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the matcher from a checkpoint (config, then tensors); returns (model in eval mode, config doc)."""
    from .models.build import build_model
    from .models.config import ModelConfig

    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint not found: {path}")
    doc = checkpoint_doc(path)
    config = ModelConfig.from_dict(doc["model"], where=f"{config_path(path)}: model")
    model = build_model(config, pretrained=False)
    load_weights_into(model, path)
    return model.to(device).eval(), doc


def checkpoint_doc(path: str | Path) -> dict[str, Any]:
    """A checkpoint's config document: its YAML (or metadata), or for an official IGEV++ file the igev preset's."""
    path = Path(path)
    if path.suffix != ".safetensors" and not config_path(path).is_file():
        return _official_doc(path)  # an official IGEV++ release file, used as it is
    return read_checkpoint_config(path)


def _official_doc(path: Path) -> dict[str, Any]:
    """The config of a released file without a YAML (an official IGEV++ file, the authors' release)."""
    from .models.foreign import foreign_model

    doc = foreign_model(path)
    if doc is None:
        raise InputError(f"checkpoint {path} has no config: expected {config_path(path)} (the model config YAML "
                         "written beside it), an official IGEV++ state dict or an AquaStereo release")
    return {"format": FORMAT, **doc}
