"""`aquastereo check DIR`: integrity, checksums, LR consistency and value ranges of a store.

It lives above ``io`` because it measures LR consistency with ``geometry`` (``io`` imports only ``sample``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .io.images import read_image, read_mask
from .io.pfm import read_pfm
from .io.store import (CLAIMS, DATASET_JSON, PARTIAL, SAMPLES, claim_holder, read_dataset_json, rebuild_dataset_json,
                    repair_manifest, scan_manifest, sha256_file, unlisted_folders)

REQUIRED = ("left.png", "right.png", "disparity.pfm", "valid.png")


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
    in_progress: list[str] = field(default_factory=list)
    modes: dict[str, int] = field(default_factory=dict)
    physical_lr: list[dict[str, float]] = field(default_factory=list)
    realism: dict[str, dict[str, float]] = field(default_factory=dict)
    observability: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self, lr: list[dict[str, float]] | None = None) -> dict[str, Any]:
        lr = self.lr if lr is None else lr
        number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)  # noqa: E731 - null stays out
        we = [x["warp_error"] for x in lr if x.get("n") and number(x.get("warp_error"))]
        bp = [x["break_px"] for x in lr if x.get("n") and number(x.get("break_px"))]
        return {
            "warp_error_mean": float(np.mean(we)) if we else float("nan"),
            "break_px_mean": float(np.mean(bp)) if bp else float("nan"),
            "break_px_max": float(np.max(bp)) if bp else float("nan"),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"root": self.root, "ok": self.ok, "samples": self.samples, "problems": self.problems,
                "lr_consistency": self.summary(), "disparity_range": list(self.disparity_range),
                "valid_fraction": self.valid_fraction, "water_types": self.water_types, "renderers": self.renderers,
                "in_progress": self.in_progress, "data_modes": self.modes,
                "physical_lr_consistency": self.summary(self.physical_lr) if self.physical_lr else None,
                "observability": self.observability,
                **({"realism": self.realism} if self.realism else {})}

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
            f"observable   {observability_text(self.observability)}",
            f"water types  {', '.join(f'{k}: {v}' for k, v in sorted(self.water_types.items()))}",
            f"renderers    {', '.join(f'{k}: {v}' for k, v in sorted(self.renderers.items()))}",
            f"data modes   {', '.join(f'{k}: {v}' for k, v in sorted(self.modes.items()))}",
        ]
        if self.physical_lr:
            p = self.summary(self.physical_lr)
            lines.insert(5, f"  physical   {p['warp_error_mean']:.4f} warp error, {p['break_px_mean']:.3f} break px mean "
                            "(the physical pairs the refiner started from)")
        if self.in_progress:
            lines.append(f"in progress  {len(self.in_progress)}: {', '.join(self.in_progress[:5])}"
                         + (" ..." if len(self.in_progress) > 5 else ""))
        if self.realism:
            keys = list(next(iter(self.realism.values())))
            lines.append("realism      " + " ".join(f"{k:>12}" for k in keys))
            for name, st in self.realism.items():
                lines.append(f"  {name:<10} " + " ".join(f"{v:>12.4g}" for v in st.values()))
        lines += [f"problem      {p}" for p in self.problems[:50]]
        if len(self.problems) > 50:
            lines.append(f"problem      ... and {len(self.problems) - 50} more")
        return "\n".join(lines)


def observability_summary(lines: list[dict[str, Any]]) -> dict[str, Any]:
    """The set's observable fraction from its manifest lines: pooled over the pixels with ground truth, the
    median sample's, and the samples below :data:`~aquastereo.render.observability.WARN_BELOW`."""
    from .render.observability import WARN_BELOW

    recs = [line.get("observability") or {} for line in lines]
    judged = [r for r in recs if isinstance(r.get("fraction"), (int, float))]
    if not judged:
        return {"samples_judged": 0}
    valid = sum(r.get("valid_pixels", 0) for r in judged)
    fractions = [float(r["fraction"]) for r in judged]
    return {"samples_judged": len(judged), "samples_not_judged": len(recs) - len(judged),
            "pooled_fraction": sum(r.get("observable_pixels", 0) for r in judged) / valid if valid else 0.0,
            "median_fraction": float(np.median(fractions)), "min_fraction": float(min(fractions)),
            "below": WARN_BELOW, "samples_below": sum(f < WARN_BELOW for f in fractions)}


def observability_text(summary: dict[str, Any]) -> str:
    if not summary.get("samples_judged"):
        return "not recorded (samples written before observable.png, or not physically rendered)"
    return (f"{100 * summary['pooled_fraction']:.1f} % of valid pixels (median sample {100 * summary['median_fraction']:.1f} %,"
            f" lowest {100 * summary['min_fraction']:.1f} %; {summary['samples_below']} of {summary['samples_judged']} "
            f"samples below {100 * summary['below']:.0f} %)")


def realism_stats(root: Path, lines: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean colour/contrast statistics (:mod:`.quality`) of the final, physical and clean left views."""
    from .quality import image_stats

    out = {}
    for label, name in (("final", "left.png"), ("physical", "physical_left.png"), ("clean", "clean_left.png")):
        per = [image_stats(read_image(root / line["files"][name]["path"])) for line in lines
               if name in line["files"] and (root / line["files"][name]["path"]).is_file()]
        if per:
            out[label] = {"images": float(len(per)), **{k: float(np.mean([p[k] for p in per])) for k in per[0]}}
    return out


def check_dataset(root: str | Path, recompute_lr: bool = True, stats: bool = False) -> CheckReport:
    """Verify every manifest line's files and checksums, find orphans and damage, recompute LR consistency.

    Each problem says what a repair (``check --repair``, or rerunning generate) would do about it.
    """
    root = Path(root)
    if not (root / DATASET_JSON).is_file():
        raise InputError(f"{root} is not an AquaStereo dataset (no {DATASET_JSON})")
    info = read_dataset_json(root)
    report = CheckReport(str(root))
    scan = scan_manifest(root)
    hint = "; 'aquastereo check --repair' re-derives the manifest from the sample folders"
    for number, what in scan.bad:
        report.problems.append(f"manifest line {number}: {what}{hint}")
    for number, sid in scan.duplicates:
        report.problems.append(f"manifest line {number}: {sid} listed twice in the manifest (a repair keeps one)")
    if scan.torn:
        report.problems.append("manifest ends in a torn line (a writer killed mid-append); the next append cuts it off")
    lines = scan.lines
    report.samples = len(lines)
    seen = set()
    span = [np.inf, -np.inf, 0, 0]  # disparity min, max; valid pixels, pixels
    water, renderers, modes = Counter(), Counter(), Counter()
    for line in lines:
        seen.add(line["id"])
        water[(line.get("condition") or {}).get("water_type", "?")] += 1
        renderers[(line.get("renderer") or {}).get("name", "?")] += 1
        modes[line.get("data_mode") or "cg"] += 1
        _check_sample(root, line, report, recompute_lr, span)
    _check_leftovers(root, seen, info, len(lines), report)
    lo, hi, valid_px, total_px = span
    report.disparity_range = (lo, hi) if np.isfinite(lo) else (float("nan"), float("nan"))
    report.valid_fraction = valid_px / total_px if total_px else float("nan")
    report.water_types, report.renderers, report.modes = dict(water), dict(renderers), dict(modes)
    report.observability = observability_summary(lines)
    if stats:
        report.realism = realism_stats(root, lines)
    return report


def _check_sample(root: Path, line: dict[str, Any], report: CheckReport, recompute_lr: bool, span: list) -> None:
    """One manifest line: its files and checksums, then (files intact) its disparity, mask and LR consistency."""
    sid = line["id"]
    files_ok = True
    for name, entry in sorted(line["files"].items()):
        path = root / entry.get("path", "") if isinstance(entry, dict) else None
        if path is None or not path.is_file():
            report.problems.append(f"{sid}: missing {name}")
            files_ok = False
        elif sha256_file(path) != entry.get("sha256"):
            report.problems.append(f"{sid}: checksum mismatch in {entry['path']}")
            files_ok = False
    for name in REQUIRED:
        if name not in line["files"]:
            report.problems.append(f"{sid}: its manifest line lists no {name}")
            files_ok = False
    if not files_ok:
        return
    disp = read_pfm(root / line["files"]["disparity.pfm"]["path"])
    valid = read_mask(root / line["files"]["valid.png"]["path"])
    if np.isfinite(disp).any():
        span[0], span[1] = min(span[0], float(np.nanmin(disp))), max(span[1], float(np.nanmax(disp)))
    if not valid.any():
        report.problems.append(f"{sid}: no pixel is valid (seen by both views)")
    span[2] += int(valid.sum())
    span[3] += valid.size
    if recompute_lr:
        from .geometry import lr_consistency  # torch comes with it: only when the LR measure is recomputed

        lr = lr_consistency(read_image(root / line["files"]["left.png"]["path"]),
                            read_image(root / line["files"]["right.png"]["path"]), disp, valid).to_dict()
        recorded = line.get("lr_consistency") or {}
        said = recorded.get("break_px")
        if recorded and not isinstance(said, (int, float)):
            report.problems.append(f"{sid}: the manifest records no LR consistency (break px {said!r}); "
                                   f"measured {lr['break_px']:.4f}")
        elif recorded and abs(said - lr["break_px"]) > 1e-6 * max(1, lr["break_px"]):
            report.problems.append(f"{sid}: LR consistency differs from the manifest "
                                   f"({lr['break_px']:.4f} vs {said:.4f} break px)")
        report.lr.append(lr)
        if "physical_left.png" in line["files"] and "physical_right.png" in line["files"]:
            report.physical_lr.append(lr_consistency(
                read_image(root / line["files"]["physical_left.png"]["path"]),
                read_image(root / line["files"]["physical_right.png"]["path"]), disp, valid).to_dict())
    elif "lr_consistency" in line:
        report.lr.append(line["lr_consistency"])


def _check_leftovers(root: Path, seen: set[str], info: dict[str, Any], listed: int, report: CheckReport) -> None:
    """What is not a listed sample: unlisted or orphan folders, claims, partial samples, missing planned ones."""
    # the listed lines were verified already; only folders without a line still need their files read
    added = {line["id"] for line in unlisted_folders(root, seen)[0]}
    samples_dir = root / SAMPLES
    if samples_dir.is_dir():
        for folder in sorted(samples_dir.iterdir()):
            if folder.name in seen:
                continue
            if folder.name in added:
                report.problems.append(f"{SAMPLES}/{folder.name}: complete but not in the manifest "
                                       "(a repair or the next generate adds its line)")
            else:
                report.problems.append(f"orphan folder {SAMPLES}/{folder.name} (not in the manifest and not a "
                                       "complete sample; generate leaves it alone)")
    busy = [p.name for p in sorted((root / CLAIMS).iterdir())] if (root / CLAIMS).is_dir() else []
    busy = [f"{sid} ({who})" for sid in busy if (who := claim_holder(root / CLAIMS / sid))]
    report.in_progress = busy
    partial = root / PARTIAL
    leftovers = [p.name for p in partial.iterdir()] if partial.is_dir() else []
    if leftovers and not busy:
        report.problems.append(f"partial samples left in {PARTIAL}/ (an interrupted run; rerunning generate "
                               "replaces them)")
    planned = info.get("num_samples")
    if planned is not None and planned > listed:
        what = "being rendered now" if busy else "rerun generate to resume"
        report.problems.append(f"{listed} of {planned} planned samples complete ({what})")


def repair_dataset(root: str | Path) -> list[str]:
    """Rebuild the manifest (``check --repair``); returns what was done, one line each."""
    root = Path(root)
    said = []
    if not (root / DATASET_JSON).exists() and (root / SAMPLES).is_dir():
        said.append(rebuild_dataset_json(root))
    if not (root / DATASET_JSON).is_file():
        raise InputError(f"{root} is not an AquaStereo dataset (no {DATASET_JSON})")
    read_dataset_json(root)
    try:
        plan, backup = repair_manifest(root)
    except OSError as exc:
        raise InputError(f"cannot repair {root}: {exc.strerror or exc}") from None
    if backup is None:
        return said + ["repair: the manifest needs no repair"]
    out = said + [f"repair: kept {len(plan.keep)} lines, re-derived {len(plan.add)} from their folders; "
           f"the old manifest is {backup.name}"]
    out += [f"repair: dropped {d}" for d in plan.drop]
    out += [f"repair: {u}" for u in plan.unowned]
    return out
