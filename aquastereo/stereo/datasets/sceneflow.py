"""SceneFlow (FlyingThings3D, Driving, Monkaa): PNG pairs, PFM disparity (bottom-up rows).

Layout (as distributed by the Freiburg group)::

    ROOT/[FlyingThings3D|Driving|Monkaa/]frames_cleanpass/<path>/left/<frame>.png
                                          frames_finalpass/<path>/right/<frame>.png
                                          disparity/<path>/left/<frame>.pfm

Disparity is positive for the left view (x_right = x_left - d). Intrinsics as
documented: fx = fy = 1050 px (35 mm lens; 450 px for Driving's
``15mm_focallength``), principal point (479.5, 269.5); the baseline is 1.0
scene unit (Blender units, not metres).
"""

from __future__ import annotations

from pathlib import Path

from ...errors import InputError
from ...io import read_image, read_pfm
from ...sample import Calibration, StereoSample
from .base import Dataset, Entry, clean_ground_truth, layout_error, require_root

EXPECTED = ("ROOT[/FlyingThings3D|Driving|Monkaa]/frames_cleanpass|frames_finalpass[_webp]/.../left/*.png|webp, "
            ".../right/ and disparity/.../left/*.pfm")
PASSES = {"clean": ("frames_cleanpass", "frames_cleanpass_webp"), "final": ("frames_finalpass", "frames_finalpass_webp")}
IMAGE_EXT = (".png", ".webp")


def _calibration(rel: Path) -> Calibration:
    fx = 450.0 if "15mm_focallength" in rel.parts else 1050.0
    return Calibration(fx=fx, fy=fx, cx=479.5, cy=269.5, baseline=1.0)


def _frames_dirs(root: Path, folder: str) -> list[Path]:
    found = [p for p in [root / folder] if p.is_dir()]
    found += sorted(p / folder for p in root.iterdir() if (p / folder).is_dir())
    return found


def _pass_dirs(root: Path, name: str) -> list[Path]:
    return [d for folder in PASSES[name] for d in _frames_dirs(root, folder)]


def open_sceneflow(root=None, passes: str = "auto", subset: str | None = None, **_: object) -> Dataset:
    """SceneFlow pairs; ``passes``: ``auto`` (final if present, else clean), ``clean``, ``final`` or ``both``;
    ``subset``: e.g. ``TEST``. PNG or WebP frames (the ``*_webp`` downloads).

    Splits are the passes (``clean``, ``final``); ids are ``<pass>/<path to frame>``.
    """
    root = require_root(root, "sceneflow", EXPECTED)
    if passes not in ("auto", "both", *PASSES):
        raise InputError(f"sceneflow: passes must be auto, clean, final or both, got {passes!r}")
    present = [p for p in PASSES if _pass_dirs(root, p)]
    if passes == "auto":
        chosen = ["final"] if "final" in present else present[:1]
    else:
        chosen = list(PASSES) if passes == "both" else [passes]
        missing = [p for p in chosen if p not in present]
        if missing and present:
            raise InputError(f"sceneflow: passes={passes} asks for {', '.join(PASSES[m][0] for m in missing)} but "
                             f"{root} holds only {', '.join(PASSES[p][0] for p in present)} (use passes=auto)")
    entries: list[Entry] = []
    used: list[str] = []
    for p in chosen:
        for frames in _pass_dirs(root, p):
            disp_root = frames.parent / "disparity"
            if not disp_root.is_dir():
                raise layout_error("sceneflow", root, EXPECTED, f"{frames} without a sibling disparity/ folder")
            used.append(str(frames.relative_to(root)))
            for left in sorted(x for x in frames.rglob("left/*") if x.suffix.lower() in IMAGE_EXT):
                rel = left.relative_to(frames)
                if subset and subset not in rel.parts:
                    continue
                right = frames / rel.parent.parent / "right" / rel.name
                disp = disp_root / rel.with_suffix(".pfm")
                prefix = "" if frames.parent == root else frames.parent.name + "/"
                sid = f"{p}/{prefix}{rel.parent.parent.as_posix()}/{rel.stem}"
                entries.append(Entry(sid, p, _loader(left, right, disp, _calibration(rel), sid)))
    if not entries:
        raise layout_error("sceneflow", root, EXPECTED)
    return Dataset("sceneflow", f"sceneflow:{root}", entries, default_protocol="sceneflow",
                   info={"passes": chosen, "passes_present": present, "folders": used, "subset": subset})


def _loader(left: Path, right: Path, disp: Path, calib: Calibration, sid: str):
    def load() -> StereoSample:
        if not right.is_file() or not disp.is_file():
            missing = right if not right.is_file() else disp
            raise InputError(f"sceneflow: {sid}: missing {missing}")
        d = read_pfm(disp)
        if d.ndim == 3:
            d = d[..., 0]
        d, gt_masked = clean_ground_truth(d, str(disp))
        return StereoSample(left=read_image(left), right=read_image(right), disparity=d,
                            calibration=calib, source=f"sceneflow:{left}",
                            meta={"baseline_unit": "scene units (Blender), not metres", "gt_masked": gt_masked})
    return load
