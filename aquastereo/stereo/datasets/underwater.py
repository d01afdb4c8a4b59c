"""The underwater benchmarks: UWStereo, FLSea stereo, SQUID.

None of these documents its on-disk layout precisely, so each loader checks
what it finds against the layout written here and says what it expected.

UWStereo (PFM disparity, PNG pairs). The release keeps its split lists
``all_test.txt`` / ``all_train.txt`` in ``uwstereo/`` and names paths inside
``uwstereo/UWScene/``; ROOT may be either folder. A list line is three
whitespace-separated paths, ``left right disparity`` (as the authors' loader
splits it). Also read: per-split lists ``ROOT/<Split>.txt`` or
``ROOT/lists/<Split>.txt`` (Coral, Default, Industry, Ship), and the folders
as extracted, ``.../<...split name...>/.../{images/left,images/right,disparity}``
with matching stems, the split read from the path. Every list line is checked
when the dataset opens. UWStereo ships no calibration: samples carry a nominal
one and say so (``meta["calibration"] = "nominal"``). Negative ground truth,
which the authors' evaluation counts, is kept as released in
``meta["gt_released"]`` for protocol ``paper-uwstereo``.

FLSea stereo (raw TIFF pairs + calibration .mat + left depth in metres).
``ROOT/<...canyon...|...rock...>/...`` holding ``LFT/*.tif`` and ``RGT/*.tif``
(or ``left/`` ``right/``) with the same names (``LFT``/``RGT`` swapped in the
file name where present), left depth in a sibling ``depth/`` folder as
``<left stem>*.tif`` or the release's ``<seq>/depth/LFT/`` (folders under a
``depth`` folder are depth maps, never image pairs), and the calibration: the
release's ``calibration/calibration/CameraParameters{1,2}.mat`` +
``ExtrinsicParameters.mat`` (each variable found whatever its name) or one
``*.mat`` in the folder or above. The pair is rectified with the calibration;
the depth is carried into the rectified camera and then converted,
``d = f_rect * B / z``. Left-image folders that cannot be paired are listed in
``info["skipped"]`` with the reason.

SQUID (Berman et al. 2020). The release: ``ROOT/<Site>/image_set_NN/`` with one
``LFT_*`` and one ``RGT_*`` TIFF (the ``resizedUndistort`` ones where raw ones
lie beside them) and ``distanceFromCamera.mat`` (``dist_map_l``, metres along
the ray) or, where that is missing, ``xyzPoints.mat`` (H x W x 3 points in the
calibration's unit, used only if they project onto the left image's own
pixels); and ``<Site>/stereoParams*.mat``, MATLAB's ``stereoParameters``
object as released (read with mat-io) or a struct export. Also read:
``ROOT/<Site>/`` with ``LFT_*.tif``/``RGT_*.tif`` pairs and left distance maps
in a folder whose name starts with ``distance`` (``LFT_*.mat`` with one 2-D
array, or ``.tif``). Range becomes planar depth in the rectified camera before
disparity.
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
UW_EXPECTED = ("the release: uwstereo/all_test.txt, all_train.txt (lines 'left right disparity', paths relative "
               "to uwstereo/UWScene/) with ROOT = uwstereo or uwstereo/UWScene; or ROOT/<Split>.txt or "
               "ROOT/lists/<Split>.txt; or folders "
               "ROOT/<coral reef|default|industry|ship split ...>/.../images/left, images/right, disparity/*.pfm")
UW_RELEASE_LISTS = {"test": "all_test.txt", "train": "all_train.txt"}
UW_SCENE_FOLDER = "UWScene"  # the release's lists sit beside it and name paths inside it
# A list line with spaces inside its paths ("coral reef/coral/images/left/x.png"), tried only when the
# whitespace split does not give three fields (the paths are checked like any line's).
_UW_LINE = re.compile(r"^\s*(.+?\.(?:png|jpe?g))\s+(.+?\.(?:png|jpe?g))\s+(.+?\.(?:pfm|png))\s*$", re.IGNORECASE)


def _uw_split(text: str) -> str | None:
    low = text.lower()
    for key, name in UW_SPLITS.items():
        if key in low:
            return name
    return None


def _uw_lines(lst: Path) -> list[tuple[int, list[str]]]:
    """(line number, [left, right, disparity]) of a list file; blank lines and '#' comments skipped."""
    out = []
    for n, line in enumerate(lst.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 3:
            m = _UW_LINE.match(line)
            fields = [g.strip() for g in m.groups()] if m else fields
        out.append((n, fields))
    return out


def _uw_list_base(lst: Path, root: Path, lines: list[tuple[int, list[str]]]) -> Path:
    """The folder a list's paths are relative to: the release's UWScene/ beside the list, the list's own
    folder, or ROOT, whichever holds the first line's left image."""
    candidates = []
    for c in (lst.parent / UW_SCENE_FOLDER, lst.parent, root):
        if c not in candidates:
            candidates.append(c)
    n, fields = lines[0]
    for base in candidates:
        if len(fields) == 3 and (base / fields[0]).is_file():
            return base
    return candidates[0] if candidates[0].is_dir() else root


def _uw_list_entries(root: Path, lst: Path, split_from_list: str | None) -> tuple[list[Entry], Path]:
    lines = _uw_lines(lst)
    if not lines:
        raise InputError(f"uwstereo: {lst} names no pairs")
    base = _uw_list_base(lst, root, lines)
    entries = []
    for n, fields in lines:
        if len(fields) != 3:
            raise InputError(f"uwstereo: {lst}:{n}: expected 3 fields 'left right disparity', got {len(fields)}: "
                             f"{' '.join(fields)!r}")
        left, right, disp = (base / f for f in fields)
        for p in (left, right, disp):
            if not p.is_file():
                raise InputError(f"uwstereo: {lst}:{n} names {p}, which is not there (paths are read relative "
                                 f"to {base})")
        split = split_from_list or _uw_split(fields[0])
        if split is None:
            raise InputError(f"uwstereo: {lst}:{n}: no split (coral, default, industry, ship) in {fields[0]!r}")
        entries.append(Entry(f"{split}/{Path(fields[0]).stem}", split, _uw_loader(left, right, disp)))
    return entries, base


def _uw_release_lists(root: Path) -> dict[str, Path]:
    """The release's all_test.txt / all_train.txt: in ROOT, or beside ROOT when ROOT is UWScene/."""
    for folder in (root, root.parent):
        found = {k: folder / v for k, v in UW_RELEASE_LISTS.items() if (folder / v).is_file()}
        if found and (folder == root or root.name == UW_SCENE_FOLDER):
            return found
    return {}


def open_uwstereo(root=None, split_list: str = "auto", **_: object) -> Dataset:
    """UWStereo pairs; splits Coral, Default, Industry, Ship; ids ``<Split>/<stem>``.

    ``split_list``: ``auto`` (the paper's ``all_test.txt`` when the release's lists are there),
    ``test``, ``train``, or ``none`` (every pair found in the folders).
    """
    root = require_root(root, "uwstereo", UW_EXPECTED)
    if split_list not in ("auto", "none", *UW_RELEASE_LISTS):
        raise InputError(f"uwstereo: split_list must be auto, test, train or none, got {split_list!r}")
    entries: list[Entry] = []
    used, base = "folders (every pair found)", None
    release = _uw_release_lists(root)
    per_split = [p for d in (root, root / "lists", root / "splits") if d.is_dir()
                 for p in sorted(d.glob("*.txt")) if _uw_split(p.stem)]
    if split_list in UW_RELEASE_LISTS and split_list not in release:
        raise InputError(f"uwstereo: split_list={split_list} needs {UW_RELEASE_LISTS[split_list]} in {root} "
                         f"(or beside it when ROOT is {UW_SCENE_FOLDER}/), which is not there")
    if split_list != "none" and release:
        key = "test" if split_list == "auto" else split_list
        if key not in release:
            raise InputError(f"uwstereo: {root} has {', '.join(p.name for p in release.values())} but no "
                             f"{UW_RELEASE_LISTS[key]}; pass split_list=train or split_list=none")
        entries, base = _uw_list_entries(root, release[key], None)
        used = str(release[key])
    elif split_list != "none" and per_split:
        for lst in per_split:
            found, base = _uw_list_entries(root, lst, _uw_split(lst.stem))
            entries += found
        used = ", ".join(str(p) for p in per_split)
    else:
        scene = root / UW_SCENE_FOLDER if (root / UW_SCENE_FOLDER).is_dir() else root
        for disp_dir in sorted(scene.rglob("disparity")):
            base_dir = disp_dir.parent
            split = _uw_split(base_dir.relative_to(scene).as_posix())
            left_dir = next((d for d in (base_dir / "images" / "left", base_dir / "left") if d.is_dir()), None)
            right_dir = next((d for d in (base_dir / "images" / "right", base_dir / "right") if d.is_dir()), None)
            if split is None or left_dir is None or right_dir is None:
                continue
            for disp in sorted(disp_dir.glob("*.pfm")):
                entries.append(Entry(f"{split}/{disp.stem}", split,
                                     _uw_loader(left_dir / f"{disp.stem}.png", right_dir / f"{disp.stem}.png", disp)))
    if not entries:
        raise layout_error("uwstereo", root, UW_EXPECTED)
    order = list(UW_SPLITS.values())
    entries.sort(key=lambda e: (order.index(e.split), e.id))
    info = {"split_list": used}
    if base is not None:
        info["list_paths_relative_to"] = str(base)
    return Dataset("uwstereo", f"uwstereo:{root}", entries, default_protocol="paper", info=info)


def _uw_loader(left: Path, right: Path, disp: Path):
    def load() -> StereoSample:
        for p in (left, right, disp):
            if not p.is_file():
                raise InputError(f"uwstereo: missing {p}")
        raw = read_pfm(disp)
        if raw.ndim == 3:
            raw = raw[..., 0]
        d, gt_masked = clean_ground_truth(raw, str(disp))
        l_img = read_image(left)
        meta = {"calibration": "nominal (UWStereo ships none)", "gt_masked": gt_masked}
        if gt_masked["negative"]:  # the authors' evaluation counts these: kept for protocol paper-uwstereo
            meta["gt_released"] = np.where(np.isfinite(raw), raw, np.nan).astype(np.float32)
        return StereoSample(left=l_img, right=read_image(right), disparity=d,
                            calibration=nominal_calibration(l_img.shape[1], l_img.shape[0]),
                            source=f"uwstereo:{left}", meta=meta)
    return load


# --- FLSea -----------------------------------------------------------------------------------

FL_SPLITS = {"canyon": "Canyon", "rock": "Rock"}
FL_EXPECTED = ("ROOT/<canyon...|rock_garden...>/imgs/LFT/*.tif, imgs/RGT/*.tif, depth/LFT/<stem>_abs_depth.tif "
               "(or depth/ beside LFT/) and ROOT/calibration/calibration/{CameraParameters1,CameraParameters2,"
               "ExtrinsicParameters}.mat (or a calibration *.mat in the folder or above)")
_TIF = ("*.tif", "*.tiff")
_FL_DEPTH_FOLDERS = {"depth", "depths", "lft_depth", "depth_left"}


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
    entries, skipped = [], []
    for left_dir in sorted(p for p in root.rglob("*") if p.is_dir() and p.name.lower() in ("lft", "left")):
        base = left_dir.parent
        rel_parts = [part.lower() for part in left_dir.relative_to(root).parts[:-1]]
        if any(part in _FL_DEPTH_FOLDERS for part in rel_parts):
            continue  # the release's <seq>/depth/LFT holds depth maps, not images
        split = next((v for k, v in FL_SPLITS.items() if k in base.relative_to(root.parent).as_posix().lower()), None)
        right_dir = next((base / n for n in ("RGT", "rgt", "right", "Right") if (base / n).is_dir()), None)
        depth_dir = next((d for d in [base / n for n in ("depth", "Depth", "LFT_depth", "depth_left")]
                          + [base.parent / "depth" / left_dir.name]  # the release: <seq>/imgs/LFT, <seq>/depth/LFT
                          if d.is_dir()), None)
        if split is None or right_dir is None or depth_dir is None:
            why = ("no canyon or rock in its path" if split is None else
                   "no RGT/right folder beside it" if right_dir is None else
                   "no depth folder (depth/ beside it or ../depth/LFT)")
            skipped.append(f"{left_dir.relative_to(root)} ({why})")
            continue
        calib = _flsea_calibration(base, root)
        if calib is None:
            raise layout_error("flsea", root, FL_EXPECTED, f"pairs in {base} but no calibration: neither "
                               "calibration/calibration/CameraParameters1.mat ... nor a *.mat there or above")
        unpaired = 0
        for left in sorted(f for pat in _TIF for f in left_dir.glob(pat)):
            right = next((right_dir / n for n in _right_name(left.name) if (right_dir / n).is_file()), None)
            depth = next(iter(sorted(f for pat in _TIF for f in depth_dir.glob(f"{left.stem}*{pat[1:]}"))), None)
            if right is None or depth is None:
                unpaired += 1
                continue
            rel = base.relative_to(root).as_posix()
            sid = f"{split}/{rel}/{left.stem}" if rel != "." else f"{split}/{left.stem}"
            entries.append(Entry(sid, split, _raw_loader("flsea", left, right, depth, calib, "depth",
                                                         translation_unit)))
        if unpaired:
            skipped.append(f"{unpaired} image(s) in {left_dir.relative_to(root)} without a right image or depth map")
    if not entries:
        raise layout_error("flsea", root, FL_EXPECTED, (f"left-image folders it could not pair: {'; '.join(skipped[:3])}"
                                                        if skipped else None))
    return Dataset("flsea", f"flsea:{root}", entries, default_protocol="paper",
                   info={"skipped": skipped} if skipped else {})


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
        field = (_range_from_points(gt, rig, h, w, name) if kind == "points" else _read_field(gt, field_key))
        if field.shape != (h, w):
            raise InputError(f"{name}: {gt} is {field.shape[1]}x{field.shape[0]}, the images {w}x{h}")
        rect = rectification(rig, w, h)
        z = (rectified_depth_from_depth(field, rect) if kind == "depth"
             else rectified_depth_from_range(field, rect))  # range maps and point clouds (as their range)
        disp = depth_to_disparity(z, rect.calibration)
        return StereoSample(
            left=to_rgb01(remap_image(l_raw, rect.map_left)), right=to_rgb01(remap_image(r_raw, rect.map_right)),
            disparity=disp, calibration=rect.calibration, source=f"{name}:{left}",
            meta={"rectified_from": str(calib_path), "translation_unit": rig.translation_unit,
                  "ground_truth": (f"left range (m) = |xyzPoints| of {gt.name}, in the calibration's unit "
                                   f"({rig.translation_unit}), on the left image grid" if kind == "points" else
                                   f"left {kind} (m) {gt.name}" + (f" [{field_key}]" if field_key else "")),
                  "distortion": "none (images already undistorted)" if undistorted else "from the calibration"})
    return load


def _range_from_points(path: Path, rig, h: int, w: int, name: str) -> np.ndarray:
    """Range in metres from a MATLAB ``xyzPoints`` cloud (H x W x 3, the calibration's unit, camera 1's frame).

    The cloud is used only when it lies on the left image's own grid: each point must project through the
    left camera (``K1``, the images being undistorted) onto the pixel that holds it. A cloud on MATLAB's
    rectified grid (another crop and rotation) fails that test and is refused, never resampled by guess.
    """
    mat = read_mat(path)
    arrays = [v for k, v in sorted(mat.items(), key=lambda kv: kv[0] != "xyzPoints")
              if isinstance(v, np.ndarray) and v.ndim == 3 and v.shape[2] == 3 and np.issubdtype(v.dtype, np.number)]
    if not arrays:
        raise InputError(f"{name}: {path}: expected xyzPoints, an H x W x 3 array of 3-D points")
    xyz = np.asarray(arrays[0], dtype=np.float64)
    if xyz.shape[:2] != (h, w):
        raise InputError(f"{name}: {path}: xyzPoints is {xyz.shape[1]}x{xyz.shape[0]}, the left image {w}x{h}: "
                         "the cloud is on another grid (MATLAB's rectified view?); export distanceFromCamera.mat")
    ok = np.isfinite(xyz).all(axis=2) & (xyz[..., 2] > 0)
    if not ok.any():
        raise InputError(f"{name}: {path}: xyzPoints holds no finite point in front of the camera")
    v, u = np.nonzero(ok)
    p = xyz[v, u]
    K = rig.K1
    pu = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 1] * p[:, 1] / p[:, 2] + K[0, 2]
    pv = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    miss = float(np.median(np.hypot(pu - u, pv - v)))
    if miss > 1.0:
        raise InputError(f"{name}: {path}: xyzPoints do not project onto their own pixels through the left "
                         f"camera (median {miss:.1f} px off): they are not on the left image grid (MATLAB's "
                         "rectified frame?); export distanceFromCamera.mat (dist_map_l) instead")
    scale = 1e-3 if rig.translation_unit == "mm" else 1.0
    rng = np.full((h, w), np.nan, np.float32)
    rng[ok] = (np.linalg.norm(p, axis=1) * scale).astype(np.float32)
    return rng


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
               "distanceFromCamera.mat (dist_map_l) or xyzPoints.mat, with <Site>/stereoParams*.mat (the MATLAB "
               "object as released, or a struct export); or "
               "ROOT/<Site>/ with LFT_*.tif, RGT_*.tif, left distance maps in distance*/LFT_*.mat|tif and a "
               "calibration *.mat in the site folder or its calib*/ folder")


def _frame_number(path: Path) -> int:
    m = re.search(r"_(\d+)", path.name)
    return int(m.group(1)) if m else -1


def _squid_view(image_set: Path, prefix: str) -> list[Path]:
    """The images of one camera in a SQUID image set: the undistorted ones when there are also raw ones."""
    found = sorted(image_set.glob(f"{prefix}*.tif*"), key=_frame_number)
    undistorted = [p for p in found if "undistort" in p.name.lower()]
    return undistorted or found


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
            dist, points = image_set / "distanceFromCamera.mat", image_set / "xyzPoints.mat"
            if not dist.is_file() and not points.is_file():
                raise InputError(f"squid: {image_set}: no distance map in any known form (expected "
                                 "distanceFromCamera.mat with dist_map_l, or xyzPoints.mat)")
            lefts, rights = _squid_view(image_set, "LFT_"), _squid_view(image_set, "RGT_")
            if len(lefts) != 1 or len(rights) != 1:
                skipped.append(f"{site.name}/{image_set.name} ({len(lefts)} LFT_* and {len(rights)} RGT_* images: "
                               "cannot tell which pair the distance map belongs to)")
                continue
            undistorted = "undistort" in lefts[0].name.lower()
            loader = (_raw_loader("squid", lefts[0], rights[0], dist, calib, "range", translation_unit,
                                  undistorted=undistorted, field_key="dist_map_l") if dist.is_file() else
                      _raw_loader("squid", lefts[0], rights[0], points, calib, "points", translation_unit,
                                  undistorted=undistorted))
            entries.append(Entry(f"{site.name}/{image_set.name}", site.name, loader))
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
