"""The Henyey-Greenstein phase function: its value and its inverse-CDF sample (NumPy only, so that
resolving a water's optics does not import torch)."""

from __future__ import annotations

import math

import numpy as np


def hg_phase(cos_theta: np.ndarray, g: float) -> np.ndarray:
    """Henyey-Greenstein phase function, 1/sr; ``cos_theta`` between travel directions before and after."""
    return (1.0 - g * g) / (4.0 * math.pi * (1.0 + g * g - 2.0 * g * cos_theta) ** 1.5)


def sample_hg_cos(g: float, xi: np.ndarray) -> np.ndarray:
    """Inverse-CDF sample of the HG scattering cosine from uniforms ``xi``."""
    if abs(g) < 1e-4:
        return 1.0 - 2.0 * xi
    s = (1.0 - g * g) / (1.0 - g + 2.0 * g * xi)
    return np.clip((1.0 + g * g - s * s) / (2.0 * g), -1.0, 1.0)
