"""The underwater benchmarks: UWStereo, FLSea stereo, SQUID.

None of these documents its on-disk layout precisely, so each loader checks
what it finds against the layout written here and says what it expected.

UWStereo (PFM disparity, PNG pairs). Either split lists, ``ROOT/<Split>.txt``
or ``ROOT/lists/<Split>.txt`` (Coral, Default, Industry, Ship), one pair per
line ``left right disparity`` relative to ROOT; or the folders as extracted,
``ROOT/<...split name...>/.../{images/left,images/right,disparity}`` with
matching stems, the split read from the path. UWStereo ships no calibration:
samples carry a nominal one and say so (``meta["calibration"] = "nominal"``).

FLSea stereo (raw TIFF pairs + calibration .mat + left depth in metres).
``ROOT/<...canyon...|...rock...>/...`` holding ``LFT/*.tif`` and ``RGT/*.tif``
(or ``left/`` ``right/``) with the same names (``LFT``/``RGT`` swapped in the
file name where present), left depth in a sibling ``depth/`` folder as
``<left stem>*.tif``, and one calibration ``*.mat`` in the folder or above.
The pair is rectified with the calibration; the depth is carried into the
rectified camera and then converted, ``d = f_rect * B / z``.

SQUID (Berman et al. 2020). ``ROOT/<Site>/`` (Katzaa, Michmoret, Nachsholim,
Satil) holding ``LFT_*.tif`` and ``RGT_*.tif`` pairs, left distance maps in a
folder whose name starts with ``distance`` (``LFT_*.mat`` with one 2-D array,
or ``.tif``), in metres along the ray, and a stereo calibration ``*.mat`` in
the site folder (or its ``calib*/`` folder). Range becomes planar depth in the
rectified camera before disparity.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

from ...errors import InputError
from ...geometry import depth_to_disparity
from ...io import read_image, read_pfm
from ...sample import StereoSample
from .base import Dataset, Entry, clean_ground_truth, layout_error, nominal_calibration, require_root
from .rectify import (load_rig, read_mat, read_tiff, rectification, rectified_depth_from_depth,
                      rectified_depth_from_range, remap_image, to_rgb01)

UW_SPLITS = {"coral": "Coral", "default": "Default", "industry": "Industry", "ship": "Ship"}
UW_EXPECTED = ("ROOT/all_test.txt|all_train.txt (lines 'left right disparity', paths relative to ROOT), "
               "ROOT/<Split>.txt or ROOT/lists/<Split>.txt, or folders "
               "ROOT/<coral reef|default|industry|ship split ...>/.../images/left, images/right, disparity/*.pfm")
UW_RELEASE_LISTS = {"test": "all_test.txt", "train": "all_train.txt"}
# A list line: three paths that may contain spaces ("coral reef/coral/images/left/x.png").
_UW_LINE = re.compile(r"^\s*(.+?\.(?:png|jpe?g))\s+(.+?\.(?:png|jpe?g))\s+(.+?\.(?:pfm|png))\s*$", re.IGNORECASE)


def _uw_split(text: str) -> str | None:
    low = text.lower()
    for key, name in UW_SPLITS.items():
        if key in low:
            return name
    return None


def _uw_list_entries(root: Path, lst: Path, split_from_list: str | None) -> list[Entry]:
    entries = []
    for n, line in enumerate(lst.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = _UW_LINE.match(line)
        if m is None:
            raise InputError(f"uwstereo: {lst}:{n}: expected 'left right disparity' (.png .png .pfm), "
                             f"got {line.strip()!r}")
        left, right, disp = (root / p.strip() for p in m.groups())
        split = split_from_list or _uw_split(m.group(1))
        if split is None:
            raise InputError(f"uwstereo: {lst}:{n}: no split (coral, default, industry, ship) in {m.group(1)!r}")
        entries.append(Entry(f"{split}/{Path(m.group(1)).stem}", split, _uw_loader(left, right, disp)))
    return entries


def open_uwstereo(root=None, split_list: str = "auto", **_: object) -> Dataset:
    """UWStereo pairs; splits Coral, Default, Industry, Ship; ids ``<Split>/<stem>``.

    ``split_list``: ``auto`` (the paper's ``all_test.txt`` when the release's lists are there),
    ``test``, ``train``, or ``none`` (every pair found in the folders).
    """
    root = require_root(root, "uwstereo", UW_EXPECTED)
    if split_list not in ("auto", "none", *UW_RELEASE_LISTS):
        raise InputError(f"uwstereo: split_list must be auto, test, train or none, got {split_list!r}")
    entries: list[Entry] = []
    used = "folders"
    release = {k: root / v for k, v in UW_RELEASE_LISTS.items() if (root / v).is_file()}
    per_split = [p for d in (root, root / "lists", root / "splits") if d.is_dir()
                 for p in sorted(d.glob("*.txt")) if _uw_split(p.stem)]
    if split_list in UW_RELEASE_LISTS and split_list not in release:
        raise InputError(f"uwstereo: split_list={split_list} needs {root / UW_RELEASE_LISTS[split_list]}, "
                         "which is not there")
    if split_list != "none" and release:
        key = "test" if split_list == "auto" else split_list
        if key not in release:
            raise InputError(f"uwstereo: {root} has {', '.join(p.name for p in release.values())} but no "
                             f"{UW_RELEASE_LISTS[key]}; pass split_list=train or split_list=none")
        entries = _uw_list_entries(root, release[key], None)
        used = release[key].name
    elif split_list != "none" and per_split:
        for lst in per_split:
            entries += _uw_list_entries(root, lst, _uw_split(lst.stem))
        used = ", ".join(p.name for p in per_split)
    else:
        for disp_dir in sorted(root.rglob("disparity")):
            base = disp_dir.parent
            split = _uw_split(base.relative_to(root).as_posix())
            left_dir = next((d for d in (base / "images" / "left", base / "left") if d.is_dir()), None)
            right_dir = next((d for d in (base / "images" / "right", base / "right") if d.is_dir()), None)
            if split is None or left_dir is None or right_dir is None:
                continue
            for disp in sorted(disp_dir.glob("*.pfm")):
                entries.append(Entry(f"{split}/{disp.stem}", split,
                                     _uw_loader(left_dir / f"{disp.stem}.png", right_dir / f"{disp.stem}.png", disp)))
    if not entries:
        raise layout_error("uwstereo", root, UW_EXPECTED)
    order = list(UW_SPLITS.values())
    entries.sort(key=lambda e: (order.index(e.split), e.id))
    return Dataset("uwstereo", f"uwstereo:{root}", entries, default_protocol="paper", info={"split_list": used})


def _uw_loader(left: Path, right: Path, disp: Path):
    def load() -> StereoSample:
        for p in (left, right, disp):
            if not p.is_file():
                raise InputError(f"uwstereo: missing {p}")
        d = read_pfm(disp)
        if d.ndim == 3:
            d = d[..., 0]
        d, gt_masked = clean_ground_truth(d, str(disp))
        l_img = read_image(left)
        return StereoSample(left=l_img, right=read_image(right), disparity=d,
                            calibration=nominal_calibration(l_img.shape[1], l_img.shape[0]),
                            source=f"uwstereo:{left}", meta={"calibration": "nominal (UWStereo ships none)", "gt_masked": gt_masked})
    return load


# --- FLSea -----------------------------------------------------------------------------------

FL_SPLITS = {"canyon": "Canyon", "rock": "Rock"}
FL_EXPECTED = ("ROOT/<canyon...|rock_garden...>/imgs/LFT/*.tif, imgs/RGT/*.tif, depth/LFT/<stem>_abs_depth.tif "
               "(or depth/ beside LFT/) and ROOT/calibration/calibration/{CameraParameters1,CameraParameters2,"
               "ExtrinsicParameters}.mat (or a calibration *.mat in the folder or above)")
_TIF = ("*.tif", "*.tiff")


def _find_up(start: Path, root: Path, pattern: str, exclude: str | None = None) -> Path | None:
    cur = start
    while True:
        found = sorted(p for p in cur.glob(pattern) if not (exclude and exclude in p.parent.name.lower()))
        if found:
            return found[0]
        if cur == root or root not in cur.parents:
            return None
        cur = cur.parent


def _right_name(name: str) -> list[str]:
    swapped = re.sub("LFT", "RGT", name)
    swapped2 = re.sub("(?i)left", "right", name)
    return [swapped, swapped2, name]


def _flsea_calibration(base: Path, root: Path) -> Path | None:
    """The release's calibration folder (CameraParameters1/2.mat, ExtrinsicParameters.mat), or a *.mat above."""
    for top in [root, *root.parents][:2]:
        for folder in (top / "calibration" / "calibration", top / "calibration"):
            if (folder / "CameraParameters1.mat").is_file():
                return folder
    return _find_up(base, root, "*.mat")


def open_flsea(root=None, translation_unit: str = "auto", **_: object) -> Dataset:
    """FLSea stereo, rectified on load; splits Canyon and Rock; ids ``<Split>/<path>/<stem>``."""
    root = require_root(root, "flsea", FL_EXPECTED)
    entries = []
    for left_dir in sorted(p for p in root.rglob("*") if p.is_dir() and p.name.lower() in ("lft", "left")):
        base = left_dir.parent
        split = next((v for k, v in FL_SPLITS.items() if k in base.relative_to(root.parent).as_posix().lower()), None)
        right_dir = next((base / n for n in ("RGT", "rgt", "right", "Right") if (base / n).is_dir()), None)
        depth_dir = next((d for d in [base / n for n in ("depth", "Depth", "LFT_depth", "depth_left")]
                          + [base.parent / "depth" / left_dir.name]  # the release: <seq>/imgs/LFT, <seq>/depth/LFT
                          if d.is_dir()), None)
        if split is None or right_dir is None or depth_dir is None:
            continue
        calib = _flsea_calibration(base, root)
        if calib is None:
            raise layout_error("flsea", root, FL_EXPECTED, f"pairs in {base} but no calibration: neither "
                               "calibration/calibration/CameraParameters1.mat ... nor a *.mat there or above")
        for left in sorted(f for pat in _TIF for f in left_dir.glob(pat)):
            right = next((right_dir / n for n in _right_name(left.name) if (right_dir / n).is_file()), None)
            depth = next(iter(sorted(f for pat in _TIF for f in depth_dir.glob(f"{left.stem}*{pat[1:]}"))), None)
            if right is None or depth is None:
                continue
            rel = base.relative_to(root).as_posix()
            sid = f"{split}/{rel}/{left.stem}" if rel != "." else f"{split}/{left.stem}"
            entries.append(Entry(sid, split, _raw_loader("flsea", left, right, depth, calib, "depth",
                                                         translation_unit)))
    if not entries:
        raise layout_error("flsea", root, FL_EXPECTED)
    return Dataset("flsea", f"flsea:{root}", entries, default_protocol="paper")


def _raw_loader(name: str, left: Path, right: Path, gt: Path, calib_path: Path, kind: str, unit: str,
                undistorted: bool = False, field_key: str | None = None):
    def load() -> StereoSample:
        rig = load_rig(calib_path, unit)
        if undistorted:  # the images were undistorted already: rectify without undistorting again
            rig = dataclasses.replace(rig, D1=np.zeros(5), D2=np.zeros(5))
        l_raw, r_raw = read_tiff(left), read_tiff(right)
        if l_raw.shape[:2] != r_raw.shape[:2]:
            raise InputError(f"{name}: {left.name} and {right.name} differ in size")
        h, w = l_raw.shape[:2]
        field = _read_field(gt, field_key)
        if field.shape != (h, w):
            raise InputError(f"{name}: {gt} is {field.shape[1]}x{field.shape[0]}, the images {w}x{h}")
        rect = rectification(rig, w, h)
        z = (rectified_depth_from_depth(field, rect) if kind == "depth"
             else rectified_depth_from_range(field, rect))
        disp = depth_to_disparity(z, rect.calibration)
        return StereoSample(
            left=to_rgb01(remap_image(l_raw, rect.map_left)), right=to_rgb01(remap_image(r_raw, rect.map_right)),
            disparity=disp, calibration=rect.calibration, source=f"{name}:{left}",
            meta={"rectified_from": str(calib_path), "translation_unit": rig.translation_unit,
                  "ground_truth": f"left {kind} (m) {gt.name}" + (f" [{field_key}]" if field_key else ""),
                  "distortion": "none (images already undistorted)" if undistorted else "from the calibration"})
    return load


def _read_field(path: Path, key: str | None = None) -> np.ndarray:
    """A depth or range map in metres from .tif, .npy or .mat (``key``, else the first 2-D numeric array)."""
    if path.suffix.lower() == ".npy":
        arr = np.load(path)
    elif path.suffix.lower() == ".mat":
        mat = read_mat(path)
        if key is not None:
            if key not in mat:
                raise InputError(f"{path}: no {key} in it (found {', '.join(sorted(mat)) or 'nothing'})")
            arrays = [mat[key]]
        else:
            arrays = [v for k, v in sorted(mat.items()) if isinstance(v, np.ndarray)
                      and v.ndim == 2 and np.issubdtype(v.dtype, np.number)]
        if not arrays:
            raise InputError(f"{path}: expected a 2-D numeric array (distance map) in the .mat")
        arr = arrays[0]
    else:
        arr = read_tiff(path)
        if arr.ndim == 3:
            arr = arr[..., 0]
    return np.asarray(arr, dtype=np.float32)


# --- SQUID -----------------------------------------------------------------------------------

SQ_EXPECTED = ("ROOT/<Site>/image_set_NN/LFT_<n>resizedUndistort.tif, RGT_<m>resizedUndistort.tif, "
               "distanceFromCamera.mat (dist_map_l) with <Site>/stereoParams*.mat exported as a struct; or "
               "ROOT/<Site>/ with LFT_*.tif, RGT_*.tif, left distance maps in distance*/LFT_*.mat|tif and a "
               "calibration *.mat in the site folder or its calib*/ folder")


def _frame_number(path: Path) -> int:
    m = re.search(r"_(\d+)", path.name)
    return int(m.group(1)) if m else -1


def _site_calibration(site: Path, unit: str) -> Path:
    """The first calibration .mat of a site that reads (a struct export before MATLAB objects)."""
    mats = sorted(site.glob("*.mat")) + sorted(site.glob("calib*/*.mat"))
    mats.sort(key=lambda p: (0 if "struct" in p.stem.lower() else 1, str(p)))
    if not mats:
        raise InputError(f"squid: site {site.name} has no calibration *.mat ({SQ_EXPECTED})")
    first_error = None
    for mat in mats:
        try:
            load_rig(mat, unit)
            return mat
        except InputError as exc:
            first_error = first_error or exc
    raise InputError(f"squid: {first_error}")


def open_squid(root=None, translation_unit: str = "auto", **_: object) -> Dataset:
    """SQUID stereo, rectified on load; splits are the sites; ids ``<Site>/<image set or stem>``."""
    root = require_root(root, "squid", SQ_EXPECTED)
    sites = sorted(p for p in root.iterdir() if p.is_dir())
    if any(root.rglob("LFT_*.tif")) and not any(any(s.rglob("LFT_*.tif")) for s in sites):
        sites = [root]
    entries, skipped = [], []
    for site in sites:
        release_sets = sorted(p for p in site.glob("image_set_*") if p.is_dir())
        dist_dirs = sorted(p for p in site.rglob("*") if p.is_dir() and p.name.lower().startswith("distance"))
        if not release_sets and not dist_dirs:
            continue
        calib = _site_calibration(site, translation_unit)
        for image_set in release_sets:  # one capture per set; the cameras number their frames separately
            lefts = sorted(image_set.glob("LFT_*.tif*"), key=_frame_number)
            rights = sorted(image_set.glob("RGT_*.tif*"), key=_frame_number)
            dist = image_set / "distanceFromCamera.mat"
            if not dist.is_file():
                skipped.append(f"{site.name}/{image_set.name} (no distanceFromCamera.mat)")
                continue
            if len(lefts) != 1 or len(rights) != 1:
                raise InputError(f"squid: {image_set}: expected one LFT_* and one RGT_* image beside "
                                 f"distanceFromCamera.mat, found {len(lefts)} and {len(rights)}")
            entries.append(Entry(f"{site.name}/{image_set.name}", site.name,
                                 _raw_loader("squid", lefts[0], rights[0], dist, calib, "range", translation_unit,
                                             undistorted="undistort" in lefts[0].name.lower(),
                                             field_key="dist_map_l")))
        for left in sorted(p for p in site.rglob("LFT_*.tif*") if not p.parent.name.lower().startswith("distance")
                           and not p.parent.name.startswith("image_set_")):
            right = left.with_name(left.name.replace("LFT_", "RGT_", 1))
            dist = next((d / f"{left.stem}{ext}" for d in dist_dirs for ext in (".mat", ".tif", ".tiff", ".npy")
                         if (d / f"{left.stem}{ext}").is_file()), None)
            if not right.is_file() or dist is None:
                continue
            entries.append(Entry(f"{site.name}/{left.stem}", site.name,
                                 _raw_loader("squid", left, right, dist, calib, "range", translation_unit)))
    if not entries:
        raise layout_error("squid", root, SQ_EXPECTED)
    return Dataset("squid", f"squid:{root}", entries, default_protocol="paper",
                   info={"skipped": skipped} if skipped else {})
