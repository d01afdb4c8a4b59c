"""Where an image holds its scene: the direct signal against the camera's noise and quantisation floor.

A rendered pixel is ``I = D + V``: the direct signal ``D``, the surface's
light that reaches the camera without being scattered, ``J exp(-c r)``, and
everything else ``V``: the veil (the water's own light) and the surfaces'
forward-scattered light, which is spread over angles far wider than a pixel
and carries no detail of the scene at that pixel. Ground truth can be learned,
or tested, only where ``D`` changes what the camera records. For each pixel
and band, with the exposure gain ``g`` that was applied to the written images::

    delta  = code(g I) - code(g (I - D))                 8-bit sRGB codes the direct signal adds
    sigma  = code(g I + s(g I)) - code(g I)              the camera noise, in codes at that level
    s(x)^2 = x / full_well + (read / full_well)^2        Poisson-Gaussian, x in [0, 1] of full scale
    floor  = max(1 code, sigma)                          one quantisation step at least

and the pixel is **observable** where ``delta >= margin * floor`` in at
least one band. ``code`` is the written encoding (the nearest 8-bit sRGB
code of the clipped value, :func:`aquastereo.io.linear_to_srgb8`), so a
direct signal that the rounding swallows counts for nothing. A left pixel
with ground truth is observable in the pair when it is observable in the
left view and its match (``x - d``, rounded) is observable in the right.

Both renderers hand over ``D`` from their own surfaces and ranges: the
analytic renderer its direct term before the forward spread is added,
Mitsuba ``J exp(-c r)`` at the ranges it rendered
(:func:`aquastereo.render.mitsuba_render.unscattered_parts`, times the spectral direct factor; its passes hold
that part mixed with the forward-scattered light).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


#: The default margin: the direct signal must add at least twice the floor (two codes, or 2 sigma of noise).
DEFAULT_MARGIN = 2.0
#: generate warns when a set's observable fraction (of its pixels with ground truth) falls below this.
WARN_BELOW = 0.5


@dataclass(frozen=True)
class CameraNoise:
    """A Poisson-Gaussian sensor at the written exposure: electrons at full scale (code 255) and read noise.

    The defaults are a modest machine-vision sensor (about 40 dB SNR at full scale).
    """

    full_well_e: float = 10000.0
    read_noise_e: float = 10.0

    def sigma(self, x: np.ndarray) -> np.ndarray:
        """Noise standard deviation at linear level ``x`` (fraction of full scale)."""
        x = np.clip(x, 0.0, 1.0)
        return np.sqrt(x / self.full_well_e + (self.read_noise_e / self.full_well_e) ** 2)

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def view_observable(total: np.ndarray, direct: np.ndarray, margin: float = DEFAULT_MARGIN,
                    noise: CameraNoise = CameraNoise()) -> np.ndarray:
    """Pixels of one view whose direct signal clears the floor, H x W bool.

    Args:
        total: H x W x 3 linear radiance as exposed for writing (``g I``; 1 is full scale).
        direct: H x W x 3 its direct part (``g D``), same units.
    """
    from ..io.images import linear_to_srgb8

    total = np.nan_to_num(np.asarray(total, dtype=np.float32), nan=0.0)
    direct = np.clip(np.nan_to_num(np.asarray(direct, dtype=np.float32), nan=0.0), 0.0, None)
    code = linear_to_srgb8(total).astype(np.int16)
    without = linear_to_srgb8(np.clip(total - direct, 0.0, None)).astype(np.int16)
    delta = code - without
    bumped = linear_to_srgb8(total + noise.sigma(total).astype(np.float32)).astype(np.int16)
    floor = np.maximum(1, bumped - code)
    return np.any(delta >= margin * floor, axis=2)


def pair_observable(valid: np.ndarray, disparity: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Left pixels with ground truth (``valid``) observable in the left view and at their match in the right.

    ``left``, ``right``: each view's :func:`view_observable` map. H x W bool.
    """
    h, w = valid.shape
    xr = np.round(np.arange(w)[None, :] - np.nan_to_num(disparity, nan=-1e9)).astype(np.int64)
    inside = valid & (xr >= 0) & (xr < w)
    rows = np.broadcast_to(np.arange(h)[:, None], valid.shape)
    at_match = np.zeros_like(valid)
    at_match[inside] = right[rows[inside], xr[inside]]
    return valid & left & at_match


def record(observable: np.ndarray, valid: np.ndarray, margin: float, noise: CameraNoise, how: str) -> dict:
    """The sample's ``observability`` record for meta.json and the manifest."""
    n_valid = int(np.count_nonzero(valid))
    n_obs = int(np.count_nonzero(observable))
    return {"fraction": n_obs / n_valid if n_valid else 0.0, "observable_pixels": n_obs, "valid_pixels": n_valid,
            "margin": float(margin), "noise": noise.to_dict(), "direct_signal": how,
            "definition": "code(gI) - code(g(I - D)) >= margin * max(1, noise in codes) in a band, "
                          "in the left view and at the match in the right (aquastereo.render.observability)"}
