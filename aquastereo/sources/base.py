"""The source interface, the spec parser and resizing."""

from __future__ import annotations

from abc import ABC, abstractmethod

import cv2
import numpy as np

from ..errors import InputError
from ..sample import StereoSample


class Source(ABC):
    """A finite or unbounded sequence of source pairs.

    ``size`` is the number of distinct pairs, or ``None`` when unbounded
    (procedural). ``get(i)`` must be deterministic in ``i``.
    """

    spec: str
    size: int | None

    @abstractmethod
    def get(self, index: int) -> StereoSample:
        """The ``index``-th pair (for finite sources, ``index < size``)."""

    def check(self, index: int) -> None:
        """Raise :class:`InputError` if pair ``index`` is unusable; run before anything is written.

        The default reads the pair; sources with many large pairs check headers only.
        """
        self.get(index)


def resize_sample(sample: StereoSample, scale: float) -> StereoSample:
    """Resize a pair by ``scale``: images by area/linear filtering, disparity scaled by ``scale``.

    Disparity is resampled by nearest neighbour at pixel centres so that NaN
    holes and depth edges stay sharp, then multiplied by ``scale``.
    """
    if scale == 1.0:
        return sample
    if not (0.0 < scale <= 4.0):
        raise InputError(f"--scale must be in (0, 4], got {scale}")
    h, w = sample.height, sample.width
    nh, nw = max(8, int(round(h * scale))), max(8, int(round(w * scale)))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    left = cv2.resize(sample.left, (nw, nh), interpolation=interp)
    right = cv2.resize(sample.right, (nw, nh), interpolation=interp)
    ys = np.clip(((np.arange(nh) + 0.5) * h / nh).astype(int), 0, h - 1)
    xs = np.clip(((np.arange(nw) + 0.5) * w / nw).astype(int), 0, w - 1)
    disp = sample.disparity[ys][:, xs] * (nw / w)
    valid = None if sample.valid is None else sample.valid[ys][:, xs]
    return StereoSample(
        left=np.clip(left, 0, 1), right=np.clip(right, 0, 1), disparity=disp,
        calibration=sample.calibration.scaled(nw / w), id=sample.id, source=sample.source,
        valid=valid, meta=dict(sample.meta, scale=scale, **({"ndisp": sample.meta["ndisp"] * nw / w} if "ndisp" in sample.meta else {})),
    )
