"""The analytic renderer: the revised underwater image formation model, per pixel.

Akkaynak & Treibitz (2018)::

    I = J * T_D(r) + V(v, r)

with ``r`` the range along each pixel's ray and ``v`` its direction. The
direct transmission ``T_D`` and the veil ``V`` come from the shared light
model (:mod:`aquastereo.media.light`), the same numbers the Mitsuba renderer
uses: ``T_D`` is the forward-scattering transmission of an extended surface
(``direct="forward"``, the default; between exp(-a r) and exp(-c r)) or
Beer-Lambert exp(-c r) (``direct="beam"``); ``V`` is the path radiance of
the sun's light scattered by the water along that ray, exact single
scattering plus tabulated multiple scattering, which is the revised model's
``B_inf (1 - exp(-beta_B r))`` with ``B_inf`` and ``beta_B`` per view
direction. Lighting follows the Mitsuba scene (see
:mod:`aquastereo.render.mitsuba_render`): the clean linear image is the
surface radiance under daylight, scaled by the downwelling light left at the
camera depth (``sun_at_depth``) whatever the surface's orientation;
artificial lights on the rig (:data:`aquastereo.media.light.SPOT_OFFSET_M`
beside the cameras) add their reflected light, with the spots' beam profile, and their light scattered once by the water
(:func:`aquastereo.media.light.spot_veil`; their multiple scattering is
left out, so the spots' veil is a lower bound).

The right view is the left view's surface seen from the right camera: its
range comes from the right-view disparity found by
:func:`aquastereo.geometry.right_view_disparity`, its radiance is the left
texture at the matching left column, so the pair agrees with the disparity
by construction. Disoccluded right pixels take the clean right photo's
colour at the farther neighbouring range, and are flagged in ``right_valid``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..errors import InputError
from ..geometry import depth_to_range, disparity_to_depth, fill_disparity_holes, ray_directions, right_view_disparity
from ..media.light import (
    DIRECT_MODELS, SPREAD_EDGES_DEG, SPREAD_RANGES_M, InWaterLight, blocker_range, light_for, spot_irradiance, spot_veil,
)
from ..media.optics import WaterOptics
from ..sample import Calibration
from ..stage import report


def spot_radiance(albedo: np.ndarray, range_m: np.ndarray, dirs: np.ndarray, origin: np.ndarray, baseline: float,
                  optics: WaterOptics, spot_power: float) -> np.ndarray:
    """Radiance leaving the surface under the rig's lights, before the camera-side water, H x W x 3.

    Each spot's irradiance (:func:`aquastereo.media.light.spot_irradiance`:
    ``pi * spot_power * falloff / d^2``, attenuated by ``exp(-c d)`` on its
    way out) on a Lambertian surface taken to face the camera (incidence
    cosine ``u . v``), reflected as ``albedo * E / pi``.
    """
    r = np.where(np.isfinite(range_m), range_m, 0.0)
    points = origin + dirs * r[..., None]
    e, unit = spot_irradiance(points, baseline, spot_power, np.asarray(optics.c))
    incidence = np.clip(np.einsum("shwk,hwk->shw", unit, dirs), 0.0, None)[..., None]
    return albedo * (e * incidence).sum(axis=0) / np.pi


#: The forward-scattered light is spread at a resolution whose longer side is at most this (px).
SPREAD_MAX_SIDE = 192


def scattered_light(signal: np.ndarray, range_m: np.ndarray, calib: Calibration, light: InWaterLight) -> np.ndarray:
    """The forward-scattered part of the surfaces' light at the camera, H x W x 3.

    The light a surface sends towards the camera is spread by the water
    around its line of sight by the light model's point-spread function in
    angle (:func:`aquastereo.media.light.forward_spread`) for that
    surface's range: the surface radiance is split into layers by range
    (linear weights in log range between the tabulated ranges), each layer
    convolved with its own spread and the layers summed. Light from outside
    the image is taken as none (the scene ends with the picture, as the
    lifted mesh does). Computed at reduced resolution (the spread is wide);
    the unscattered part is not included.

    The convolutions are done at once in the frequency domain (a sum of
    convolutions is one inverse transform of the summed products); the
    kernels' transforms depend only on the light, the focal lengths and the
    reduced size, and are kept for the next call (:func:`_spread_spectra`).

    Args:
        signal: H x W x 3 surface radiance (before the camera-side water).
        range_m: H x W range (m; non-finite: no surface).
    """
    from scipy import fft

    h, w = range_m.shape
    finite = np.isfinite(range_m) & (range_m > 0)
    if not finite.any():
        return np.zeros((h, w, 3))
    f = max(1, int(np.ceil(max(h, w) / SPREAD_MAX_SIDE)))
    hs, ws = -(-h // f), -(-w // f)
    levels = SPREAD_RANGES_M
    n_levels = len(levels)
    # Each pixel's weight on the two tabulated ranges around its own (log range).
    r = np.clip(range_m[finite], levels[1], levels[-1])
    idx = np.clip(np.searchsorted(levels, r, side="right") - 1, 1, n_levels - 2)
    t = (np.log(r) - np.log(levels[idx])) / (np.log(levels[idx + 1]) - np.log(levels[idx]))
    # Block means at the reduced size, per range layer, in one pass: each pixel adds its radiance,
    # weighted, to its block's two layers (blocks past the picture's edge count as dark).
    cell = ((np.arange(h)[:, None] // f) * ws + np.arange(w)[None, :] // f)[finite] * n_levels + idx
    used = np.bincount(idx, minlength=n_levels) > 0
    active = np.flatnonzero(used | np.roll(used, 1))  # the layers below and above each pixel's range
    layers = np.zeros((3, hs * ws * n_levels))
    for k in range(3):
        s = signal[..., k][finite]
        layers[k] = (np.bincount(cell, weights=s * (1.0 - t), minlength=hs * ws * n_levels)
                     + np.bincount(cell + 1, weights=s * t, minlength=hs * ws * n_levels))
    layers = layers.reshape(3, hs, ws, n_levels)[..., active].transpose(3, 0, 1, 2) / (f * f)  # (A, 3, hs, ws)
    shape, spectra = _spread_spectra(light, float(calib.fx), float(calib.fy), hs, ws, f)
    total = np.zeros((3, shape[0], shape[1] // 2 + 1), dtype=np.complex128)
    for a, j in enumerate(active):
        total += fft.rfft2(layers[a], s=shape, workers=-1) * spectra(int(j))
    low = fft.irfft2(total, s=shape, workers=-1)[:, hs - 1: 2 * hs - 1, ws - 1: 2 * ws - 1]  # "same" part
    low = np.clip(low, 0.0, None).transpose(1, 2, 0)
    out = low[(np.arange(h) // f)[:, None], (np.arange(w) // f)[None, :]]  # each pixel takes its block's value
    out[~finite] = 0.0
    return out


@lru_cache(maxsize=2)  # both views of a pair share an entry; a sweep moves on to the next
def _spread_spectra(light: InWaterLight, fx: float, fy: float, hs: int, ws: int, f: int):
    """The transform size and, per range layer (computed when first asked), the 3 kernels' transforms.

    A kernel is the layer's spread in angle laid on the reduced pixel grid:
    each angle bin's share divided evenly among the pixels whose centre
    falls in it; bins narrower than a pixel fall on the centre pixel, those
    past the picture's edge are lost.
    """
    from scipy import fft

    dy = np.arange(-(hs - 1), hs)[:, None] * (f / fy)
    dx = np.arange(-(ws - 1), ws)[None, :] * (f / fx)
    angle = np.degrees(np.arctan(np.hypot(dx, dy)))
    n_bins = len(SPREAD_EDGES_DEG) - 1
    bins = np.clip(np.searchsorted(SPREAD_EDGES_DEG, angle, side="right") - 1, 0, n_bins - 1)
    counts = np.bincount(bins.ravel(), minlength=n_bins)
    sub_pixel = (counts == 0) & (SPREAD_EDGES_DEG[1:] <= angle.max())
    share = np.where(counts[bins] > 0, 1.0 / np.maximum(counts[bins], 1), 0.0)
    shape = (fft.next_fast_len(3 * hs - 2, real=True), fft.next_fast_len(3 * ws - 2, real=True))
    cache: dict[int, np.ndarray] = {}

    def spectra(j: int) -> np.ndarray:
        if j not in cache:
            per_bin = light.spread[j]  # (n_bins, 3)
            kernels = per_bin[bins].transpose(2, 0, 1) * share
            kernels[:, hs - 1, ws - 1] += per_bin[sub_pixel].sum(axis=0)
            cache[j] = fft.rfft2(kernels, s=shape, workers=-1)
        return cache[j]

    return shape, spectra


@dataclass
class AnalyticRender:
    """Linear images (H x W x 3), ranges (H x W, metres), the right view's coverage, and the parts.

    ``direct`` and ``veil`` hold each view's direct signal and veil (2 x H x W x 3)
    so that benchmarks can compare them with the volumetric render's passes.
    """

    left_linear: np.ndarray
    right_linear: np.ndarray
    left_range: np.ndarray
    right_range: np.ndarray
    right_valid: np.ndarray
    direct: np.ndarray | None = None
    veil: np.ndarray | None = None
    settings: dict | None = None


def render_pair_analytic(
    left_linear: np.ndarray, right_linear: np.ndarray, disparity: np.ndarray, calib: Calibration,
    optics: WaterOptics, lights: str = "sun", spot_power: float = 1.0, *,
    depth_m: float = 5.0, sun_zenith_deg: float = 30.0, direct: str = "forward",
    light: InWaterLight | None = None, keep_parts: bool = True,
) -> AnalyticRender:
    """Render a pair through the water with the revised model and the shared light model.

    Args:
        left_linear, right_linear: H x W x 3 scene-linear clean images.
        disparity: H x W left disparity (NaN holes are filled from the farther side for rendering).
        calib: the pair's calibration.
        optics: the band optics; ``depth_m`` and ``sun_zenith_deg`` place the camera and the sun.
        direct: "forward" (the light model's forward-scattering transmission) or "beam" (exp(-c r)).
        light: the light model (:func:`aquastereo.media.light.light_for`), made when omitted.
        keep_parts: keep each view's direct signal and veil (``direct``, ``veil``; None without).
    """
    if direct not in DIRECT_MODELS:
        raise InputError(f"direct must be one of {', '.join(DIRECT_MODELS)}, got {direct!r}")
    h, w = disparity.shape
    d_fill = fill_disparity_holes(disparity)
    z_left = disparity_to_depth(d_fill, calib)
    right_calib = Calibration(calib.fx, calib.fy, calib.cx + calib.doffs, calib.cy, calib.baseline, 0.0)
    r_left = depth_to_range(z_left, calib)
    d_right, x_src = right_view_disparity(d_fill, doffs=calib.doffs)
    right_valid = np.isfinite(d_right)
    # Disoccluded right pixels: range of the farther neighbouring surface along the row.
    d_right_filled = fill_disparity_holes(d_right) if right_valid.any() else d_fill
    # The right camera's rays: same intrinsics, shifted by doffs in x (Middlebury geometry).
    r_right = depth_to_range(disparity_to_depth(d_right_filled, calib), right_calib)
    # Right radiance: the left texture at the source column (bilinear along the row).
    xs = np.where(right_valid, x_src, 0.0)
    x0 = np.clip(np.floor(xs).astype(int), 0, w - 1)
    x1 = np.clip(x0 + 1, 0, w - 1)
    t = (xs - x0).astype(np.float32)[..., None]
    rows = np.arange(h)[:, None]
    tex_right = (1 - t) * left_linear[rows, x0] + t * left_linear[rows, x1]  # float32, as the left texture
    tex_right = np.where(right_valid[..., None], tex_right, right_linear)

    if light is None and ("sun" in lights or direct == "forward"):
        report("light model")
        light = light_for(optics, depth_m, sun_zenith_deg)
    outs, directs, veils = [], [], []
    views = ((left_linear, r_left, calib, np.zeros(3)), (tex_right, r_right, right_calib, np.array([calib.baseline, 0, 0])))
    for name, (albedo, range_m, cal, origin) in zip(("left", "right"), views):
        report(f"{name} view: direct light")
        dirs = ray_directions(h, w, cal)
        # In place where it can be: at 4000 x 3000 each H x W x 3 float64 temporary is 288 MB.
        sun = np.asarray(optics.sun_at_depth, dtype=np.float64)[None, None, :]
        sig = albedo * sun if "sun" in lights else np.zeros((h, w, 3))
        if "spot" in lights:
            sig += spot_radiance(np.asarray(albedo, dtype=np.float64), range_m, dirs, origin, calib.baseline,
                                 optics, spot_power)
        direct_img = np.exp(-np.asarray(optics.c)[None, None, :] * range_m[..., None])
        direct_img *= sig
        if direct == "forward":
            direct_img += scattered_light(sig, range_m, cal, light)
        del sig
        report(f"{name} view: veil")
        veil_img = light.veil(dirs, range_m, blocker_range(range_m)) if "sun" in lights else np.zeros((h, w, 3))
        if "spot" in lights:
            veil_img += spot_veil(dirs, range_m, origin, calib.baseline, spot_power, np.asarray(optics.c),
                                  np.asarray(optics.b), optics.g)
        if keep_parts:
            directs.append(direct_img.astype(np.float32))
            veils.append(veil_img.astype(np.float32))
        direct_img += veil_img
        outs.append(direct_img.astype(np.float32))
        del direct_img, veil_img, dirs
    settings = {"direct": direct, "light": light.to_record() if light is not None else None,
                "spot_backscatter": "single scattering (quadrature)" if "spot" in lights else None}
    return AnalyticRender(outs[0], outs[1], r_left, r_right, right_valid,
                          np.stack(directs) if keep_parts else None, np.stack(veils) if keep_parts else None,
                          settings)
