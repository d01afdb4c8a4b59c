"""Run a method over a dataset under a protocol; write JSON, Markdown and CSV.

The JSON holds ``method``, ``dataset``, ``protocol`` (its full definition),
``splits: {name: {epe, KEY, n, ...}}``, ``total`` and ``samples: [{id, split,
epe, KEY, n_valid, ...}]`` in dataset order. ``n`` counts images with at least
one counted pixel; ``pixels`` counts pixels. ``KEY`` is the protocol's
``outlier_key`` (also in the JSON's ``protocol``) and holds its outlier rate
in percent: ``d1`` for KITTI's D1 (kitti, sceneflow, ...), ``bad3.0`` under
the paper's rules (``paper`` resolves per dataset to the authors' rule,
:func:`~.protocols.resolve_protocol`), ``bad2.0`` under middlebury, ``bad1.0``
under eth3d. Results written before
protocols declared the key hold the rate under ``d1`` whatever the test
(:func:`~.protocols.stored_outlier_key` reads both). Totals are computed over
all images of all splits with the protocol's averaging (not as a mean of the
split values). Nothing in the JSON depends on the clock: timings go to
``<out>.timing.json``, so evaluating the same method twice gives the same bytes.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..versions import aquastereo_version, version_of
from ..errors import InputError
from ..geometry import occlusion_mask
from .datasets import Dataset, open_dataset
from .methods import Method, open_method
from .metrics import ImageStats, counted_mask, fill_background, image_stats, reduce_stats
from .protocols import Protocol, resolve_protocol, stored_outlier_key
from .tables import latex_table, markdown_table, rows_from_results

DIGITS = 6


@dataclass
class EvaluateConfig:
    """What ``aquastereo evaluate`` was asked to do."""

    method: str
    dataset: str
    protocol: str | None = None
    out: str | None = None
    limit: int | None = None
    config: str | None = None
    dataset_options: dict[str, str] = field(default_factory=dict)
    progress: bool = True


def _round(x: float) -> float | None:
    if x is None or not math.isfinite(x):
        return None if x is None or math.isnan(x) else x
    return round(float(x), DIGITS)


def _round_all(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _round_all(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_round_all(v) for v in d]
    if isinstance(d, float):
        return _round(d)
    return d


def score_sample(pred: np.ndarray, sample, protocol: Protocol) -> tuple[ImageStats, dict[str, Any]]:
    """Stats of one prediction against one sample under ``protocol`` and its per-sample record."""
    gt = sample.disparity
    if pred.shape != gt.shape:
        raise InputError(f"{sample.id}: prediction is {pred.shape[1]}x{pred.shape[0]}, "
                         f"ground truth {gt.shape[1]}x{gt.shape[0]}")
    # The sign convention of user files is checked where they are read (predictions:DIR);
    # a model's own output is scored as it is, however wrong (e.g. early in training).
    if protocol.negative_gt == "count" and sample.meta.get("gt_released") is not None:
        gt = np.asarray(sample.meta["gt_released"], dtype=np.float32)  # negative values as released
    noc, noc_source = None, None
    if protocol.region == "noc":
        if sample.meta.get("noc") is not None:
            noc, noc_source = sample.meta["noc"], "dataset mask"
        else:
            noc, noc_source = ~occlusion_mask(gt), "computed from ground truth (geometry.occlusion_mask)"
    mask = counted_mask(gt, protocol, sample.valid, noc)
    holes = ~np.isfinite(pred) | (pred < 0)
    holes_counted = int(np.count_nonzero(holes & mask))
    if holes.any():
        if protocol.fill_holes == "reject" and holes_counted:
            raise InputError(f"{sample.id}: prediction has {holes_counted} NaN/inf/negative pixels where "
                             f"protocol {protocol.name} counts; it rejects holes")
        pred, _ = fill_background(pred)
    stats = image_stats(torch.from_numpy(pred), torch.from_numpy(gt), torch.from_numpy(mask),
                        protocol.outlier_abs, protocol.outlier_rel, protocol.bad_taus)
    n = int(stats.n[0])
    record = {
        "id": sample.id, "split": sample.meta.get("split", "all"),
        "epe": float(stats.epe()[0]) if n else None,
        protocol.outlier_key: 100.0 * float(stats.outlier_rate()[0]) if n else None,
        "n_valid": n,
        "bad": {f"{t:g}": (100.0 * float(c[0]) / n if n else None) for t, c in stats.bad.items()},
        "pred_holes_pct": 100.0 * float(holes.mean()),
        "pred_holes_counted": holes_counted,
    }
    if noc_source:
        record["noc_source"] = noc_source
    masked = sample.meta.get("gt_masked")
    if masked and any(masked.values()):
        record["gt_masked"] = masked  # invalid ground truth pixels, excluded
    return stats, record


def _cat(stats: list[ImageStats]) -> ImageStats:
    return ImageStats(
        n=torch.cat([s.n for s in stats]), err_sum=torch.cat([s.err_sum for s in stats]),
        outliers=torch.cat([s.outliers for s in stats]),
        bad={t: torch.cat([s.bad[t] for s in stats]) for t in stats[0].bad})


def _summary(stats: list[ImageStats], protocol: Protocol) -> dict[str, Any]:
    s = _cat(stats)
    out = reduce_stats(s, protocol.averaging, protocol.outlier_key)
    if protocol.outlier_averaging not in (None, protocol.averaging):  # e.g. EPE per image, outliers pooled
        rates = reduce_stats(s, protocol.outlier_averaging, protocol.outlier_key)
        out = {**out, protocol.outlier_key: rates[protocol.outlier_key], "bad": rates["bad"]}
    return {"epe": out["epe"], protocol.outlier_key: out[protocol.outlier_key], "n": int((s.n > 0).sum()),
            "pixels": int(s.n.sum()), "bad": out["bad"]}


def evaluate(method: Method, dataset: Dataset, protocol: Protocol, limit: int | None = None,
             progress: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    """The result dict (see the module docstring) and a timing dict."""
    from tqdm import tqdm

    count = len(dataset) if limit is None else min(limit, len(dataset))
    per_split: dict[str, list[ImageStats]] = {}
    all_stats: list[ImageStats] = []
    records = []
    method_info: dict[str, list] = {}
    t0 = time.perf_counter()
    t_method = 0.0
    bar = tqdm(range(count), desc=f"evaluate {method.name}", unit="pair", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)
    for i in bar:
        sample = dataset[i]
        tm = time.perf_counter()
        pred = method.predict(sample)
        t_method += time.perf_counter() - tm
        stats, record = score_sample(np.asarray(pred.disparity, dtype=np.float32), sample, protocol)
        if "hole_pct" in pred.info:
            record["method_holes_pct"] = pred.info["hole_pct"]
            method_info.setdefault("hole_pct", []).append(pred.info["hole_pct"])
        records.append(record)
        per_split.setdefault(record["split"], []).append(stats)
        all_stats.append(stats)
    wall = time.perf_counter() - t0
    if not records:
        raise InputError(f"dataset {dataset.spec} has no samples to evaluate")
    import cv2

    result = {
        "aquastereo": aquastereo_version(),
        "method": method.to_dict(),
        "dataset": dataset.to_dict(),
        "protocol": protocol.to_dict(),
        "environment": {"opencv": cv2.__version__, "torch": version_of("torch").split("+")[0],
                        "numpy": version_of("numpy")},
        "splits": {k: _summary(v, protocol) for k, v in per_split.items()},
        "total": _summary(all_stats, protocol),
        "total_rule": f"over all {len(records)} images of all splits: {protocol.outlier_rule()}",
        "holes": {
            "method_holes_pct_mean": float(np.mean(method_info["hole_pct"])) if method_info else None,
            "prediction_holes_pct_mean": float(np.mean([r["pred_holes_pct"] for r in records])),
            "treatment": (method.to_dict().get("holes") or "")
            + f"; protocol fill_holes={protocol.fill_holes}",
        },
        "samples": records,
    }
    empty = [r["id"] for r in records if r["pred_holes_pct"] >= 100.0]
    if empty:
        result["warnings"] = [f"{len(empty)} of {len(records)} predictions have no finite non-negative pixel "
                              f"(e.g. {empty[0]}); they were scored after filling, so their EPE measures the fill"]
    timing = {"pairs": len(records), "wall_s": wall, "method_s": t_method,
              "pairs_per_s": len(records) / wall if wall > 0 else None}
    return _round_all(result), timing


def describe_run(result: dict[str, Any]) -> list[str]:
    """What was read and how it was counted, in lines for people: the dataset's split or list, its
    resolution, what was skipped, the pair count, the protocol's mask and outlier test."""
    d, p = result["dataset"], result["protocol"]
    n = len(result["samples"])
    where = [f"{k.replace('_', ' ')} {d[k]}" for k in ("split_list", "list_paths_relative_to", "resolution")
             if d.get(k) is not None]
    lines = [f"dataset {d['spec']}: {n} pair{'s' if n != 1 else ''} evaluated of {d['size']}"
             + (f" ({'; '.join(where)})" if where else "")]
    skipped = d.get("skipped") or []
    for item in skipped[:5]:
        lines.append(f"note: {d['name']}: skipped {item}")
    if len(skipped) > 5:
        lines.append(f"note: {d['name']}: ... and {len(skipped) - 5} more skipped (listed in the result JSON)")
    lines.append(f"protocol {p['name']}: counts {p.get('mask', '?')}; {p.get('outlier', '')}"
                 + (f" [{p['source']}]" if p.get("source") else ""))
    return lines


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "x"


def default_out(method: Method, dataset: Dataset) -> Path:
    name = dataset.name if dataset.spec == dataset.name else f"{dataset.name}-{Path(dataset.spec.split(':', 1)[1]).name}"
    return Path("evaluation") / f"{_slug(method.name)}-{_slug(name)}.json"


def result_table(result: dict[str, Any], fmt: str = "markdown") -> str:
    rows, cols, outlier, key = rows_from_results([result])
    return (markdown_table if fmt == "markdown" else latex_table)(rows, cols, outlier, key=key)


def results_csv(result: dict[str, Any]) -> str:
    """``split,epe,KEY,n,pixels`` rows, ``KEY`` the protocol's outlier key (``d1``, ``bad2.0``)."""
    key = stored_outlier_key(result.get("protocol"))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["split", "epe", key, "n", "pixels"])
    for name, s in list(result["splits"].items()) + [("Total", result["total"])]:
        w.writerow([name, s["epe"], s[key], s["n"], s["pixels"]])
    return buf.getvalue()


def write_results(result: dict[str, Any], timing: dict[str, Any], out: Path) -> list[Path]:
    """``out`` (JSON) plus ``.md``, ``.csv`` and ``.timing.json`` beside it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    p = result["protocol"]
    md = (f"# {result['method']['name']} on {result['dataset']['spec']}\n\n"
          f"Protocol `{p['name']}`: {p['description']}.\n\n" + result_table(result)
          + f"\nEPE in px, {p['outlier_name']} in % of counted pixels; n = images. "
          f"OpenCV {result['environment']['opencv']}. Holes: {result['holes']['treatment']}.\n")
    paths = [out, out.with_suffix(".md"), out.with_suffix(".csv"), out.with_suffix(".timing.json")]
    paths[0].write_text(json.dumps(result, indent=2, sort_keys=False) + "\n")
    paths[1].write_text(md)
    paths[2].write_text(results_csv(result))
    paths[3].write_text(json.dumps(timing, indent=2) + "\n")
    return paths


def run_evaluate(config: EvaluateConfig) -> tuple[dict[str, Any], list[Path]]:
    """Resolve names, evaluate, write files. Bad input raises InputError."""
    dataset = open_dataset(config.dataset, config=config.config, **config.dataset_options)
    protocol = resolve_protocol(config.protocol or dataset.default_protocol, dataset.name)
    method = open_method(config.method)
    if config.limit is not None and config.limit < 1:
        raise InputError(f"--limit must be at least 1, got {config.limit}")
    result, timing = evaluate(method, dataset, protocol, config.limit, config.progress)
    out = Path(config.out) if config.out else default_out(method, dataset)
    if out.suffix != ".json":
        out = out.with_suffix(".json")
    return result, write_results(result, timing, out)
