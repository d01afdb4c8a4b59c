"""`aquastereo check DIR`: integrity, checksums, LR consistency and value ranges of a store."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..geometry import lr_consistency
from .images import read_image, read_mask
from .pfm import read_pfm
from .store import DATASET_JSON, PARTIAL, SAMPLES, read_manifest, sha256_file


@dataclass
class CheckReport:
    root: str
    samples: int = 0
    problems: list[str] = field(default_factory=list)
    lr: list[dict[str, float]] = field(default_factory=list)
    disparity_range: tuple[float, float] = (float("nan"), float("nan"))
    valid_fraction: float = float("nan")
    water_types: dict[str, int] = field(default_factory=dict)
    renderers: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> dict[str, Any]:
        we = [x["warp_error"] for x in self.lr if x["n"]]
        bp = [x["break_px"] for x in self.lr if x["n"]]
        return {
            "warp_error_mean": float(np.mean(we)) if we else float("nan"),
            "break_px_mean": float(np.mean(bp)) if bp else float("nan"),
            "break_px_max": float(np.max(bp)) if bp else float("nan"),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"root": self.root, "ok": self.ok, "samples": self.samples, "problems": self.problems,
                "lr_consistency": self.summary(), "disparity_range": list(self.disparity_range),
                "valid_fraction": self.valid_fraction, "water_types": self.water_types, "renderers": self.renderers}

    def to_text(self) -> str:
        s = self.summary()
        lines = [
            f"dataset      {self.root}",
            f"samples      {self.samples}",
            f"integrity    {'ok' if self.ok else f'{len(self.problems)} problem(s)'}",
            f"warp error   {s['warp_error_mean']:.4f} mean (sRGB, [0,1])",
            f"break px     {s['break_px_mean']:.3f} mean, {s['break_px_max']:.3f} max (per 100 px, > 0.1)",
            f"disparity    {self.disparity_range[0]:.2f} .. {self.disparity_range[1]:.2f} px",
            f"valid        {100 * self.valid_fraction:.1f} % of pixels",
            f"water types  {', '.join(f'{k}: {v}' for k, v in sorted(self.water_types.items()))}",
            f"renderers    {', '.join(f'{k}: {v}' for k, v in sorted(self.renderers.items()))}",
        ]
        lines += [f"problem      {p}" for p in self.problems[:50]]
        if len(self.problems) > 50:
            lines.append(f"problem      ... and {len(self.problems) - 50} more")
        return "\n".join(lines)


def check_dataset(root: str | Path, recompute_lr: bool = True) -> CheckReport:
    """Verify every manifest line's files and checksums, find orphans, recompute LR consistency."""
    root = Path(root)
    if not (root / DATASET_JSON).is_file():
        raise InputError(f"{root} is not an AquaStereo dataset (no {DATASET_JSON})")
    report = CheckReport(str(root))
    lines = read_manifest(root)
    report.samples = len(lines)
    seen = set()
    lo, hi, valid_px, total_px = np.inf, -np.inf, 0, 0
    water, renderers = Counter(), Counter()
    for line in lines:
        sid = line.get("id")
        if sid in seen:
            report.problems.append(f"{sid}: listed twice in the manifest")
        seen.add(sid)
        files_ok = True
        for name, entry in sorted(line.get("files", {}).items()):
            path = root / entry["path"]
            if not path.is_file():
                report.problems.append(f"{sid}: missing {entry['path']}")
                files_ok = False
            elif sha256_file(path) != entry["sha256"]:
                report.problems.append(f"{sid}: checksum mismatch in {entry['path']}")
                files_ok = False
        water[line.get("condition", {}).get("water_type", "?")] += 1
        renderers[line.get("renderer", {}).get("name", "?")] += 1
        if not files_ok:
            continue
        folder = root / SAMPLES / sid
        disp = read_pfm(folder / "disparity.pfm")
        valid = read_mask(folder / "valid.png")
        if np.isfinite(disp).any():
            lo, hi = min(lo, float(np.nanmin(disp))), max(hi, float(np.nanmax(disp)))
        valid_px += int(valid.sum())
        total_px += valid.size
        if recompute_lr:
            lr = lr_consistency(read_image(folder / "left.png"), read_image(folder / "right.png"), disp, valid).to_dict()
            recorded = line.get("lr_consistency", {})
            if recorded and abs(recorded.get("break_px", 0) - lr["break_px"]) > 1e-6 * max(1, lr["break_px"]):
                report.problems.append(f"{sid}: LR consistency differs from the manifest "
                                       f"({lr['break_px']:.4f} vs {recorded['break_px']:.4f} break px)")
            report.lr.append(lr)
        elif "lr_consistency" in line:
            report.lr.append(line["lr_consistency"])
    samples_dir = root / SAMPLES
    if samples_dir.is_dir():
        for folder in sorted(samples_dir.iterdir()):
            if folder.name not in seen:
                report.problems.append(f"orphan folder {SAMPLES}/{folder.name} (not in the manifest)")
    if (root / PARTIAL).exists() and any((root / PARTIAL).iterdir()):
        report.problems.append(f"partial samples left in {PARTIAL}/ (an interrupted run; rerun generate to finish)")
    info = json.loads((root / DATASET_JSON).read_text())
    if info.get("num_samples") is not None and info["num_samples"] != len(lines):
        report.problems.append(f"{len(lines)} of {info['num_samples']} planned samples complete (rerun generate to resume)")
    report.disparity_range = (lo, hi) if np.isfinite(lo) else (float("nan"), float("nan"))
    report.valid_fraction = valid_px / total_px if total_px else float("nan")
    report.water_types, report.renderers = dict(water), dict(renderers)
    return report
