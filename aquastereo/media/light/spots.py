"""The rig's spot lights: where they sit, their beam, the irradiance they give a point and the veil they make."""

from __future__ import annotations

import math

import numpy as np
from .phase import hg_phase



#: The two spot lights sit this far beside the outer side of each camera (m), look along +z, and
#: have intensity pi * spot_power (W/sr in image units: a white Lambertian surface 1 m in front of
#: one, facing it, has radiance spot_power in clear water), full out to SPOT_BEAM_DEG off their
#: axis and falling linearly in angle to nothing at SPOT_CUTOFF_DEG (Mitsuba's ``spot``).
SPOT_OFFSET_M = 0.25


SPOT_CUTOFF_DEG = 45.0


SPOT_BEAM_DEG = 35.0


#: Points per view ray, and pixel stride of the direction grid, of the spot lights' veil quadrature.
SPOT_STEPS, SPOT_STRIDE = 48, 8


def spot_positions(baseline: float) -> np.ndarray:
    """The spot lights' positions in the left camera frame, (2, 3), metres."""
    return np.array([[-SPOT_OFFSET_M, 0.0, 0.0], [baseline + SPOT_OFFSET_M, 0.0, 0.0]])


def spot_falloff(cos_axis: np.ndarray) -> np.ndarray:
    """Share of a spot's intensity at angle acos(cos_axis) off its axis (1 inside the beam, 0 past the cutoff)."""
    angle = np.degrees(np.arccos(np.clip(cos_axis, -1.0, 1.0)))
    return np.clip((SPOT_CUTOFF_DEG - angle) / (SPOT_CUTOFF_DEG - SPOT_BEAM_DEG), 0.0, 1.0)


def spot_irradiance(points: np.ndarray, baseline: float, spot_power: float, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Irradiance from each spot on a plane normal to its light at ``points`` (..., 3), and the light's
    travel directions: ``((2, ..., 3) per band, (2, ..., 3) unit vectors)``; attenuated by ``exp(-c d)``."""
    src = spot_positions(baseline).reshape((2,) + (1,) * (points.ndim - 1) + (3,))
    vec = points[None] - src
    dist = np.maximum(np.linalg.norm(vec, axis=-1), 1e-3)
    unit = vec / dist[..., None]
    e = math.pi * spot_power * spot_falloff(unit[..., 2]) / dist**2
    return e[..., None] * np.exp(-np.asarray(c) * dist[..., None]), unit


def spot_veil(dirs: np.ndarray, ranges: np.ndarray, origin: np.ndarray, baseline: float, spot_power: float,
              c: np.ndarray, b: np.ndarray, g: float) -> np.ndarray:
    """The rig's lights scattered once into view rays from ``origin``, (H, W, 3).

    ``int_0^r e^{-ct} b p(u . -v) E_spot(x(t)) dt`` by quadrature on a
    geometric grid of points along rays of every ``SPOT_STRIDE``-th pixel,
    accumulated so that each pixel reads its own range, then interpolated
    over the image (the integrand varies slowly across pixels). Multiple
    scattering of the spots' light is left out (a lower bound).

    Args:
        dirs: H x W x 3 unit view directions; ranges: H x W (inf: open water).
    """
    h, w = ranges.shape
    ys = np.unique(np.concatenate([np.arange(0, h, SPOT_STRIDE), [h - 1]]))
    xs = np.unique(np.concatenate([np.arange(0, w, SPOT_STRIDE), [w - 1]]))
    coarse = dirs[np.ix_(ys, xs)]                                          # (hy, wx, 3)
    c_min = float(max(np.min(c), 1e-3))
    t_max = float(min(np.nanmax(np.where(np.isfinite(ranges), ranges, 0.0)) + 1.0, 30.0 / c_min, 1e3))
    t = np.concatenate([[0.0], np.geomspace(1e-2, t_max, SPOT_STEPS)])
    pts = origin + coarse[:, :, None, :] * t[None, None, :, None]        # (hy, wx, T, 3)
    e, unit = spot_irradiance(pts, baseline, spot_power, c)               # (2, hy, wx, T, 3), (2, ..., 3)
    cos = np.einsum("shwtk,hwk->shwt", unit, -coarse)
    integrand = (b * e * hg_phase(cos, g)[..., None]).sum(axis=0) * np.exp(-np.asarray(c) * t[:, None])
    cum = np.concatenate([np.zeros(integrand.shape[:2] + (1, 3)),
                          np.cumsum(0.5 * (integrand[:, :, 1:] + integrand[:, :, :-1]) * np.diff(t)[:, None], axis=2)],
                         axis=2)                                         # (hy, wx, T, 3)
    # Each pixel: bilinear between the four coarse rays around it, each read at the pixel's range.
    r = np.clip(np.where(np.isfinite(ranges), ranges, t_max), 0.0, t_max)
    k = np.clip(np.searchsorted(t, r, side="right") - 1, 0, len(t) - 2)
    frac = ((r - t[k]) / (t[k + 1] - t[k]))[..., None]
    fy = np.interp(np.arange(h), ys, np.arange(len(ys)))
    fx = np.interp(np.arange(w), xs, np.arange(len(xs)))
    y0 = np.minimum(np.floor(fy).astype(int), max(len(ys) - 2, 0))
    x0 = np.minimum(np.floor(fx).astype(int), max(len(xs) - 2, 0))
    y1, x1 = np.minimum(y0 + 1, len(ys) - 1), np.minimum(x0 + 1, len(xs) - 1)
    ty, tx = (fy - y0)[:, None, None], (fx - x0)[None, :, None]
    out = np.zeros((h, w, 3))
    for yy, xx, wt in ((y0, x0, (1 - ty) * (1 - tx)), (y0, x1, (1 - ty) * tx), (y1, x0, ty * (1 - tx)), (y1, x1, ty * tx)):
        grid = cum[yy[:, None], xx[None, :]]                            # (h, w, T, 3)
        lo = np.take_along_axis(grid, k[..., None, None].repeat(3, axis=-1), axis=2)[:, :, 0]
        hi = np.take_along_axis(grid, (k + 1)[..., None, None].repeat(3, axis=-1), axis=2)[:, :, 0]
        out += wt * (lo + frac * (hi - lo))
    return out
