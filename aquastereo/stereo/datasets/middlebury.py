"""Middlebury (2014 scenes and MiddEval3) and ETH3D two-view.

Layouts (from the benchmarks' pages)::

    MiddEval3:  [ROOT/MiddEval3/]trainingF|H|Q/<scene>/im0.png im1.png disp0GT.pfm calib.txt [mask0nocc.png]
                (one resolution per dataset: ``resolution=F|H|Q``, default F when present)
    2014:       ROOT/<Scene>-perfect/im0.png im1.png disp0.pfm calib.txt
    ETH3D:      ROOT/<scene>/im0.png im1.png calib.txt [disp0GT.pfm mask0nocc.png]
                with the ground truth either beside the images or in a sibling
                ROOT_gt/<scene>/ (two_view_training + two_view_training_gt)

Disparity PFMs mark unknown pixels with ``inf``; ``calib.txt`` gives
``cam0``, ``doffs`` and ``baseline`` (mm). ``mask0nocc.png``: 255 = non-occluded,
128 = occluded, 0 = no ground truth; ``meta["noc"]`` is ``mask == 255``.
A folder with a split level (``trainingQ/``...) names the split; otherwise the
split is ``training``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from ...errors import InputError
from ...io import read_calib, read_image, read_pfm
from ...sample import StereoSample
from .base import Dataset, Entry, clean_ground_truth, layout_error, require_root

MB_EXPECTED = ("ROOT/<scene>/im0.png, im1.png, disp0GT.pfm, calib.txt (MiddEval3) or "
               "ROOT/<Scene>-perfect/im0.png, im1.png, disp0.pfm, calib.txt (2014)")
ETH_EXPECTED = ("ROOT/<scene>/im0.png, im1.png, calib.txt with disp0GT.pfm beside them or in ROOT_gt/<scene>/ "
                "(or ROOT/two_view_training/ beside ROOT/two_view_training_gt/)")


def read_nocc_mask(path: Path) -> np.ndarray:
    """Middlebury/ETH3D ``mask0nocc.png``: True where the value is 255 (non-occluded)."""
    arr = np.asarray(Image.open(path).convert("L"))
    return arr == 255


def _scene_dirs(root: Path) -> list[tuple[str, Path]]:
    """(split, scene folder) pairs: scenes directly under ROOT, or one split level down."""
    direct = sorted(p for p in root.iterdir() if (p / "im0.png").is_file())
    if direct:
        return [("training", p) for p in direct]
    out = []
    for split in sorted(p for p in root.iterdir() if p.is_dir()):
        out += [(split.name, p) for p in sorted(split.iterdir()) if (p / "im0.png").is_file()]
    return out


MB_RESOLUTIONS = ("F", "H", "Q")  # full, half, quarter: MiddEval3's trainingF, trainingH, trainingQ


def _resolution_dirs(root: Path, resolution: str | None) -> tuple[list[tuple[str, Path]], str | None, list[str]]:
    """The scenes of one MiddEval3 resolution (``F``, ``H`` or ``Q``), which one it is, and those present.

    Without ``resolution``: ``F`` when present (the authors' default), else the largest present.
    A folder without ``training<R>/`` levels holds one resolution as it is (``None``).
    """
    present = [r for r in MB_RESOLUTIONS if (root / f"training{r}").is_dir()]
    if resolution is not None:
        resolution = str(resolution).upper()
        if resolution not in MB_RESOLUTIONS:
            raise InputError(f"middlebury: resolution must be F, H or Q, got {resolution!r}")
        if resolution not in present:
            raise InputError(f"middlebury: resolution {resolution} is not in {root} (found "
                             f"{', '.join('training' + r for r in present) or 'no trainingF/H/Q folder'})")
    if not present:
        return _scene_dirs(root), None, present
    chosen = resolution or present[0]
    folder = root / f"training{chosen}"
    return [(folder.name, p) for p in sorted(folder.iterdir()) if (p / "im0.png").is_file()], chosen, present


def open_middlebury(root=None, resolution: str | None = None, **_: object) -> Dataset:
    """Middlebury scenes in the MiddEval3 or 2014 layout; ids are scene names (``Adirondack``).

    ROOT may be ``MiddEval3/`` or the folder above it. MiddEval3 ships each scene at three
    resolutions; one is evaluated per call (``resolution=F|H|Q``, default ``F`` when present) and
    recorded, so totals never mix them.
    """
    root = require_root(root, "middlebury", MB_EXPECTED)
    if not any(root.glob("training?")) and (root / "MiddEval3").is_dir():
        root = root / "MiddEval3"  # the authors' layout: ROOT/MiddEval3/training<R>/<scene>
    entries = []
    scenes, chosen, present = _resolution_dirs(root, resolution)
    for split, scene in scenes:
        gt = scene / "disp0GT.pfm" if (scene / "disp0GT.pfm").is_file() else scene / "disp0.pfm"
        if not gt.is_file():
            continue
        name = scene.name
        for suffix in ("-perfect", "-imperfect"):
            if name.endswith(suffix):
                name = name[: -len(suffix)] + ("" if suffix == "-perfect" else suffix)
        sid = name if split == "training" else f"{split}/{name}"
        entries.append(Entry(sid, split, _loader(scene, gt, scene / "mask0nocc.png", "middlebury")))
    if not entries:
        raise layout_error("middlebury", root, MB_EXPECTED)
    info = {"resolution": chosen} if chosen else {}
    if len(present) > 1:
        info["resolutions_present"] = present
    return Dataset("middlebury", f"middlebury:{root}", entries, default_protocol="middlebury", info=info)


def open_eth3d(root=None, gt: str | None = None, **_: object) -> Dataset:
    """ETH3D two-view training scenes; ``gt`` overrides where the ground truth folders are."""
    root = require_root(root, "eth3d", ETH_EXPECTED)
    if (root / "two_view_training").is_dir():  # ROOT is where both downloads were extracted
        if gt is None and (root / "two_view_training_gt").is_dir():
            gt = str(root / "two_view_training_gt")
        root = root / "two_view_training"
    gt_root = Path(gt) if gt else None
    if gt_root is None:
        for cand in (root.parent / f"{root.name}_gt", root.parent / "two_view_training_gt"):
            if cand.is_dir():
                gt_root = cand
                break
    entries = []
    for split, scene in _scene_dirs(root):
        folder = scene if (scene / "disp0GT.pfm").is_file() else (gt_root / scene.name if gt_root else None)
        if folder is None or not (folder / "disp0GT.pfm").is_file():
            continue
        entries.append(Entry(scene.name, split, _loader(scene, folder / "disp0GT.pfm",
                                                        folder / "mask0nocc.png", "eth3d")))
    if not entries:
        raise layout_error("eth3d", root, ETH_EXPECTED)
    return Dataset("eth3d", f"eth3d:{root}", entries, default_protocol="eth3d")


def _loader(scene: Path, gt: Path, mask: Path, name: str):
    def load() -> StereoSample:
        for f in ("im0.png", "im1.png", "calib.txt"):
            if not (scene / f).is_file():
                raise InputError(f"{name}: {scene.name}: missing {scene / f}")
        disp = read_pfm(gt)
        if disp.ndim == 3:
            disp = disp[..., 0]
        disp, gt_masked = clean_ground_truth(disp, str(gt))
        calib, extra = read_calib(scene / "calib.txt")
        meta = {k: extra[k] for k in ("ndisp", "vmin", "vmax") if k in extra}
        meta["gt_masked"] = gt_masked
        if mask.is_file():
            meta["noc"] = read_nocc_mask(mask)
        return StereoSample(left=read_image(scene / "im0.png"), right=read_image(scene / "im1.png"),
                            disparity=disp, calibration=calib, source=f"{name}:{scene}", meta=meta)
    return load
