"""KITTI 2012 and 2015 stereo: PNG pairs, uint16/256 disparity with 0 invalid.

Layouts (from the KITTI devkits)::

    2015: ROOT/training/image_2/000000_10.png  image_3/000000_10.png
                        disp_occ_0/000000_10.png  disp_noc_0/000000_10.png
                        calib_cam_to_cam/000000.txt   (P_rect_02, P_rect_03)
    2012: ROOT/training/colored_0/000000_10.png  colored_1/000000_10.png
                        disp_occ/000000_10.png  disp_noc/000000_10.png
                        calib/000000.txt              (P0 .. P3)

``ROOT`` may also be the ``training`` folder itself. The ground truth is the
``occ`` map (all pixels with ground truth); ``meta["noc"]`` marks the pixels
of the ``noc`` map, used by non-occluded protocols. The baseline is
``(P_left[0,3] - P_right[0,3]) / fx``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ...errors import InputError
from ...io import read_image, read_kitti_disparity
from ...sample import Calibration, StereoSample
from .base import Dataset, Entry, clean_ground_truth, layout_error, nominal_calibration, require_root

LAYOUTS = {
    "kitti15": {"left": ["image_2"], "right": ["image_3"], "occ": "disp_occ_0", "noc": "disp_noc_0",
                "calib": "calib_cam_to_cam", "P": ("P_rect_02", "P_rect_03")},
    # colored_0/1 are the colour pair in the grey pair's rectified geometry (P0/P1 per the devkit);
    # grey image_0/1 are used when the colour images are absent.
    "kitti12": {"left": ["colored_0", "image_0"], "right": ["colored_1", "image_1"], "occ": "disp_occ",
                "noc": "disp_noc", "calib": "calib", "P": ("P0", "P1")},
}


def _read_projection(path: Path, keys: tuple[str, str]) -> Calibration:
    if not path.is_file():
        raise InputError(f"kitti: calibration not found: {path} (expected lines {keys[0]}: and {keys[1]}:)")
    rows: dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        if ":" in line:
            k, v = line.split(":", 1)
            try:
                rows[k.strip()] = np.array([float(x) for x in v.split()])
            except ValueError:
                continue
    if keys[0] not in rows or keys[1] not in rows or rows[keys[0]].size != 12:
        raise InputError(f"kitti: {path}: expected 3x4 projection lines {keys[0]}: and {keys[1]}:")
    pl, pr = rows[keys[0]].reshape(3, 4), rows[keys[1]].reshape(3, 4)
    fx = pl[0, 0]
    return Calibration(fx=fx, fy=pl[1, 1], cx=pl[0, 2], cy=pl[1, 2], baseline=(pl[0, 3] - pr[0, 3]) / fx)


def open_kitti(root=None, version: str = "kitti15", **_: object) -> Dataset:
    """KITTI training pairs with ground truth. Split: ``training``; ids ``000000_10``."""
    lay = LAYOUTS[version]
    expected = (f"ROOT/training/{lay['left'][0]}/*_10.png, {lay['right'][0]}/, {lay['occ']}/, "
                f"{lay['noc']}/ [and {lay['calib']}/]")
    root = require_root(root, version, expected)
    base = root / "training" if (root / "training").is_dir() else root
    left_dir = next((base / d for d in lay["left"] if (base / d).is_dir()), None)
    right_dir = next((base / d for d in lay["right"] if (base / d).is_dir()), None)
    occ_dir = base / lay["occ"]
    if left_dir is None or right_dir is None or not occ_dir.is_dir():
        raise layout_error(version, root, expected)
    entries = []
    for disp in sorted(occ_dir.glob("*_10.png")):
        sid = disp.stem
        frame = re.sub(r"_10$", "", sid)
        paths = {
            "left": left_dir / disp.name, "right": right_dir / disp.name, "occ": disp,
            "noc": base / lay["noc"] / disp.name, "calib": base / lay["calib"] / f"{frame}.txt",
        }
        entries.append(Entry(sid, "training", _loader(paths, lay["P"], version)))
    if not entries:
        raise layout_error(version, root, expected, f"no *_10.png in {occ_dir}")
    calib_dir = base / lay["calib"]
    return Dataset(version, f"{version}:{root}", entries, default_protocol="kitti",
                   info={"calibration": str(calib_dir) if calib_dir.is_dir() else
                         f"nominal: {calib_dir.name}/ is a separate download, not needed for disparity metrics"})


def _loader(paths: dict[str, Path], keys: tuple[str, str], version: str):
    def load() -> StereoSample:
        for k in ("left", "right"):
            if not paths[k].is_file():
                raise InputError(f"{version}: {k} image not found: {paths[k]}")
        disp = read_kitti_disparity(paths["occ"])
        disp, gt_masked = clean_ground_truth(disp, str(paths["occ"]))
        meta = {"gt_masked": gt_masked}
        if paths["noc"].is_file():
            meta["noc"] = np.isfinite(read_kitti_disparity(paths["noc"]))
        left = read_image(paths["left"])
        if paths["calib"].is_file():
            calib = _read_projection(paths["calib"], keys)
            meta["calibration"] = str(paths["calib"])
        else:  # the calibration is a separate download; disparity is scored without it
            calib = nominal_calibration(left.shape[1], left.shape[0])
            meta["calibration"] = f"nominal ({paths['calib'].parent.name}/ not found; disparity metrics do not use it)"
        return StereoSample(left=left, right=read_image(paths["right"]), disparity=disp, calibration=calib,
                            source=f"{version}:{paths['left']}", meta=meta)
    return load
