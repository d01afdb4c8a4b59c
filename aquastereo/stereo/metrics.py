"""Disparity metrics: EPE, D1, bad-tau; per image and pooled; torch, vectorised.

Conventions:
- ``pred`` and ``gt`` are left disparities, ``B x H x W`` (or ``H x W``) float
  tensors or arrays. Ground truth that is NaN or +-inf never counts.
- A counted pixel whose prediction is not finite has error ``+inf``: it is an
  outlier for every test and makes EPE infinite. Protocols fill holes before
  scoring (see :func:`fill_background`) so that this only happens on purpose.
- D1: ``err > 3 px`` and ``err > 5 % of |d_gt|`` (the KITTI test, equal to
  ``err > max(3, 0.05 |d_gt|)``). bad-tau: ``err > tau``.
- Rates are fractions in [0, 1] here; the evaluation reports percent.
- ``reduction``: ``"none"`` gives one value per image, ``"image"`` the mean of
  the per-image values (images with no counted pixel are skipped), ``"pooled"``
  the ratio of sums over all counted pixels of the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import fill_background  # noqa: F401 - the one owner; scored predictions use it

from .protocols import Protocol

__all__ = [
    "ImageStats", "image_stats", "end_point_error", "d1_error", "bad_error",
    "counted_mask", "fill_background", "reduce_stats",
]


def _as_batch(x) -> torch.Tensor:
    t = x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x))
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3:
        raise ValueError(f"expected H x W or B x H x W, got shape {tuple(t.shape)}")
    return t


@dataclass(frozen=True)
class ImageStats:
    """Per-image sums (each a length-B float64 tensor): pixels, |error| sum, outliers, bad-tau counts."""

    n: torch.Tensor
    err_sum: torch.Tensor
    outliers: torch.Tensor
    bad: dict[float, torch.Tensor]

    def epe(self) -> torch.Tensor:
        return self.err_sum / self.n

    def outlier_rate(self) -> torch.Tensor:
        return self.outliers / self.n


_BIG = 3.0e38  # stands in for +inf so that masked-out pixels can be zeroed by a multiply
# Pixels per step on the CPU: under torch's grain size (32768), so that every op runs inline on the
# calling thread, in cache, and never waits on a parallel region (which on a busy machine can cost
# a scheduler slice per op).
_STEP = 32767


def image_stats(
    pred, gt, mask=None, abs_thresh: float = 3.0, rel_thresh: float | None = 0.05,
    taus: tuple[float, ...] = (),
) -> ImageStats:
    """Sums per image over counted pixels (finite ``gt`` and ``mask``), vectorised over B.

    Args:
        pred, gt: B x H x W (or H x W) disparities.
        mask: optional mask of the pixels allowed to count (bool, or any
            dtype: nonzero counts), B x H x W or broadcastable to it.

    Errors are computed in float32 and summed in float64. Pixels that do not
    count get error 0 (thresholds are positive, so they never pass a test);
    a non-finite prediction at a counted pixel gets a huge error, reported as
    an EPE of +inf and an outlier for every test. The outlier test is written
    ``err > max(abs, rel * |gt|)``, the same test as ``err > abs and err > rel * |gt|``.

    How: on the CPU the rows of the batch are scored a few at a time (under
    ``_STEP`` pixels) in buffers allocated once per call; other devices take
    the batch in one step. Every op has a float output: a test writes 0/1
    that a row sum counts (float32 counts integers exactly below 2**24);
    errors are summed per row in float64. A bool result or a bool count would
    leave torch's vectorised kernels. Every image is the sum of its row sums,
    so the numbers do not depend on the batch, the step or the threads.
    """
    pred, gt = _as_batch(pred), _as_batch(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {tuple(pred.shape)} and ground truth {tuple(gt.shape)} differ")
    if any(t <= 0 for t in taus) or abs_thresh <= 0:
        raise ValueError("thresholds must be positive")
    b, h, w = gt.shape
    taus = tuple(float(t) for t in taus)
    with torch.no_grad():
        g = gt.detach().to(torch.float32).reshape(b * h, w)
        p = pred.detach().to(device=g.device, dtype=torch.float32).reshape(b * h, w)
        m = None
        if mask is not None:
            mk = _as_batch(mask).detach().to(device=g.device, dtype=torch.bool)
            try:
                mk = mk.expand(b, h, w)
            except RuntimeError:
                raise ValueError(f"mask {tuple(mk.shape)} does not fit the ground truth {tuple(gt.shape)}") from None
            m = mk.reshape(b * h, w).view(torch.uint8)  # multiplied in as 0/1 bytes
        rows = b * h
        step = max(1, min(rows, _STEP // max(w, 1))) if g.device.type == "cpu" else max(rows, 1)
        exact = torch.float32 if w < 1 << 24 else torch.float64
        counts = torch.empty((2 + len(taus), rows), dtype=exact, device=g.device)  # per row: n, outliers, bad
        err_rows = torch.empty(rows, dtype=torch.float64, device=g.device)
        _score_rows(p, g, m, step, abs_thresh, rel_thresh, taus, counts, err_rows)
        per_image = counts.view(len(counts), b, h).to(torch.float64).sum(2)
        err_sum = err_rows.view(b, h).sum(1)
        err_sum = torch.where(err_sum >= 1e38, torch.full_like(err_sum, float("inf")), err_sum)
    return ImageStats(
        n=per_image[0],
        err_sum=err_sum,
        outliers=per_image[1],
        bad={t: per_image[2 + j] for j, t in enumerate(taus)},
    )


def _score_rows(p, g, m, step: int, abs_thresh: float, rel_thresh: float | None, taus: tuple[float, ...],
                counts: torch.Tensor, err_rows: torch.Tensor) -> None:
    """The row sums of :func:`image_stats` (``rows x W`` inputs), ``step`` rows at a time."""
    dev, (rows, w) = g.device, g.shape
    g_abs, counted, err, tmp = torch.empty((4, step, w), device=dev)
    # 0-d tensors: every op would wrap a Python number into one
    inf, abs_t = torch.tensor(float("inf"), device=dev), torch.tensor(abs_thresh, device=dev)
    rel_t = torch.tensor(0.0 if rel_thresh is None else rel_thresh, device=dev)
    tau_ts = [torch.tensor(t, device=dev) for t in taus]
    for r0 in range(0, rows, step):
        r1 = min(rows, r0 + step)
        if r1 - r0 < step:  # the last step
            g_abs, counted, err, tmp = (t[: r1 - r0] for t in (g_abs, counted, err, tmp))
        gi, out = g[r0:r1], counts[:, r0:r1]
        torch.sub(p[r0:r1], gi, out=err).abs_()
        torch.abs(gi, out=g_abs)
        torch.lt(g_abs, inf, out=counted)  # 1 where gt is finite (NaN fails)
        if m is not None:
            counted.mul_(m[r0:r1])
        torch.nan_to_num(err, nan=_BIG, posinf=_BIG, neginf=_BIG, out=err).mul_(counted)
        torch.sum(counted, 1, out=out[0])
        torch.sum(err, 1, dtype=torch.float64, out=err_rows[r0:r1])  # accumulated in float64
        if rel_thresh is not None:
            torch.gt(err, torch.mul(g_abs, rel_t, out=tmp).clamp_(min=abs_thresh), out=tmp)
        else:
            torch.gt(err, abs_t, out=tmp)
        torch.sum(tmp, 1, out=out[1])
        for j, t in enumerate(tau_ts):
            torch.sum(torch.gt(err, t, out=tmp), 1, out=out[2 + j])


def _reduce(num: torch.Tensor, den: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction == "none":
        return num / den
    if reduction == "pooled":
        return num.sum() / den.sum()
    if reduction == "image":
        keep = den > 0
        return (num[keep] / den[keep]).mean() if bool(keep.any()) else torch.tensor(float("nan"), dtype=torch.float64)
    raise ValueError(f"reduction must be 'none', 'image' or 'pooled', got {reduction!r}")


def end_point_error(pred, gt, mask=None, reduction: str = "image") -> torch.Tensor:
    """Mean absolute disparity error over counted pixels (see the module docstring)."""
    s = image_stats(pred, gt, mask)
    return _reduce(s.err_sum, s.n, reduction)


def d1_error(pred, gt, mask=None, reduction: str = "image", abs_thresh: float = 3.0, rel_thresh: float = 0.05) -> torch.Tensor:
    """Fraction of counted pixels with ``err > 3 px`` and ``err > 5 % of |gt|``."""
    s = image_stats(pred, gt, mask, abs_thresh, rel_thresh)
    return _reduce(s.outliers, s.n, reduction)


def bad_error(pred, gt, tau: float, mask=None, reduction: str = "image") -> torch.Tensor:
    """Fraction of counted pixels with ``err > tau``."""
    s = image_stats(pred, gt, mask, taus=(tau,))
    return _reduce(s.bad[float(tau)], s.n, reduction)


def reduce_stats(stats: ImageStats, averaging: str, outlier_key: str = "d1") -> dict[str, float]:
    """EPE (px), outlier rate and bad-tau (percent) of a batch under ``"image"`` or ``"pixel"`` averaging.

    The outlier rate is returned under ``outlier_key``: ``d1`` when ``stats``
    used the D1 test (the default of :func:`image_stats`), else the key the
    protocol declares for its test (:attr:`Protocol.outlier_key`, e.g. ``bad2.0``).
    """
    red = "image" if averaging == "image" else "pooled"
    out = {
        "epe": float(_reduce(stats.err_sum, stats.n, red)),
        outlier_key: 100.0 * float(_reduce(stats.outliers, stats.n, red)),
    }
    out["bad"] = {f"{t:g}": 100.0 * float(_reduce(c, stats.n, red)) for t, c in stats.bad.items()}
    return out


def counted_mask(gt: np.ndarray, protocol: Protocol, valid: np.ndarray | None = None,
                 noc: np.ndarray | None = None) -> np.ndarray:
    """The H x W bool mask of pixels ``protocol`` counts (``noc``: True where non-occluded)."""
    gt = np.asarray(gt, dtype=np.float32)
    m = np.isfinite(gt)
    v = np.abs(gt) if protocol.abs_disp else gt
    with np.errstate(invalid="ignore"):
        m &= v > protocol.min_disp
        if protocol.max_disp is not None:
            m &= v < protocol.max_disp
    if protocol.use_valid_mask and valid is not None:
        m &= np.asarray(valid, dtype=bool)
    if protocol.region == "noc":
        if noc is None:
            raise ValueError("region 'noc' needs a non-occlusion mask")
        m &= np.asarray(noc, dtype=bool)
    return m


