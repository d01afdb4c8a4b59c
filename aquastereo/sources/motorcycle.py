"""The Middlebury 2014 Motorcycle pair that scikit-image ships (quarter resolution).

Calibration as scikit-image documents it for the down-sampled images: focal
length 994.978 px, principal point (311.193, 254.877), doffs 31.086 px,
baseline 193.001 mm.
"""

from __future__ import annotations

import numpy as np

from ..sample import Calibration, StereoSample
from .base import Source

MOTORCYCLE_CALIBRATION = Calibration(
    fx=994.978, fy=994.978, cx=311.193, cy=254.877, baseline=0.193001, doffs=31.086
)


def load_motorcycle() -> StereoSample:
    """Left, right and ground-truth disparity of Motorcycle, as a :class:`StereoSample`."""
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    disp = np.where(np.isfinite(disp), disp, np.nan).astype(np.float32)
    return StereoSample(
        left=left, right=right, disparity=disp, calibration=MOTORCYCLE_CALIBRATION,
        id="motorcycle", source="middlebury-motorcycle",
        # Middlebury's calib.txt gives ndisp=270 at full size; scikit-image's copy is 1/4 of it.
        meta={"ndisp": 270 / 4},
    )


class MotorcycleSource(Source):
    spec = "middlebury-motorcycle"
    size = 1

    def __init__(self) -> None:
        self._sample: StereoSample | None = None

    def get(self, index: int) -> StereoSample:
        if self._sample is None:
            self._sample = load_motorcycle()
        return self._sample
