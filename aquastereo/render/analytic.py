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
direction. Light is spectral along the ray: the band's unscattered light,
its forward spread and its veil each carry the factor by which the spectral
integral over the band differs from one coefficient per band at that range
(``WaterOptics.spectral``). Lighting follows the Mitsuba scene (see
:mod:`aquastereo.render.mitsuba_render`): the clean linear image is the
surface radiance under daylight, scaled by the downwelling light left at the
camera depth (``sun_at_depth``), times the surface's share of it by its
orientation with ``shading="orientation"`` (:mod:`aquastereo.media.light.orientation`);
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

import math
from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from ..errors import InputError
from ..geometry import depth_to_range, disparity_to_depth, fill_disparity_holes, ray_directions, right_view_disparity
from ..media.light import (
    DIRECT_MODELS, SPREAD_EDGES_DEG, SPREAD_RANGES_M, InWaterLight, blocker_range, light_for, one_cpu_thread,
    spot_irradiance, spot_veil,
)
from ..media.optics import WaterOptics
from ..sample import Calibration
from ..progress import report
from .choices import SHADINGS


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
#: Range layers transformed per batched FFT call of the spread (bounds its temporaries).
SPREAD_LAYER_CHUNK = 8
#: Pixels per band in which the spread's per-pixel work is done (bounds its temporaries).
SPREAD_BAND_PIXELS = 1 << 19
#: Kernel transforms kept for (layer, nearer receiving range) pairs (about 1 MB each at SPREAD_MAX_SIDE).
SPREAD_PAIRS_KEPT = 96


def scattered_light(signal: torch.Tensor, range_m: torch.Tensor, calib: Calibration,
                    light: InWaterLight, out: torch.Tensor | None = None, margin: float = 0.0) -> torch.Tensor:
    """The forward-scattered part of the surfaces' light at the camera, V x H x W x 3, for V views at once.

    The light a surface sends towards the camera is spread by the water
    around its line of sight by the light model's point-spread function in
    angle (:func:`aquastereo.media.light.forward_spread`) for that
    surface's range: the surface radiance is split into layers by range
    (linear weights in log range between the tabulated ranges), each layer
    convolved with its own spread and the layers summed. A pixel whose own
    surface is nearer than a layer takes only the part of that layer's
    spread first scattered in front of its surface (the rest would have had
    to cross its surface: ``InWaterLight.spread_before``); receiving pixels
    are split between the tabulated ranges as the sources are, and each
    takes its two ranges' sums. With ``margin > 0`` the scene goes on past
    the picture: its border blocks are carried outwards by ``margin`` of each
    side (range layers and radiance alike), and past that each layer goes on
    to every angle as the mean of its outermost ring (so a uniform wall is
    uniform to the horizon), and a pixel near the border receives the light
    its neighbours outside the frame would send; ``margin=0``: the scene ends
    with the picture, as the lifted mesh does.
    Computed at reduced resolution (the spread is wide); the unscattered
    part is not included.

    The layers' block means are summed band by band of block rows (about
    :data:`SPREAD_BAND_PIXELS` pixels each, so the per-pixel temporaries stay
    small), by weighted bincounts in pixel order: the same bits in every
    process on the CPU. The convolutions are done in the frequency domain
    (a sum of convolutions is one inverse transform of the summed products,
    one per receiving range), on a grid of ``2 n - 1`` per side: the kernel
    spans ``2 n - 1`` pixels, so the wrap-around of the circular convolution
    falls outside the ``n`` pixels kept. The kernels' transforms depend only
    on the light, the focal lengths and the reduced size (not on ``cx``: the
    views of a pair share them), and are kept for the next call
    (:func:`_spread_spectra`).

    Args:
        signal: V x H x W x 3 surface radiance (before the camera-side water), one calibration's views.
        range_m: V x H x W range (m; non-finite: no surface).
        out: V x H x W x 3 to add the scattered light into (returned); a new tensor when omitted.
        margin: how far the scene goes on past each border, as a share of that side (>= 0).
    """
    if not margin >= 0.0:
        raise InputError(f"margin must be >= 0 (a share of each side), got {margin:g}")
    v, h, w = range_m.shape
    dev = signal.device
    out = torch.zeros(signal.shape, dtype=signal.dtype, device=dev) if out is None else out
    f = max(1, int(np.ceil(max(h, w) / SPREAD_MAX_SIDE)))
    hs, ws = -(-h // f), -(-w // f)
    n_levels = len(SPREAD_RANGES_M)
    band = max(1, SPREAD_BAND_PIXELS // (w * f))  # block rows per band
    surface = torch.isfinite(range_m) & (range_m > 0)  # pixels with a surface: they add and receive light
    cells, used = _layer_block_sums(signal, range_m, surface, f, hs, ws, band)
    used = used[:n_levels] > 0
    active = [int(j) for j in torch.nonzero(used | torch.roll(used, 1)).flatten()]  # layers below and above
    if not active:
        return out
    cells = cells[:, :, :, active].permute(3, 0, 4, 1, 2) / (f * f)  # (active layers, V, 3, hs, ws)
    mh, mw = int(round(margin * hs)), int(round(margin * ws))
    beyond = None
    if mh or mw:  # the scene past the frame: its border blocks carried outwards
        cells = torch.nn.functional.pad(cells.reshape(-1, 3, hs, ws), (mw, mw, mh, mh), mode="replicate")
        cells = cells.reshape(len(active), v, 3, hs + 2 * mh, ws + 2 * mw)
        # Past the carried border, each layer goes on to every angle as its outer ring's mean: spread
        # as (cells - beyond) inside plus ``beyond`` everywhere, whose spread is beyond x the whole kernel.
        ring = torch.ones(cells.shape[-2:], dtype=torch.bool, device=dev)
        ring[1:-1, 1:-1] = False
        beyond = cells[..., ring].mean(dim=-1)                                 # (active layers, V, 3)
        cells = cells - beyond[..., None, None]
    hp, wp = hs + 2 * mh, ws + 2 * mw
    shape, spectra = _spread_spectra(light, float(calib.fx), float(calib.fy), hp, wp, f, signal.dtype, dev)
    layers = torch.empty((*cells.shape[:3], shape[0], shape[1] // 2 + 1), dtype=torch.promote_types(
        signal.dtype, torch.complex64), device=dev)
    for a in range(0, len(active), SPREAD_LAYER_CHUNK):
        torch.fft.rfft2(cells[a: a + SPREAD_LAYER_CHUNK], s=shape, out=layers[a: a + SPREAD_LAYER_CHUNK])
    del cells
    if beyond is not None:  # each (source layer, receiving range)'s whole spread, all angles (3,)
        mass = torch.as_tensor(light.spread_before.sum(axis=2), dtype=signal.dtype, device=dev)   # (R, R, 3)
    received, nearer = [], None
    for a, k in enumerate(active):  # receiving ranges, nearest first
        part = layers[a] * spectra(k)  # the layers at or in front of k reach it whole
        nearer = part if nearer is None else nearer + part
        total = nearer.clone()
        for b in range(a + 1, len(active)):  # the layers behind it: what was scattered in front of k
            total += layers[b] * spectra(active[b], k)
        img = torch.fft.irfft2(total, s=shape)[..., hp - 1 + mh: hp - 1 + mh + hs, wp - 1 + mw: wp - 1 + mw + ws]
        if beyond is not None:
            whole = sum(beyond[b] * mass[active[b], active[b] if b <= a else k] for b in range(len(active)))
            img = img + whole[..., None, None]
        received.append(img.clamp(min=0.0))
    del layers, nearer
    low = torch.stack(received).permute(0, 1, 3, 4, 2)  # (receiving layers, V, hs, ws, 3)
    del received
    position = torch.zeros(n_levels + 1, dtype=torch.long, device=dev)
    position[active] = torch.arange(len(active), device=dev)
    _add_block_values(out, low, position, range_m, surface, f, band)
    return out


def _plane_weights(r: torch.Tensor, finite: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each pixel's lower tabulated range (index into SPREAD_RANGES_M) and its weight on the upper one,
    linear in log range (the ranges after the first, 0, are geometric); 0 where there is no surface."""
    n_levels = len(SPREAD_RANGES_M)
    first, step = math.log(SPREAD_RANGES_M[1]), math.log(SPREAD_RANGES_M[2] / SPREAD_RANGES_M[1])
    u = (torch.log(torch.where(finite, r, 1.0).clamp(float(SPREAD_RANGES_M[1]), float(SPREAD_RANGES_M[-1])))
         - first) / step
    below = u.floor().clamp(0, n_levels - 3)
    return below.long() + 1, torch.where(finite, u - below, 0.0)


def _layer_block_sums(signal: torch.Tensor, range_m: torch.Tensor, surface: torch.Tensor, f: int, hs: int, ws: int,
                      band: int):
    """Per view, block and range layer, the surfaces' radiance summed (V, hs, ws, layers, 3), and the
    count of pixels per layer (the last entry: pixels without a surface), band by band of block rows."""
    v, h, w = range_m.shape
    dev = signal.device
    n_levels = len(SPREAD_RANGES_M)
    cols = torch.arange(w, device=dev) // f
    cells = torch.zeros((v, hs, ws, n_levels, 3), dtype=signal.dtype, device=dev)
    used = torch.zeros(n_levels + 1, dtype=torch.long, device=dev)
    for k in range(v):
        for b0 in range(0, hs, band):
            b1 = min(hs, b0 + band)
            finite = surface[k, b0 * f: b1 * f]
            # Each pixel's weight on the two tabulated ranges around its own; pixels without a surface add nothing.
            idx, upper = _plane_weights(range_m[k, b0 * f: b1 * f], finite)
            upper = upper.flatten()
            used += torch.bincount(torch.where(finite, idx, n_levels).flatten(), minlength=n_levels + 1)
            block = (torch.arange(len(finite), device=dev) // f)[:, None] * ws + cols[None, :]
            key = (block * n_levels + idx).flatten()  # (block, lower layer); the upper layer is key + 1
            size = (b1 - b0) * ws * n_levels
            sig = signal[k, b0 * f: b1 * f]
            for c in range(3):
                sc = torch.where(finite, sig[..., c], 0.0).flatten()
                up = sc * upper
                part = (torch.bincount(key, weights=sc - up, minlength=size)
                        + torch.bincount(key + 1, weights=up, minlength=size))
                cells[k, b0:b1, :, :, c] = part.reshape(b1 - b0, ws, n_levels)
    return cells, used


def _add_block_values(out: torch.Tensor, low: torch.Tensor, position: torch.Tensor, range_m: torch.Tensor,
                      surface: torch.Tensor, f: int, band: int) -> None:
    """Add to each pixel with a surface its block's light received at its two tabulated ranges, weighted
    as the pixel's range lies between them (``low``: receiving layers x V x hs x ws x 3; ``position``: a
    tabulated range's index in it), band by band of block rows."""
    v, h, w = surface.shape
    hs, ws = low.shape[2:4]
    rows_of = low.reshape(-1, 3)  # one row per (receiving layer, view, block)
    cols = (torch.arange(w, device=out.device) // f)[None, :]
    for k in range(v):
        for b0 in range(0, hs, band):
            rows = slice(b0 * f, min(h, (b0 + band) * f))
            seen = surface[k, rows]
            idx, upper = _plane_weights(range_m[k, rows], seen)
            block = (torch.arange(rows.start, rows.stop, device=out.device) // f)[:, None] * ws + cols
            lo, hi = (torch.where(seen, position[i], 0) for i in (idx, idx + 1))  # pixels without a surface: 0
            a, b = (rows_of.index_select(0, ((p * v + k) * (hs * ws) + block).flatten()) for p in (lo, hi))
            value = torch.lerp(a, b, upper.reshape(-1, 1)).reshape(*seen.shape, 3)
            out[k, rows] += torch.where(seen[..., None], value, 0.0)


@lru_cache(maxsize=2)  # both views of a pair share an entry; a sweep moves on to the next
def _spread_spectra(light: InWaterLight, fx: float, fy: float, hs: int, ws: int, f: int,
                    dtype: torch.dtype, device: torch.device):
    """The transform size and ``spectra(j, k=None)``: per range layer ``j`` (and receiving range ``k``), the
    3 kernels' transforms (computed when first asked; the last :data:`SPREAD_PAIRS_KEPT` pairs are kept)."""
    from scipy import fft

    shape = (fft.next_fast_len(2 * hs - 1, real=True), fft.next_fast_len(2 * ws - 1, real=True))
    kernel = spread_kernels(light, fx, fy, hs, ws, f)
    whole: dict[int, torch.Tensor] = {}
    pairs: OrderedDict[tuple[int, int], torch.Tensor] = OrderedDict()

    def spectra(j: int, k: int | None = None) -> torch.Tensor:
        if k is None or k >= j:
            if j not in whole:
                whole[j] = torch.fft.rfft2(torch.as_tensor(kernel(j), dtype=dtype, device=device), s=shape)
            return whole[j]
        if (j, k) in pairs:
            pairs.move_to_end((j, k))
        else:
            pairs[j, k] = torch.fft.rfft2(torch.as_tensor(kernel(j, k), dtype=dtype, device=device), s=shape)
            if len(pairs) > SPREAD_PAIRS_KEPT:
                pairs.popitem(last=False)
        return pairs[j, k]

    return shape, spectra


def spread_kernels(light: InWaterLight, fx: float, fy: float, hs: int, ws: int, f: int):
    """A function of the range layer ``j`` (and the receiving range ``k``) giving its 3 kernels,
    (3, 2 hs - 1, 2 ws - 1), centre in the middle.

    A kernel is the layer's spread in angle laid on the reduced pixel grid
    (pixels ``f`` times the image's): each angle bin's share divided evenly
    among the pixels whose centre falls in it; bins narrower than a pixel
    fall on the centre pixel, those past the picture's edge are lost. With
    ``k < j``, the part of it first scattered nearer than range ``k``.
    """
    dy = np.arange(-(hs - 1), hs)[:, None] * (f / fy)
    dx = np.arange(-(ws - 1), ws)[None, :] * (f / fx)
    angle = np.degrees(np.arctan(np.hypot(dx, dy)))
    n_bins = len(SPREAD_EDGES_DEG) - 1
    bins = np.clip(np.searchsorted(SPREAD_EDGES_DEG, angle, side="right") - 1, 0, n_bins - 1)
    counts = np.bincount(bins.ravel(), minlength=n_bins)
    sub_pixel = (counts == 0) & (SPREAD_EDGES_DEG[1:] <= angle.max())
    share = np.where(counts[bins] > 0, 1.0 / np.maximum(counts[bins], 1), 0.0)

    def kernel(j: int, k: int | None = None) -> np.ndarray:
        per_bin = light.spread_before[j, j if k is None else k]  # (n_bins, 3): all of it for k >= j
        out = per_bin[bins].transpose(2, 0, 1) * share
        out[:, hs - 1, ws - 1] += per_bin[sub_pixel].sum(axis=0)
        return out

    return kernel


@dataclass
class AnalyticRender:
    """Linear images (H x W x 3), ranges (H x W, metres), the right view's coverage, and the parts.

    ``direct`` and ``veil`` hold each view's direct signal and veil (2 x H x W x 3)
    so that benchmarks can compare them with the volumetric render's passes;
    ``unscattered`` (2 x H x W x 3) the direct signal's unscattered part, ``J exp(-c r)`` (times the
    spectral factor, :meth:`aquastereo.media.optics.WaterOptics.spectral_factor`).
    """

    left_linear: np.ndarray
    right_linear: np.ndarray
    left_range: np.ndarray
    right_range: np.ndarray
    right_valid: np.ndarray
    direct: np.ndarray | None = None
    veil: np.ndarray | None = None
    settings: dict | None = None
    unscattered: np.ndarray | None = None


def render_pair_analytic(
    left_linear: np.ndarray, right_linear: np.ndarray, disparity: np.ndarray, calib: Calibration,
    optics: WaterOptics, lights: str = "sun", spot_power: float = 1.0, *,
    depth_m: float = 5.0, sun_zenith_deg: float = 30.0, direct: str = "forward",
    light: InWaterLight | None = None, keep_parts: bool = True, keep_unscattered: bool = False,
    device: str | torch.device = "cpu", margin: float = 0.0, shading: str = "flat",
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
        keep_unscattered: keep each view's unscattered direct signal ``J exp(-c r)`` (``unscattered``):
            the part that carries the scene's detail (:mod:`aquastereo.render.observability`).
        device: where the light is computed (torch, float32: "cpu", "cuda", ...). The geometry (the right
            view's disparity and ranges) is computed on the CPU; the images come back as NumPy arrays.
        margin: how far the scene goes on past each border for the forward spread, as a share of that
            side (:func:`scattered_light`; ``generate`` uses
            :data:`aquastereo.generate.config.SCENE_MARGIN`; 0 ends the scene with the picture). The
            veil's shading already carries the border outwards.
        shading: how the sun's light at depth falls on each surface: "flat" (every surface as a
            horizontal plate facing up: ``J = clean * sun_at_depth``) or "orientation" (times
            :func:`aquastereo.media.light.orientation.orientation_factor` of its normal, from each
            view's own disparity).
    """
    if shading not in SHADINGS:
        raise InputError(f"shading must be one of {', '.join(SHADINGS)}, got {shading!r}")
    if direct not in DIRECT_MODELS:
        raise InputError(f"direct must be one of {', '.join(DIRECT_MODELS)}, got {direct!r}")
    right_calib = Calibration(calib.fx, calib.fy, calib.cx + calib.doffs, calib.cy, calib.baseline, 0.0)
    r_left, r_right, right_valid, tex_right, d_right = _pair_geometry(left_linear, right_linear, disparity, calib,
                                                                      right_calib)
    if light is None and ("sun" in lights or direct == "forward"):
        report("light model")
        light = light_for(optics, depth_m, sun_zenith_deg)
    sun_shading = None
    if shading == "orientation" and "sun" in lights:
        from ..media.light.orientation import pair_shading

        sun_shading = pair_shading(light, disparity, calib, d_right)
    del d_right
    dev = torch.device(device)
    with one_cpu_thread(dev):
        return _render_light(left_linear, tex_right, r_left, r_right, right_valid, calib, right_calib,
                             optics, lights, spot_power, direct, light, keep_parts, keep_unscattered, dev, margin,
                             sun_shading, shading)


def _pair_geometry(left_linear, right_linear, disparity, calib, right_calib):
    """Both views' ranges, the right view's coverage and its radiance (the left texture at the matching
    left column): what :func:`render_pair_analytic` renders from (its temporaries go with this call)."""
    h, w = disparity.shape
    d_fill = fill_disparity_holes(disparity)
    r_left = depth_to_range(disparity_to_depth(d_fill, calib), calib)
    d_right, x_src = right_view_disparity(d_fill, doffs=calib.doffs)
    right_valid = np.isfinite(d_right)
    # Disoccluded right pixels: range of the farther neighbouring surface along the row.
    d_right_filled = fill_disparity_holes(d_right) if right_valid.any() else d_fill
    # The right camera's rays: same intrinsics, shifted by doffs in x (Middlebury geometry).
    r_right = depth_to_range(disparity_to_depth(d_right_filled, calib), right_calib)
    del d_fill, d_right
    # Right radiance: the left texture at the source column (bilinear along the row).
    xs = np.where(right_valid, x_src, 0.0)
    x0 = np.clip(np.floor(xs).astype(int), 0, w - 1)
    x1 = np.clip(x0 + 1, 0, w - 1)
    t = (xs - x0).astype(np.float32)[..., None]
    del xs, x_src
    rows = np.arange(h)[:, None]
    tex_right = (1 - t) * left_linear[rows, x0] + t * left_linear[rows, x1]  # float32, as the left texture
    tex_right = np.where(right_valid[..., None], tex_right, right_linear)
    return r_left, r_right, right_valid, tex_right, d_right_filled


def _render_light(left_linear, tex_right, r_left, r_right, right_valid, calib, right_calib, optics,
                  lights, spot_power, direct, light, keep_parts, keep_unscattered, dev, margin=0.0,
                  sun_shading=None, shading="flat") -> AnalyticRender:
    """The light of both views on ``dev`` (torch, float32), from the geometry :func:`render_pair_analytic` made."""
    h, w = r_left.shape
    tensor = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)  # noqa: E731
    report("both views: direct light")
    # Both views at once: V x H x W x 3 (float32, on the device).
    ranges = torch.stack([tensor(r_left), tensor(r_right)])
    cals = (calib, right_calib)
    origins = (np.zeros(3), np.array([calib.baseline, 0.0, 0.0]))
    sig = (torch.stack([tensor(left_linear), tensor(tex_right)]) * tensor(optics.sun_at_depth) if "sun" in lights
           else torch.zeros((2, h, w, 3), device=dev))
    if sun_shading is not None:  # each surface's share of the light at depth by its orientation
        sig *= torch.stack([tensor(sun_shading[0]), tensor(sun_shading[1])])
    if "spot" in lights:
        for k, (albedo, range_m) in enumerate(((left_linear, r_left), (tex_right, r_right))):
            sig[k] += tensor(spot_radiance(np.asarray(albedo, dtype=np.float64), range_m,
                                           ray_directions(h, w, cals[k]), origins[k], calib.baseline, optics, spot_power))
    # The unscattered light, exp(-c r) per band times the spectral integral's factor at each range.
    direct_img = (torch.exp(-tensor(optics.c) * ranges[..., None])
                  * tensor(optics.spectral_factor("direct", np.stack([r_left, r_right]))) * sig)
    unscattered = direct_img.cpu().numpy().copy() if keep_unscattered else None
    if direct == "forward":
        # One spread for both views: it depends on the focal lengths, not on cx.
        scattered_light(sig, ranges, calib, light, out=direct_img, margin=margin)
    del sig
    outs, directs, veils = [], [], []
    for k, (name, range_m) in enumerate(zip(("left", "right"), (r_left, r_right))):
        report(f"{name} view: veil")
        dirs = ray_directions(h, w, cals[k])
        spots = (tensor(spot_veil(dirs, range_m, origins[k], calib.baseline, spot_power, np.asarray(optics.c),
                                  np.asarray(optics.b), optics.g)) if "spot" in lights else None)
        dirs = tensor(dirs)  # the float64 rays are not kept through the veil
        veil_img = (light.veil_tensor(dirs, ranges[k], tensor(blocker_range(range_m)), margin=margin)
                    if "sun" in lights
                    else torch.zeros((h, w, 3), device=dev))
        del dirs
        if spots is not None:
            veil_img += spots
            del spots
        if keep_parts:
            directs.append(direct_img[k].cpu().numpy())
        if keep_parts:
            veils.append(veil_img.cpu().numpy().copy())
        veil_img += direct_img[k]  # the view's image, in the veil's memory
        outs.append(veil_img.cpu().numpy())
        del veil_img
    settings = {"direct": direct, "margin": float(margin) if direct == "forward" else None,
                "spectral": "band factors by range" if optics.spectral is not None else "one wavelength per band",
                "shading": shading if "sun" in lights else None,
                "forward_spread": ("per range layer; a nearer surface takes only the light scattered in front of it"
                                   if direct == "forward" else None),
                "light": light.to_record() if light is not None else None,
                "spot_backscatter": "single scattering (quadrature)" if "spot" in lights else None}
    return AnalyticRender(outs[0], outs[1], r_left, r_right, right_valid,
                          np.stack(directs) if keep_parts else None, np.stack(veils) if keep_parts else None,
                          settings, unscattered)
