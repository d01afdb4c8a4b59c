"""Pseudo ground truth: disparity for rectified pairs that have none, from a stereo matcher.

The paper's route to a large corpus: a strong matcher labels rectified pairs,
and only the labels that survive a left-right check are kept. The left
disparity ``d_L`` comes from ``(left, right)``; the right view's disparity
``d_R`` from the mirrored pair ``(flip(right), flip(left))``, flipped back. A
left pixel keeps its label when the right view agrees where it lands::

    |d_L(x, y) - d_R(x - d_L(x, y), y)| <= tolerance_px

(``d_R`` read by linear interpolation); everything else becomes NaN.

The matcher is any ``predict(left, right, ndisp) -> H x W disparity`` callable
(``generate`` builds it from ``--pseudo-gt METHOD``: a checkpoint, or ``sgbm``),
so this module does not depend on :mod:`aquastereo.stereo`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..errors import InputError

LR_TOLERANCE_PX = 1.0

Predict = Callable[[np.ndarray, np.ndarray, float | None], np.ndarray]


def lr_check(d_left: np.ndarray, d_right: np.ndarray, tolerance_px: float = LR_TOLERANCE_PX) -> np.ndarray:
    """True where the left disparity agrees with the right view's disparity at the matched pixel."""
    d_left = np.asarray(d_left, dtype=np.float64)
    d_right = np.asarray(d_right, dtype=np.float64)
    h, w = d_left.shape
    xs = np.arange(w)[None, :] - d_left
    inside = np.isfinite(xs) & (xs >= 0) & (xs <= w - 1)
    x0 = np.clip(np.floor(np.nan_to_num(xs)), 0, w - 1).astype(int)
    x1 = np.clip(x0 + 1, 0, w - 1)
    t = np.nan_to_num(xs) - x0
    rows = np.arange(h)[:, None]
    at = (1 - t) * d_right[rows, x0] + t * d_right[rows, x1]
    ok = inside & np.isfinite(d_left) & (d_left >= 0) & np.isfinite(at)
    ok[ok] = np.abs(d_left[ok] - at[ok]) <= tolerance_px
    return ok


@dataclass
class PseudoLabeler:
    """Labels a pair with ``predict`` and the left-right check; ``record`` says what did it."""

    predict: Predict
    record: dict[str, Any]
    tolerance_px: float = LR_TOLERANCE_PX

    def label(self, left: np.ndarray, right: np.ndarray, ndisp: float | None, where: str) -> tuple[np.ndarray, dict]:
        d_left = np.asarray(self.predict(left, right, ndisp), dtype=np.float32)
        d_right = np.asarray(self.predict(right[:, ::-1].copy(), left[:, ::-1].copy(), ndisp), dtype=np.float32)[:, ::-1]
        if d_left.shape != left.shape[:2] or d_right.shape != left.shape[:2]:
            raise InputError(f"{where}: the pseudo-label matcher returned {d_left.shape}, not {left.shape[:2]}")
        keep = lr_check(d_left, d_right, self.tolerance_px)
        if not keep.any():
            raise InputError(f"{where}: no pixel of the pseudo labels passes the left-right check "
                             f"({self.record.get('method')}); is the matcher trained?")
        disp = np.where(keep, d_left, np.nan).astype(np.float32)
        info = dict(self.record, lr_tolerance_px=self.tolerance_px, masked_share=float(1.0 - keep.mean()))
        return disp, info
