"""``aquastereo predict``: disparity (PFM), a colour map (PNG) and a point cloud (PLY) per pair.

The point cloud needs the pair's calibration: ``--calib`` takes a Middlebury
``calib.txt`` or a JSON file (a :class:`~aquastereo.sample.Calibration`
mapping, or any JSON with a ``calibration`` mapping such as a store sample's
``meta.json``). Without one the cloud uses a nominal calibration (90 degree
field of view: ``fx = fy = W / 2``, principal point at the centre, baseline
1 m), so its scale is arbitrary; the output says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io import read_calibration, read_image, write_pfm, write_png
from ..sample import Calibration

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")


@dataclass
class PredictConfig:
    checkpoint: str
    left: str
    right: str
    out: str
    calib: str | None = None
    device: str = "auto"
    iters: int | None = None
    amp: str | None = None
    compile: bool = False
    batch_size: int = 1
    ply: bool = True
    max_depth: float | None = None


@dataclass
class PredictResult:
    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def load_rgb(path: str | Path) -> tuple[np.ndarray, str | None]:
    """An image as H x W x 3 sRGB floats, and a note when it had to be converted (grayscale, alpha)."""
    from ..io.images import open_image

    path = Path(path)
    mode = open_image(path).mode
    note = None
    if mode in ("L", "I", "I;16", "I;16B", "I;16L", "1", "F"):
        note = f"{path.name} is grayscale ({mode}): converted to RGB by repeating its channel"
    elif mode in ("RGBA", "LA", "PA"):
        note = f"{path.name} has an alpha channel ({mode}): alpha dropped"
    elif mode not in ("RGB", "P", "CMYK", "YCbCr"):
        raise InputError(f"{path}: unsupported image mode {mode}; expected an RGB image")
    return read_image(path, channels="convert"), note


def colorize(disparity: np.ndarray) -> np.ndarray:
    """H x W x 3 sRGB in [0, 1]: turbo colour map from 0 to the 99th percentile; unknown pixels black."""
    from matplotlib import colormaps

    finite = np.isfinite(disparity)
    top = float(np.percentile(disparity[finite], 99)) if finite.any() else 1.0
    norm = np.clip(np.nan_to_num(disparity, nan=0.0) / max(top, 1e-6), 0.0, 1.0)
    rgb = colormaps["turbo"](norm)[..., :3].astype(np.float32)
    rgb[~finite] = 0.0
    return rgb


def point_cloud(disparity: np.ndarray, image: np.ndarray, calib: Calibration, max_depth: float | None = None):
    """A ``trimesh.PointCloud`` (metres, camera frame x right, y down, z forward) with the image's colours."""
    import trimesh

    from ..geometry import disparity_to_points

    points, ok = disparity_to_points(disparity, calib)
    if max_depth is not None:
        ok &= points[..., 2] <= max_depth
    pts = points[ok]
    colours = np.round(np.clip(image[ok], 0, 1) * 255).astype(np.uint8)
    colours = np.concatenate([colours, np.full((len(colours), 1), 255, np.uint8)], 1)
    return trimesh.PointCloud(pts, colors=colours)


def _pairs(left: Path, right: Path) -> list[tuple[str, Path, Path]]:
    if left.is_dir() != right.is_dir():
        raise InputError(f"give two image files or two folders, got {left} and {right}")
    if not left.is_dir():
        return [("", left, right)]
    names = sorted(p.name for p in left.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    missing = [n for n in names if not (right / n).is_file()]
    if not names:
        raise InputError(f"no images in {left}")
    if missing:
        raise InputError(f"{right} lacks the right views of {', '.join(missing[:5])}")
    return [(Path(n).stem, left / n, right / n) for n in names]


def run_predict(config: PredictConfig, progress: bool = True) -> PredictResult:
    """Predict every pair (two files, or two folders of same-named files) into ``config.out``."""
    from tqdm import tqdm

    from .checkpoint import load_checkpoint
    from .models.inference import Matcher, pick_device

    pairs = _pairs(Path(config.left), Path(config.right))
    calib_given = read_calibration(config.calib) if config.calib else None
    loaded = []
    result = PredictResult()
    for name, lp, rp in pairs:
        left, ln = load_rgb(lp)
        right, rn = load_rgb(rp)
        result.notes += [n for n in (ln, rn) if n]
        if left.shape != right.shape:
            raise InputError(f"left and right images differ in size: {lp.name} is {left.shape[1]}x{left.shape[0]}, "
                             f"{rp.name} is {right.shape[1]}x{right.shape[0]}")
        loaded.append((name, left, right))
    model, _ = load_checkpoint(config.checkpoint, pick_device(config.device))
    matcher = Matcher(model, next(model.parameters()).device, config.iters, config.amp, config.compile)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    nominal_used = False
    groups: dict[tuple, list] = {}
    for item in loaded:
        groups.setdefault(item[1].shape, []).append(item)
    bar = tqdm(total=len(loaded), desc="predict", unit="pair", disable=not progress or len(loaded) < 2)
    for items in groups.values():
        for i in range(0, len(items), max(1, config.batch_size)):
            chunk = items[i: i + max(1, config.batch_size)]
            disps = matcher.batch([c[1] for c in chunk], [c[2] for c in chunk])
            for (name, left, _), disp in zip(chunk, disps):
                folder = out / name if name else out
                folder.mkdir(parents=True, exist_ok=True)
                write_pfm(folder / "disparity.pfm", disp)
                write_png(folder / "disparity.png", colorize(disp))
                result.written += [folder / "disparity.pfm", folder / "disparity.png"]
                if config.ply:
                    calib = calib_given
                    if calib is None:
                        from .datasets.base import nominal_calibration

                        calib, nominal_used = nominal_calibration(disp.shape[1], disp.shape[0]), True
                    point_cloud(disp, left, calib, config.max_depth).export(folder / "cloud.ply")
                    result.written.append(folder / "cloud.ply")
            bar.update(len(chunk))
    bar.close()
    if nominal_used:
        result.notes.append("cloud.ply uses a nominal calibration (fx = fy = width/2, baseline 1 m): "
                            "its scale is arbitrary; pass --calib calib.txt|calibration.json for metric points")
    return result
