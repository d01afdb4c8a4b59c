"""A grid of samples for people to look at: clean left, underwater left and right, disparity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from .pfm import read_pfm
from .store import DatasetStore, read_manifest

COLUMNS = ("clean_left.png", "left.png", "right.png", "disparity.pfm")


def colorize_disparity(disp: np.ndarray) -> np.ndarray:
    """H x W disparity to H x W x 3 uint8 with matplotlib's turbo map; NaN black."""
    from matplotlib import colormaps

    finite = np.isfinite(disp)
    lo, hi = (np.percentile(disp[finite], [1, 99]) if finite.any() else (0.0, 1.0))
    t = np.clip((disp - lo) / max(hi - lo, 1e-6), 0, 1)
    rgb = (colormaps["turbo"](np.nan_to_num(t))[..., :3] * 255).astype(np.uint8)
    rgb[~finite] = 0
    return rgb


def _label(sample: dict) -> str:
    cond = sample.get("condition", {})
    sweep = sample.get("sweep")
    text = f"{sample['id']}  {cond.get('water_type')}  {cond.get('depth_m', 0):.1f} m  turb {cond.get('turbidity', 0):g}  {cond.get('lights')}"
    return text + (f"  [{sweep}]" if sweep else "")


def write_contact_sheet(root: str | Path, max_rows: int = 8, thumb_width: int = 240) -> Path:
    """Write ``root/contact_sheet.png`` from up to ``max_rows`` samples of the manifest (evenly spread)."""
    root = Path(root)
    lines = sorted(read_manifest(root), key=lambda x: x["id"])
    if not lines:
        raise ValueError(f"{root}: no samples to show")
    pick = np.unique(np.linspace(0, len(lines) - 1, min(max_rows, len(lines))).round().astype(int))
    rows = []
    for i in pick:
        line = lines[i]
        folder = root / "samples" / line["id"]
        tiles = []
        for name in COLUMNS:
            if name.endswith(".pfm"):
                arr = colorize_disparity(read_pfm(folder / name))
            else:
                arr = np.asarray(Image.open(folder / name).convert("RGB"))
            h, w = arr.shape[:2]
            th = int(round(h * thumb_width / w))
            tiles.append(np.asarray(Image.fromarray(arr).resize((thumb_width, th), Image.BILINEAR)))
        strip = np.concatenate(tiles, axis=1)
        band = np.full((18, strip.shape[1], 3), 255, np.uint8)
        img = Image.fromarray(np.concatenate([band, strip], axis=0))
        meta = dict(line)
        meta["sweep"] = _sweep_of(folder)
        ImageDraw.Draw(img).text((4, 3), _label(meta), fill=(0, 0, 0))
        rows.append(np.asarray(img))
    header = Image.new("RGB", (rows[0].shape[1], 18), "white")
    draw = ImageDraw.Draw(header)
    for k, name in enumerate(("clean left", "underwater left", "underwater right", "disparity")):
        draw.text((k * thumb_width + 4, 3), name, fill=(0, 0, 0))
    sheet = np.concatenate([np.asarray(header)] + rows, axis=0)
    out = root / "contact_sheet.png"
    store = DatasetStore(root, {})
    store.write_file("contact_sheet.png", lambda p: Image.fromarray(sheet).save(p, format="PNG"))
    return out


def _sweep_of(folder: Path) -> str:
    import json

    meta = json.loads((folder / "meta.json").read_text())
    return ", ".join(f"{k}={v}" for k, v in meta.get("sweep", {}).items())
