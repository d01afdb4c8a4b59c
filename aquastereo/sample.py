"""The data every stage passes on: a calibrated stereo pair with disparity.

Conventions (see DESIGN.md): disparity is the left view's, in pixels, with
``x_right = x_left - d``, float32 and NaN where unknown. Images are float32
RGB, H x W x 3; ``left``/``right`` are display sRGB in [0, 1], the
``*_linear`` fields are scene-linear.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics of a rectified pair and its baseline.

    ``fx, fy, cx, cy`` in pixels, ``baseline`` in metres, ``doffs`` in pixels
    (Middlebury's principal point offset between the views). Depth follows
    ``z = fx * baseline / (d + doffs)``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    doffs: float = 0.0

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "baseline", "doffs"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"calibration {name} must be a finite number, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"focal length must be positive, got fx={self.fx} fy={self.fy}")
        if self.baseline <= 0:
            raise InputError(f"baseline must be positive, got {self.baseline} m")

    def scaled(self, factor: float) -> "Calibration":
        """The calibration of the images resized by ``factor`` (pixel-centre aligned)."""
        return Calibration(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            baseline=self.baseline,
            doffs=self.doffs * factor,
        )

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Calibration":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise InputError(f"unknown calibration fields: {', '.join(sorted(unknown))}")
        values = {}
        for k, v in data.items():
            try:
                values[k] = float(v)
            except (TypeError, ValueError):
                raise InputError(f"calibration {k} must be a number, got {v!r}") from None
        missing = [f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING and f.name not in values]
        if missing:
            raise InputError(f"incomplete calibration: no {', '.join(missing)}")
        return cls(**values)


@dataclass
class StereoSample:
    """A rectified stereo pair with the left view's disparity.

    Attributes:
        left, right: H x W x 3 float32 display sRGB in [0, 1].
        disparity: H x W float32 left disparity in pixels, NaN unknown.
        calibration: the pair's :class:`Calibration`.
        id: a stable name for the sample.
        source: where the pair came from (dataset reference).
        valid: optional H x W bool, pixels with ground truth in both views.
        meta: anything else a stage records about the sample.
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    calibration: Calibration
    id: str = "sample"
    source: str = ""
    valid: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.left = _as_rgb(self.left, "left")
        self.right = _as_rgb(self.right, "right")
        if self.left.shape != self.right.shape:
            raise InputError(
                f"{self.id}: left and right images differ in size: {self.left.shape[1]}x{self.left.shape[0]}"
                f" vs {self.right.shape[1]}x{self.right.shape[0]}"
            )
        disp = np.asarray(self.disparity, dtype=np.float32)
        if disp.ndim == 3 and disp.shape[2] == 1:
            disp = disp[..., 0]
        if disp.shape != self.left.shape[:2]:
            raise InputError(
                f"disparity has shape {disp.shape}, expected {self.left.shape[:2]} (the images' H x W)"
            )
        disp = np.where(np.isfinite(disp), disp, np.nan).astype(np.float32)
        known = disp[np.isfinite(disp)]
        if known.size == 0:
            raise InputError(f"{self.id}: disparity has no valid pixel (all NaN or inf)")
        negative = int(np.count_nonzero(known < 0))
        if negative:
            hint = " (mostly negative: wrong sign convention? expected x_right = x_left - d)" if negative > known.size / 2 else ""
            raise InputError(f"{self.id}: disparity has {negative} negative pixels{hint}")
        self.disparity = disp
        if self.valid is not None:
            valid = np.asarray(self.valid, dtype=bool)
            if valid.shape != disp.shape:
                raise InputError(f"valid mask has shape {valid.shape}, expected {disp.shape}")
            self.valid = valid

    @property
    def height(self) -> int:
        return int(self.left.shape[0])

    @property
    def width(self) -> int:
        return int(self.left.shape[1])


def as_float(image: np.ndarray) -> np.ndarray:
    """8- and 16-bit images scaled to [0, 1], anything else as float32 (the one place that scales bit depths)."""
    image = np.asarray(image)
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if image.dtype == np.uint16:
        return image.astype(np.float32) / 65535.0
    return image.astype(np.float32)


def _as_rgb(image: np.ndarray, name: str) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{name} image must be H x W x 3 RGB, got shape {image.shape}")
    return as_float(image)
