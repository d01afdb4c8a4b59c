"""ControlNet-depth control images from disparity.

``control_v11f1p_sd15_depth`` was trained on normalised inverse depth
(MiDaS-style): near is bright, far is dark. Disparity is inverse depth up to
the rig's ``f B``, so the control image is the disparity normalised to [0, 1],
with one normalisation for both views (their 1st and 99th percentiles
together) so that the same surface gets the same grey in each; pixels without
disparity are black (far). H x W disparity in, H x W x 3 float32 out.
"""

from __future__ import annotations

import numpy as np


def control_images(left_disparity: np.ndarray, right_disparity: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """(left control, right control, the normalisation used)."""
    both = np.concatenate([left_disparity[np.isfinite(left_disparity)], right_disparity[np.isfinite(right_disparity)]])
    lo, hi = (np.percentile(both, [1, 99]) if both.size else (0.0, 1.0))
    hi = max(float(hi), float(lo) + 1e-6)

    def one(d: np.ndarray) -> np.ndarray:
        v = np.clip((np.nan_to_num(d, nan=lo) - lo) / (hi - lo), 0, 1)
        v[~np.isfinite(d)] = 0.0
        return np.repeat(v[..., None], 3, axis=2).astype(np.float32)

    return one(left_disparity), one(right_disparity), {"disparity_lo": float(lo), "disparity_hi": float(hi),
                                                        "convention": "normalised disparity (inverse depth), near bright"}
