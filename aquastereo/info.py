"""What `aquastereo info` reports: versions, the Mitsuba variant and libLLVM, weights found."""

from __future__ import annotations

from typing import Any


def collect_info() -> dict[str, Any]:
    from .versions import package_versions
    from .render.variant import select_variant

    out: dict[str, Any] = dict(package_versions())
    try:
        v = select_variant()
        out["mitsuba variant"] = v.variant
        out["libLLVM"] = v.llvm_path or "not found"
        out["variant reason"] = v.reason
    except Exception as exc:  # noqa: BLE001 - info must report, not fail
        out["mitsuba variant"] = f"unavailable ({exc})"
    from .render.denoise import oidn_available

    out["denoiser"] = ("Intel Open Image Denoise (pyoidn)" if oidn_available()
                       else "joint bilateral (pyoidn not importable: pip install pyoidn)")
    out["pretrained weights"] = ("local files named in a model config (backbone_weights, dino_weights, "
                                 "x3d_weights, weights); nothing is downloaded")
    return out
