"""Speed of the metric code: torch (``aquastereo.stereo.metrics``) against vectorised NumPy, same numbers.

Both paths score the same batches of 384 x 736 pairs under the paper protocol
(EPE, D1 = err > 3 px and > 5 %, bad-1/2/3 per image, and the counted pixels)
from the same inputs: a prediction with holes (NaN, -inf) in some images, a
ground truth with invalid pixels (NaN, +inf) and the counted mask that
:func:`aquastereo.stereo.metrics.counted_mask` gives for it (valid mask with
holes, 0 < d < 192), computed once, outside the timing, as the evaluation does.

The torch path is :func:`image_stats` on a whole batch. It runs its ops in
steps under torch's grain size, so they never open a parallel region: one
core, whatever ``--threads`` says (on a shared machine a parallel region per
op cost seconds: see ``_STEP`` in aquastereo/stereo/metrics.py). The NumPy
path is the natural vectorised NumPy: whole-batch array expressions
(``np.where``, ``np.count_nonzero(axis=...)``, a float64 sum), no Python loop
over images or pixels, single-threaded like all NumPy ufuncs. Every metric of
every image is checked equal between the two (counts exactly, EPE to 1e-9
relative) before any time is reported.

The two paths run alternately, ``--repeats`` times each over all pairs; the
rates come from each path's fastest run (the machine may be shared), the
median ratio is printed beside. Prints a table and, last, one line of JSON;
writes benchmarks/results/metrics_speed.{md,json}.

    python benchmarks/metrics_speed.py [--pairs 64] [--batch 16] [--threads 2] [--repeats 7]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from aquastereo.stereo.metrics import counted_mask, image_stats
from aquastereo.stereo.protocols import get_protocol

H, W = 384, 736
RESULTS = Path(__file__).resolve().parent / "results"
PROTOCOL = get_protocol("paper")
METRICS = ("pixels", "EPE", "D1", "bad-1", "bad-2", "bad-3")


def make_inputs(pairs: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Prediction, ground truth and counted mask, ``pairs x H x W``."""
    rng = np.random.default_rng(seed)
    gt = rng.uniform(0, 250, (pairs, H, W)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.1] = np.nan  # invalid ground truth
    gt[rng.random(gt.shape) < 0.01] = np.inf  # Middlebury's marker
    valid = rng.random(gt.shape) >= 0.05
    pred = (np.nan_to_num(gt, nan=100.0, posinf=100.0) + rng.normal(0, 3, gt.shape)).astype(np.float32)
    holes = np.zeros(gt.shape, dtype=bool)  # one image in four has holes where pixels count (EPE inf)
    holes[::4] = rng.random(holes[::4].shape) < 0.005
    holes[::4, :, :8] = True
    pred[holes] = np.nan
    pred[::4, -1, -8:] = -np.inf
    pred[~valid & (rng.random(gt.shape) < 0.1)] = np.nan  # holes where nothing counts change nothing
    mask = np.stack([counted_mask(g, PROTOCOL, v) for g, v in zip(gt, valid)])
    return pred, gt, mask


def numpy_stats(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, taus=PROTOCOL.bad_taus) -> np.ndarray:
    """Per image: counted pixels, EPE, D1 and bad-tau fractions (``B x 6``), in vectorised NumPy."""
    with np.errstate(invalid="ignore"):
        m = mask & np.isfinite(gt)
        err = np.abs(pred - gt)
        err[~np.isfinite(err)] = np.inf  # a non-finite prediction is infinitely wrong
        err = np.where(m, err, 0.0)
        n = np.count_nonzero(m, axis=(1, 2))
        epe = err.sum(axis=(1, 2), dtype=np.float64) / n
        thr = np.maximum(PROTOCOL.outlier_abs, PROTOCOL.outlier_rel * np.abs(gt))
        d1 = np.count_nonzero(err > thr, axis=(1, 2)) / n
        bad = [np.count_nonzero(err > t, axis=(1, 2)) / n for t in taus]
    return np.stack([n, epe, d1, *bad], 1)


def torch_stats(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, taus=PROTOCOL.bad_taus) -> np.ndarray:
    """The same table from :func:`image_stats` on the whole batch."""
    s = image_stats(torch.from_numpy(pred), torch.from_numpy(gt), torch.from_numpy(mask),
                    PROTOCOL.outlier_abs, PROTOCOL.outlier_rel, taus)
    return torch.stack([s.n, s.epe(), s.outlier_rate(), *(s.bad[float(t)] / s.n for t in taus)], 1).numpy()


def run_all(fn, pred, gt, mask, batch: int) -> tuple[float, np.ndarray]:
    t0 = time.perf_counter()
    out = [fn(pred[i:i + batch], gt[i:i + batch], mask[i:i + batch]) for i in range(0, len(pred), batch)]
    return time.perf_counter() - t0, np.concatenate(out)


def compare(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Largest difference per metric; raises when the two paths disagree on any number."""
    diffs = {}
    for k, name in enumerate(METRICS):
        x, y = a[:, k], b[:, k]
        inf = np.isinf(x)
        if not np.array_equal(inf, np.isinf(y)) or not np.array_equal(np.isnan(x), np.isnan(y)):
            raise SystemExit(f"the two paths disagree on {name}: one is infinite or NaN where the other is not")
        fin = np.isfinite(x)
        if name == "EPE":
            ok = np.allclose(x[fin], y[fin], rtol=1e-9, atol=0)
        else:  # counts, and rates of equal counts
            ok = np.array_equal(x[fin], y[fin])
        if not ok:
            raise SystemExit(f"the two paths disagree on {name}: {x} vs {y}")
        diffs[name] = float(np.max(np.abs(x[fin] - y[fin]), initial=0.0))
    return diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=64)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads (the metric code uses one either way)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-write", action="store_true", help="print only; leave benchmarks/results alone")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0]  # the machine may be shared: say how busy it was
    pred, gt, mask = make_inputs(args.pairs)

    run_all(torch_stats, pred, gt, mask, args.batch)  # warm-up, both
    run_all(numpy_stats, pred, gt, mask, args.batch)
    t_torch, t_numpy = [], []
    for _ in range(args.repeats):  # alternate, so that both see the same machine
        t, res_t = run_all(torch_stats, pred, gt, mask, args.batch)
        t_torch.append(t)
        t, res_n = run_all(numpy_stats, pred, gt, mask, args.batch)
        t_numpy.append(t)
    diffs = compare(res_t, res_n)

    rate_t, rate_n = args.pairs / min(t_torch), args.pairs / min(t_numpy)
    ratio = rate_t / rate_n
    ratio_median = statistics.median(t_numpy) / statistics.median(t_torch)
    result = {
        "pairs": args.pairs, "height": H, "width": W, "batch": args.batch, "threads": torch.get_num_threads(),
        "repeats": args.repeats, "protocol": PROTOCOL.name, "metrics": list(METRICS),
        "counted_pixels_pct": round(100.0 * float(mask.mean()), 2),
        "images_with_counted_holes": int(np.isinf(res_t[:, 1]).sum()),
        "torch_s": round(min(t_torch), 5), "numpy_s": round(min(t_numpy), 5),
        "torch_s_all": [round(t, 5) for t in t_torch], "numpy_s_all": [round(t, 5) for t in t_numpy],
        "torch_pairs_per_s": round(rate_t, 1), "numpy_pairs_per_s": round(rate_n, 1),
        "max_abs_diff": diffs, "ratio_median": round(ratio_median, 3), "ratio": round(ratio, 3),
        "torch": torch.__version__, "numpy": np.__version__, "machine": platform.machine(),
        "cpus": os.cpu_count(), "loadavg_1min_before": round(load, 2),
    }
    table = (
        f"inputs: {args.pairs} pairs of {H} x {W} in batches of {args.batch}, protocol {PROTOCOL.name}, "
        f"{result['counted_pixels_pct']} % of pixels counted, {result['images_with_counted_holes']} images "
        f"with holes where pixels count (EPE inf)\n"
        f"torch threads {result['threads']}, {result['cpus']} CPUs (1-min load average {load:.2f} before the "
        f"run); fastest of {args.repeats} alternating runs each\n\n"
        "| path | pairs/s | s (fastest) | s (median) |\n|---|---:|---:|---:|\n"
        f"| aquastereo.stereo.metrics (torch, batched) | {rate_t:.1f} | {min(t_torch):.4f} | "
        f"{statistics.median(t_torch):.4f} |\n"
        f"| vectorised NumPy | {rate_n:.1f} | {min(t_numpy):.4f} | {statistics.median(t_numpy):.4f} |\n\n"
        f"ratio (torch / NumPy): {ratio:.2f}x (medians: {ratio_median:.2f}x). Equal on "
        + ", ".join(f"{k} (max |diff| {v:.1e})" for k, v in diffs.items()) + ".\n"
    )
    print(table)
    if not args.no_write:
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / "metrics_speed.md").write_text(
            "# Metric code: torch against vectorised NumPy (CPU)\n\n"
            "`python benchmarks/metrics_speed.py` (see its docstring for what each path computes). Both paths "
            "use one core: NumPy's ufuncs always, the torch code by design (its ops stay under torch's grain "
            "size, so none waits on a parallel region), whatever the thread count. The machine may be shared: "
            "the load average is given; on a busy machine the torch path loses more than NumPy (its steps "
            "live in a cache that other jobs evict).\n\n" + table)
        (RESULTS / "metrics_speed.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
