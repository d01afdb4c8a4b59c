"""Colour and contrast statistics that underwater-image work uses without learned weights.

For comparing CG, hybrid and diffusion sets made from one source (``aquastereo
check DIR --stats``). Images are H x W x 3 sRGB in [0, 1]. CIE Lab (D65) comes
from colour-science.

- Lab means and RMS contrast: mean L*, a*, b*; the standard deviation of L*/100.
- UCIQE (Yang & Sowmya 2015): ``0.4680 sigma_c + 0.2745 con_l + 0.2576 mu_s``
  with sigma_c the standard deviation of chroma C*/100, con_l the spread of
  L*/100 between its 1st and 99th percentiles, and mu_s the mean saturation
  ``C* / sqrt(C*^2 + L*^2)`` (implementations differ in these normalisations;
  these are ours, fixed and recorded).
- UIQM (Panetta, Gao & Agaian 2016): ``0.0282 UICM + 0.2953 UISM + 3.5753 UIConM``
  on 0..255 values: UICM from the alpha-trimmed (10 % each side) mean and
  variance of RG = R - G and YB = (R + G) / 2 - B; UISM the luminance-weighted
  EME of each channel's Sobel edge map times the channel, over 8 x 8 blocks;
  UIConM the PLIP logAMEE of the intensity over 8 x 8 blocks (gamma = 1026).
"""

from __future__ import annotations

import numpy as np

BLOCK = 8
PLIP_GAMMA = 1026.0


def lab(srgb: np.ndarray) -> np.ndarray:
    import colour

    img = np.clip(np.asarray(srgb, dtype=np.float64), 0, 1)
    white = colour.RGB_COLOURSPACES["sRGB"].whitepoint  # Lab relative to sRGB's own D65 white: grey is a* = b* = 0
    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(img, illuminant=white), illuminant=white)


def uciqe(srgb: np.ndarray) -> float:
    L, a, b = np.moveaxis(lab(srgb), -1, 0)
    chroma = np.hypot(a, b)
    sigma_c = float(np.std(chroma / 100.0))
    lo, hi = np.percentile(L / 100.0, [1, 99])
    denom = np.sqrt(chroma ** 2 + L ** 2)
    sat = np.divide(chroma, denom, out=np.zeros_like(chroma), where=denom > 1e-9)
    return 0.4680 * sigma_c + 0.2745 * float(hi - lo) + 0.2576 * float(sat.mean())


def _trimmed(x: np.ndarray, alpha: float = 0.1) -> tuple[float, float]:
    x = np.sort(x.ravel())
    k = int(np.floor(alpha * x.size))
    core = x[k: x.size - k] if x.size - 2 * k > 0 else x
    mu = float(core.mean())
    return mu, float(np.mean((x - mu) ** 2))


def uicm(srgb: np.ndarray) -> float:
    rgb = np.asarray(srgb, dtype=np.float64) * 255.0
    rg = rgb[..., 0] - rgb[..., 1]
    yb = (rgb[..., 0] + rgb[..., 1]) / 2.0 - rgb[..., 2]
    mu_rg, var_rg = _trimmed(rg)
    mu_yb, var_yb = _trimmed(yb)
    return -0.0268 * np.hypot(mu_rg, mu_yb) + 0.1586 * np.sqrt(var_rg + var_yb)


def _blocks(channel: np.ndarray) -> np.ndarray:
    h, w = channel.shape
    k1, k2 = h // BLOCK, w // BLOCK
    c = channel[: k1 * BLOCK, : k2 * BLOCK]
    return c.reshape(k1, BLOCK, k2, BLOCK).transpose(0, 2, 1, 3).reshape(k1 * k2, BLOCK * BLOCK)


def _eme(channel: np.ndarray) -> float:
    b = _blocks(channel)
    if not b.size:
        return 0.0
    hi, lo = b.max(1), b.min(1)
    ok = (lo > 0) & (hi > 0)
    return float(2.0 / len(b) * np.sum(np.log(hi[ok] / lo[ok]))) if ok.any() else 0.0


def uism(srgb: np.ndarray) -> float:
    import cv2

    rgb = np.asarray(srgb, dtype=np.float64) * 255.0
    total = 0.0
    for weight, c in zip((0.299, 0.587, 0.114), np.moveaxis(rgb, -1, 0)):
        edges = np.hypot(cv2.Sobel(c, cv2.CV_64F, 1, 0, ksize=3), cv2.Sobel(c, cv2.CV_64F, 0, 1, ksize=3))
        total += weight * _eme(edges * c / 255.0)
    return total


def uiconm(srgb: np.ndarray) -> float:
    g = PLIP_GAMMA
    intensity = np.asarray(srgb, dtype=np.float64).mean(axis=2) * 255.0
    b = _blocks(intensity)
    if not b.size:
        return 0.0
    hi, lo = b.max(1), b.min(1)
    top = g * (hi - lo) / (g - lo)  # PLIP difference
    bottom = hi + lo - hi * lo / g  # PLIP sum
    ratio = np.divide(top, bottom, out=np.zeros_like(top), where=bottom > 1e-12)
    terms = np.where(ratio > 0, ratio * np.log(np.where(ratio > 0, ratio, 1.0)), 0.0)
    s = terms.sum()
    return float(g - g * (1 - s / g) ** (1.0 / len(b)))  # PLIP scalar product (1/k) (x) sum


def uiqm(srgb: np.ndarray) -> float:
    return 0.0282 * uicm(srgb) + 0.2953 * uism(srgb) + 3.5753 * uiconm(srgb)


def image_stats(srgb: np.ndarray) -> dict[str, float]:
    L, a, b = np.moveaxis(lab(srgb), -1, 0)
    return {"L_mean": float(L.mean()), "a_mean": float(a.mean()), "b_mean": float(b.mean()),
            "rms_contrast": float(np.std(L / 100.0)), "uciqe": uciqe(srgb), "uicm": uicm(srgb),
            "uism": uism(srgb), "uiconm": uiconm(srgb), "uiqm": uiqm(srgb)}
