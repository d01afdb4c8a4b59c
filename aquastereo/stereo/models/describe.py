"""What ``aquastereo info --checkpoint / --model`` reports: architecture, parameters, training config."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn

from .build import build_model, count_parameters


def _parts(model: nn.Module) -> dict[str, int]:
    if model.config.variant == "psmnet":
        parts = {"features (CNN + SPP)": model.features_net, "3D CNN": nn.ModuleList([model.dres0, model.dres1,
                                                                                       model.hourglasses, model.heads])}
    else:
        parts = {"encoder": model.encoder, "context": model.cnet, "update": model.update, "aggregation": model.cost_agg}
    out = {k: count_parameters(v) for k, v in parts.items()}
    out["other"] = count_parameters(model) - sum(out.values())
    return out


_NOTES = {"stereobase": " (Guo et al. 2023, OpenStereo: IGEV-Stereo's design)",
          "aquastereo-reference": " (the authors' released encoder, qz-wei/AquaStereo; differs from the paper's: "
                                  "see aquastereo.stereo.models.reference)",
          "aquastereo": " (the paper's perception-enhanced encoder, Eqs. of its method section)"}


def summary(model: nn.Module) -> dict[str, Any]:
    cfg = model.config
    if cfg.variant == "psmnet":
        return {"variant": "psmnet (Chang & Chen 2018: CNN + SPP, stacked-hourglass 3D CNN)",
                "parameters": f"{count_parameters(model):,} ({count_parameters(model, True):,} trainable)",
                "parameters by part": ", ".join(f"{k} {v:,}" for k, v in _parts(model).items()),
                "cost volume": f"concatenation, 64 channels, max_disp {cfg.max_disp}"}
    if cfg.variant == "stereobase":
        from .stereobase import CONCAT_CHANNELS

        volume = (f"gwc {cfg.groups} groups + concatenation {CONCAT_CHANNELS} x 2 channels, "
                  f"{cfg.max_disp // 4} planes (max_disp {cfg.max_disp})")
    else:
        volume = (f"gwc {cfg.groups} groups, max_disp {cfg.max_disp}; {len(cfg.intervals)} ranges of "
                  f"{cfg.planes} planes at intervals {list(cfg.intervals)}")
    return {
        "variant": cfg.variant + _NOTES.get(cfg.variant, ""),
        "backbone": cfg.backbone + (f" + DINOv2 {cfg.dino}" if cfg.dino != "none" else ""),
        "parameters": f"{count_parameters(model):,} ({count_parameters(model, True):,} trainable)",
        "parameters by part": ", ".join(f"{k} {v:,}" for k, v in _parts(model).items()),
        "cost volume": volume,
        "update": f"{cfg.gru_layers}-level ConvGRU, hidden {cfg.hidden_dim}, radius {cfg.corr_radius}, "
                  f"{cfg.train_iters} train / {cfg.test_iters} test iterations",
    }


def describe_model(name: str) -> dict[str, Any]:
    """A freshly built preset (random weights, nothing loaded)."""
    return {"model": name, **summary(build_model(name, pretrained=False))}


def describe_checkpoint(path: str | Path) -> dict[str, Any]:
    from ..checkpoint import load_checkpoint

    model, doc = load_checkpoint(path)
    out = {"checkpoint": str(path), **summary(model)}
    meta = doc.get("meta") or {}
    if meta:
        out["trained"] = ", ".join(f"{k} {v}" for k, v in meta.items() if k != "metrics")
        if meta.get("metrics"):
            out["last metrics"] = ", ".join(f"{k} {v:.4g}" for k, v in meta["metrics"].items())
    train = doc.get("train") or {}
    if train:
        keys = ("train", "steps", "batch_size", "lr", "crop", "bf16")
        out["training config"] = ", ".join(f"{k} {train[k]}" for k in keys if k in train)
    return out
