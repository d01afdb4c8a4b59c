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


def _abs_error(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    pred = pred.to(torch.float64)
    err = (pred - gt.to(torch.float64)).abs()
    return torch.where(torch.isfinite(pred), err, torch.full_like(err, float("inf")))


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


def _count(b: torch.Tensor) -> torch.Tensor:
    """Per-image count of a B x H x W bool tensor (a uint8 sum: much faster than bool -> int64)."""
    return b.view(torch.uint8).sum((1, 2), dtype=torch.int32).to(torch.float64)


def image_stats(
    pred, gt, mask=None, abs_thresh: float = 3.0, rel_thresh: float | None = 0.05,
    taus: tuple[float, ...] = (),
) -> ImageStats:
    """Sums per image over counted pixels (finite ``gt`` and ``mask``), vectorised over B.

    Args:
        pred, gt: B x H x W (or H x W) disparities.
        mask: optional B x H x W bool, pixels allowed to count.

    Errors are computed in float32 and summed in float64. Pixels that do not
    count get error 0 (thresholds are positive, so they never pass a test);
    a non-finite prediction at a counted pixel gets a huge error, reported as
    an EPE of +inf and an outlier for every test. The outlier test is written
    ``err > max(abs, rel * |gt|)``, the same test as ``err > abs and err > rel * |gt|``.
    """
    pred, gt = _as_batch(pred), _as_batch(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {tuple(pred.shape)} and ground truth {tuple(gt.shape)} differ")
    if any(t <= 0 for t in taus) or abs_thresh <= 0:
        raise ValueError("thresholds must be positive")
    g = gt.to(torch.float32)
    g_abs = g.abs()
    m = g_abs < float("inf")  # False for NaN and +-inf, cheaper than isfinite
    if mask is not None:
        m &= _as_batch(mask).to(torch.bool)
    p = torch.nan_to_num(pred.to(torch.float32), nan=_BIG, posinf=_BIG, neginf=_BIG)
    err = (p - torch.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)).abs_().mul_(m)
    err_sum = err.sum((1, 2), dtype=torch.float64)
    err_sum = torch.where(err_sum >= 1e38, torch.full_like(err_sum, float("inf")), err_sum)
    thr = (g_abs * rel_thresh).clamp_(min=abs_thresh) if rel_thresh is not None else abs_thresh
    return ImageStats(
        n=_count(m),
        err_sum=err_sum,
        outliers=_count(err > thr),
        bad={float(t): _count(err > t) for t in taus},
    )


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


def reduce_stats(stats: ImageStats, averaging: str) -> dict[str, float]:
    """EPE (px), outlier rate and bad-tau (percent) of a batch under ``"image"`` or ``"pixel"`` averaging."""
    red = "image" if averaging == "image" else "pooled"
    out = {
        "epe": float(_reduce(stats.err_sum, stats.n, red)),
        "d1": 100.0 * float(_reduce(stats.outliers, stats.n, red)),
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


