"""Throughput of the metric code (pairs per second) on 384 x 736 inputs.

Compares the batched torch path of :mod:`aquastereo.stereo.metrics`
(``image_stats`` over a batch: EPE, D1 and three bad-tau counts per image)
with a plain NumPy loop over the same arrays, one image at a time with
boolean indexing, computing the same numbers. Prints both rates and their
ratio, from one run.

    python benchmarks/metrics_speed.py [--pairs 64] [--batch 16] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from aquastereo.stereo.metrics import image_stats

H, W = 384, 736


def numpy_loop(pred: np.ndarray, gt: np.ndarray) -> list[tuple[float, float, list[float]]]:
    out = []
    for p, g in zip(pred, gt):
        m = (g > 0) & (g < 192)  # NaN fails both tests
        err = np.abs(p[m] - g[m])
        d1 = np.mean((err > 3) & (err > 0.05 * g[m]))
        out.append((float(err.mean()), float(d1), [float(np.mean(err > t)) for t in (1.0, 2.0, 3.0)]))
    return out


def torch_batched(pred: torch.Tensor, gt: torch.Tensor, batch: int):
    res = []
    for i in range(0, pred.shape[0], batch):
        g = gt[i:i + batch]
        mask = (g > 0) & (g < 192)
        s = image_stats(pred[i:i + batch], g, mask, 3.0, 0.05, (1.0, 2.0, 3.0))
        bad = torch.stack([s.bad[t] / s.n for t in (1.0, 2.0, 3.0)], 1)
        res.append((s.epe(), s.outlier_rate(), bad))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=64)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    gt = rng.uniform(0, 250, (args.pairs, H, W)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.1] = np.nan
    pred = (gt + rng.normal(0, 3, gt.shape)).astype(np.float32)
    tp, tg = torch.from_numpy(pred), torch.from_numpy(gt)

    torch_batched(tp[: args.batch], tg[: args.batch], args.batch)  # warm-up
    t0 = time.perf_counter()
    res_t = torch_batched(tp, tg, args.batch)
    t_torch = time.perf_counter() - t0
    t0 = time.perf_counter()
    res_n = numpy_loop(pred, gt)
    t_numpy = time.perf_counter() - t0

    for k, what in enumerate(("EPE", "D1", "bad-1/2/3")):  # the same numbers, every one of them
        got = torch.cat([r[k] for r in res_t]).numpy()
        want = np.array([r[k] for r in res_n])
        assert np.allclose(got, want, rtol=1e-5, atol=1e-9), f"the two paths disagree on {what}"
    rate_t, rate_n = args.pairs / t_torch, args.pairs / t_numpy
    print(f"inputs: {args.pairs} pairs of {H} x {W}, torch threads {args.threads}, batch {args.batch}")
    print(f"aquastereo.stereo.metrics (torch, batched): {rate_t:8.1f} pairs/s")
    print(f"plain NumPy loop:                           {rate_n:8.1f} pairs/s")
    print(f"ratio: {rate_t / rate_n:.2f}x")


if __name__ == "__main__":
    main()
