"""KITTI disparity PNGs: uint16, value = disparity * 256, 0 = no ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from ..errors import InputError


def read_kitti_disparity(path: str | Path) -> np.ndarray:
    """Read a KITTI 16-bit disparity PNG as float32 pixels, NaN where 0."""
    from .images import open_image

    img = open_image(path, "disparity PNG")
    if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise InputError(f"{path}: expected a 16-bit KITTI disparity PNG, got mode {img.mode}")
    raw = np.asarray(img, dtype=np.float32)
    return np.where(raw > 0, raw / 256.0, np.nan).astype(np.float32)


def write_kitti_disparity(path: str | Path, disparity: np.ndarray) -> None:
    """Write disparity (NaN invalid) as KITTI uint16/256; values clip to [1/256, 255.996]."""
    d = np.asarray(disparity, dtype=np.float64)
    raw = np.where(np.isfinite(d) & (d >= 0), np.clip(np.round(d * 256.0), 1, 65535), 0).astype(np.uint16)
    Image.fromarray(raw).save(path, format="PNG")
