"""What the walks and the model share: the seeds of every walk (common random numbers), one CPU thread
for reproducible torch results, tensors from arrays, the closed-form path integral."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any

import numpy as np
import torch



#: Base seed of the walks. Every condition draws the same streams (common random numbers), so results are
#: reproducible and neighbouring conditions differ by their optics, not by their draws.
LIGHT_SEED = 0x11647


def _path_integral(k, r):
    """int_0^r exp(-k t) dt, elementwise, stable at k -> 0 and r = inf (k > 0 there); NumPy or torch."""
    if isinstance(k, torch.Tensor) or isinstance(r, torch.Tensor):
        xp = torch
        k, r = torch.broadcast_tensors(*(x if isinstance(x, torch.Tensor) else torch.as_tensor(x) for x in (k, r)))
    else:
        xp = np
        k, r = np.broadcast_arrays(np.asarray(k, dtype=np.float64), np.asarray(r, dtype=np.float64))
    small = xp.abs(k) < 1e-9
    ks = xp.where(small, 1.0, k)
    finite = xp.isfinite(r)
    rf = xp.where(finite, r, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        val = xp.where(finite, -xp.expm1(-ks * rf) / ks, xp.where(ks > 0, 1.0 / ks, xp.inf))
    return xp.where(small, xp.where(finite, rf, xp.inf), val)


def _spectral_lookup(log_table: np.ndarray, r: torch.Tensor) -> torch.Tensor:
    """A spectral factor (:meth:`aquastereo.media.optics.WaterOptics.spectral_factor`) on a tensor of
    ranges (...,) -> (..., 3), in ``r``'s dtype and on its device: ``log_table`` holds the factor's log
    per range of ``SPECTRAL_RANGES_M`` and a last row for non-finite ranges."""
    from aquastereo.media.optics import SPECTRAL_RANGES_M

    grid = torch.as_tensor(np.log1p(np.asarray(SPECTRAL_RANGES_M)), dtype=r.dtype, device=r.device)
    table = _like(log_table, r)
    finite = torch.isfinite(r)
    u = torch.log1p(torch.where(finite, r, 0.0).clamp(min=0.0)).clamp(max=float(grid[-1]))
    i = torch.searchsorted(grid, u.contiguous(), right=True).clamp(1, len(grid) - 1)
    t = ((u - grid[i - 1]) / (grid[i] - grid[i - 1]))[..., None]
    out = torch.lerp(table[i - 1], table[i], t)
    return torch.exp(torch.where(finite[..., None], out, table[-1]))


@contextmanager
def one_cpu_thread(device: torch.device | str = "cpu"):
    """Run torch's CPU work inside on one thread (restored after): the same bits in every process.

    On this project's machines torch 2.13's ``log`` gave results up to 1500 ulps apart for the part of
    a tensor a second intra-op thread computed, in some processes and not others; on one thread it
    is the same, and accurate to 1.2e-7, every time.
    """
    if torch.device(device).type != "cpu":
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _tensors(*arrays) -> list:
    """NumPy inputs as float64 CPU tensors (None stays None)."""
    return [None if a is None else torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in arrays]


def _like(values: np.ndarray, ref: torch.Tensor) -> torch.Tensor:
    """Constants as a tensor of ``ref``'s dtype and device."""
    return torch.as_tensor(values, dtype=ref.dtype, device=ref.device)


def _seed_of(*key: Any) -> int:
    import zlib

    return (LIGHT_SEED * 1_000_003 + zlib.crc32(_key_text(key).encode())) % 2**63


def _key_text(x: Any) -> str:
    """``repr`` of a seed key as it reads under NumPy's legacy 1.13 printing, in any thread.

    colour-science turns that printing on when imported, but NumPy keeps print
    options per thread (a context variable): a light model built in another
    thread read its NumPy floats' ``repr`` differently, so it was seeded
    differently. The key's text is now made here: NumPy floats as 17
    significant digits (``.0`` added to an integral value), the seeds every
    light model was drawn with.
    """
    if isinstance(x, tuple):
        items = [_key_text(v) for v in x]
        return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"
    if isinstance(x, np.floating):
        text = "%.17g" % float(x)
        return text if any(ch in text for ch in ".ein") else text + ".0"
    if isinstance(x, np.integer):
        return repr(int(x))
    return repr(x)
