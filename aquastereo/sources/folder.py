"""Pairs from a folder, in one of two layouts.

Layout ``split`` (by pattern)::

    PATH/left/<stem>.png  PATH/right/<stem>.png  PATH/disparity/<stem>.pfm|.png
    PATH/calib.txt (Middlebury) or PATH/calibration.json, shared; or
    PATH/calib/<stem>.txt|.json per pair

Layout ``scenes`` (Middlebury)::

    PATH/<scene>/im0.png im1.png disp0.pfm|disp0GT.pfm calib.txt

Disparity ``.png`` files are read as KITTI uint16/256; ``.pfm`` as float
with inf/NaN unknown.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..geometry import clean_ground_truth
from ..io import read_calib, read_calibration, read_image, read_kitti_disparity, read_pfm
from ..sample import StereoSample
from .base import Source

_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".ppm", ".tif", ".tiff")


def _read_ndisp(path: Path) -> float | None:
    """Middlebury's ndisp (a disparity search bound) from a calib.txt, if it gives one."""
    return read_calib(path)[1].get("ndisp") if path.suffix == ".txt" else None


def _read_disparity(path: Path):
    return read_kitti_disparity(path) if path.suffix == ".png" else read_pfm(path)


def _first(folder: Path, stem: str, exts: tuple[str, ...]) -> Path | None:
    for ext in exts:
        p = folder / f"{stem}{ext}"
        if p.is_file():
            return p
    return None


NO_DISPARITY = ("give --pseudo-gt METHOD (a matcher checkpoint, or sgbm) to label pairs that have no "
                "disparity")


class FolderSource(Source):
    """Pairs from a folder; pairs without a disparity file are labelled by ``labeler`` (pseudo ground truth)."""

    def __init__(self, path: str, labeler=None) -> None:
        self.root = Path(path)
        self.spec = f"folder:{path}"
        self.labeler = labeler
        if not self.root.is_dir():
            raise InputError(f"source folder not found: {self.root}")
        self.items: list[tuple[str, Path, Path, Path, Path]] = []
        if (self.root / "left").is_dir():
            self._scan_split()
        else:
            self._scan_scenes()
        if not self.items:
            raise InputError(
                f"{self.root}: no pairs found; expected left/ right/ disparity/ folders with matching"
                " names and calib.txt/calibration.json, or scene folders with im0.png im1.png disp0.pfm calib.txt"
            )
        self.size = len(self.items)

    def _scan_split(self) -> None:
        shared = _first(self.root, "calib", (".txt", ".json")) or _first(self.root, "calibration", (".json", ".txt"))
        for left in sorted(p for p in (self.root / "left").iterdir() if p.suffix.lower() in _IMAGE_EXT):
            stem = left.stem
            right = _first(self.root / "right", stem, _IMAGE_EXT)
            disp = _first(self.root / "disparity", stem, (".pfm", ".png"))
            calib = _first(self.root / "calib", stem, (".txt", ".json")) or shared
            needed = (("right", right), ("disparity", disp if self.labeler is None else True), ("calibration", calib))
            missing = [n for n, p in needed if p is None]
            if missing:
                hint = f"; {NO_DISPARITY}" if missing == ["disparity"] else ""
                raise InputError(f"{self.root}: pair {stem!r} has no {', '.join(missing)} file{hint}")
            self.items.append((stem, left, right, disp, calib))

    def _scan_scenes(self) -> None:
        for scene in sorted(p for p in self.root.iterdir() if p.is_dir()):
            files = [scene / "im0.png", scene / "im1.png",
                     _first(scene, "disp0GT", (".pfm",)) or _first(scene, "disp0", (".pfm",)), scene / "calib.txt"]
            if not (scene / "im0.png").exists():
                continue
            if files[2] is None and self.labeler is not None:
                missing = [str(f.name) for f in (files[0], files[1], files[3]) if not f.is_file()]
            else:
                missing = [str(f.name) for f in files if f is None or not f.is_file()] if files[2] else ["disp0.pfm"]
            if missing:
                hint = f"; {NO_DISPARITY}" if missing == ["disp0.pfm"] else ""
                raise InputError(f"{scene}: missing {', '.join(missing)}{hint}")
            self.items.append((scene.name, *files))

    def check(self, index: int) -> None:
        """Headers only (sizes, readability, calibration): cheap enough for every pair before a run.

        Pixel values (NaN, negative disparity) are checked when the pair is rendered.
        """
        from PIL import Image, UnidentifiedImageError

        stem, left, right, disp, calib = self.items[index]
        sizes = {}
        for name, path in (("left", left), ("right", right)) + ((("disparity", disp),) if disp is not None
                                                               and disp.suffix == ".png" else ()):
            try:
                with Image.open(path) as im:
                    sizes[name] = im.size
            except (OSError, UnidentifiedImageError) as exc:
                raise InputError(f"cannot read {path}: {exc}") from None
        if disp is not None and disp.suffix == ".pfm":
            from ..io.pfm import pfm_size

            sizes["disparity"] = pfm_size(disp)
        if sizes["left"] != sizes["right"]:
            raise InputError(f"{stem}: left and right images differ in size: {sizes['left']} vs {sizes['right']}")
        if "disparity" in sizes and sizes["disparity"] != sizes["left"]:
            raise InputError(f"{stem}: disparity has shape {sizes['disparity'][::-1]}, expected {sizes['left'][::-1]}")
        read_calibration(calib)

    def get(self, index: int) -> StereoSample:
        stem, left, right, disp, calib = self.items[index]
        ndisp = _read_ndisp(calib)
        left_img, right_img = read_image(left), read_image(right)
        meta = {}
        if disp is None:  # pseudo ground truth from a matcher, left-right checked
            if left_img.shape != right_img.shape:
                raise InputError(f"{stem}: left and right images differ in size")
            disparity, meta["pseudo_gt"] = self.labeler.label(left_img, right_img, ndisp, f"{self.root}: {stem}")
        else:
            disparity, masked = clean_ground_truth(_read_disparity(disp), str(disp))
            if any(masked.values()):
                meta["gt_masked"] = masked
        if ndisp:
            meta["ndisp"] = ndisp
        return StereoSample(
            left=left_img, right=right_img, disparity=disparity,
            calibration=read_calibration(calib), id=stem, source=self.spec,
            meta=meta,
        )
