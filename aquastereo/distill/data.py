"""Geometry-sharing pairs: each underwater sample of a store with the clean pair it was rendered from.

A store written by ``aquastereo generate`` keeps per sample the underwater
pair (``left.png``, ``right.png``), its clean source (``clean_left.png``,
``clean_right.png``), the shared disparity D_GT (``disparity.pfm``,
``valid.png``) and the calibration. :class:`GeometryPairs` yields, per
sample, one random crop of all of them plus each view's range in metres
(from D_GT and the calibration; the right view's by rasterising the left
disparity, holes filled with the farthest range), which the turbidity and
attenuation perturbations need.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from ..geometry import depth_to_range, disparity_to_depth, right_view_disparity
from ..io import read_image
from ..io.store import MANIFEST, read_manifest
from ..sample import Calibration

CLEAN = ("clean_left.png", "clean_right.png")


def store_root(spec: str) -> Path:
    """``aquastereo:DIR`` (or a bare DIR) -> DIR; other dataset specs carry no clean-source link."""
    name, sep, rest = spec.partition(":")
    if sep and name in ("aquastereo", "store"):
        root = Path(rest)
    elif sep and len(name) > 1:
        raise InputError(f"distillation data must be dataset stores from generate (aquastereo:DIR), got {spec!r}: "
                         "only they link each underwater pair to its clean source")
    else:
        root = Path(spec)
    if not (root / MANIFEST).is_file():
        raise InputError(f"{root} is not a dataset store (no manifest.jsonl): make one with aquastereo generate")
    return root


def ranges(disparity: np.ndarray, calib: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Per-view range (m) from the left disparity; unknown pixels take the view's largest range."""
    left = depth_to_range(disparity_to_depth(disparity, calib), calib)
    d_right, _ = right_view_disparity(disparity, doffs=calib.doffs)
    right_cal = dataclasses.replace(calib, cx=calib.cx + calib.doffs)  # the right camera's principal point
    right = depth_to_range(disparity_to_depth(d_right, right_cal), right_cal)
    out = []
    for r in (left, right):
        far = np.nanmax(r) if np.isfinite(r).any() else 10.0
        out.append(np.where(np.isfinite(r), r, far).astype(np.float32))
    return out[0], out[1]


class GeometryPairs(torch.utils.data.Dataset):
    """(clean pair, underwater pair, D_GT, validity, ranges) crops from one or more stores."""

    def __init__(self, specs: list[str], crop: tuple[int, int], seed: int = 0,
                 limits: tuple[float, float, float, float] = (192.0, 384.0, 700.0, 700.0)) -> None:
        self.crop, self.seed, self.limits, self.epoch = tuple(crop), seed, limits, 0
        self.items: list[tuple[Path, dict]] = []
        for spec in specs:
            root = store_root(spec)
            lines = sorted(read_manifest(root), key=lambda x: x["id"])
            if not lines:
                raise InputError(f"{root}: the store has no complete sample")
            for line in lines:
                names = {Path(rec.get("path", "")).name for rec in (line.get("files") or {}).values()
                         if isinstance(rec, dict)}
                missing = [n for n in CLEAN if n not in names]
                if missing:
                    raise InputError(f"{root}: sample {line['id']} has no clean source pair ({', '.join(missing)} "
                                     "not in its manifest line); distillation needs stores that keep it")
                if "calibration" not in line:
                    raise InputError(f"{root}: sample {line['id']} has no calibration")
                self.items.append((root, line))

    def __len__(self) -> int:
        return len(self.items)

    def load(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i`` whole (no crop), as float32 arrays."""
        from ..stereo.datasets.store import sample_file, sample_loader

        root, line = self.items[i]
        sample = sample_loader(root, line)()  # the evaluation loader's own checks and ground-truth cleaning
        clean = [read_image(sample_file(root, line, name)) for name in CLEAN]
        disp = sample.disparity
        valid = np.isfinite(disp) & (sample.valid if sample.valid is not None else True)
        range_l, range_r = ranges(disp, sample.calibration)
        out = {"clean_left": clean[0], "clean_right": clean[1], "left": sample.left, "right": sample.right,
               "disp": np.nan_to_num(disp, nan=0.0), "valid": valid, "range_left": range_l, "range_right": range_r}
        shapes = {v.shape[:2] for v in out.values()}
        if len(shapes) != 1:
            raise InputError(f"{root}: sample {line['id']}: its files differ in size ({sorted(shapes)})")
        return out

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        arrays = self.load(i)
        h, w = arrays["disp"].shape
        ch, cw = self.crop
        if h < ch or w < cw:
            root, line = self.items[i]
            raise InputError(f"{root}: sample {line['id']} is {h} x {w}, smaller than the crop {ch} x {cw}")
        g = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, i]))
        y0, x0 = int(g.integers(0, h - ch + 1)), int(g.integers(0, w - cw + 1))
        out = {}
        for k, a in arrays.items():
            a = np.ascontiguousarray(a[y0:y0 + ch, x0:x0 + cw])
            t = torch.from_numpy(a)
            out[k] = t.permute(2, 0, 1).float() if t.dim() == 3 else t[None]
        out["valid"] = out["valid"].bool()
        out["disp"] = out["disp"].float()
        out["limits"] = torch.tensor(self.limits, dtype=torch.float32)
        return out
