"""The light under water at the camera, and the veil it makes: one model for both renderers.

Setting. A plane-parallel, horizontally infinite, homogeneous ocean: the sea
surface lies ``depth_m`` above the camera, the water goes on below, and the
sun's beam enters through the surface travelling along ``sun_direction``
(in-water zenith ``sun_zenith_deg``, from behind the cameras). The camera
frame is the project's (x right, y down, z forward); depth below the surface
is ``depth_m + y``. Each band has the RGB IOPs of :class:`WaterOptics`
(``c``, ``albedo = b / c``) and a Henyey-Greenstein phase function of
asymmetry ``g``. This is the scene the volumetric Mitsuba render draws (its
water surface is at the true depth), so the two can be compared directly.

What is computed, once per condition (:func:`light_for`, cached):

- **The open-water field** around the camera depth (:func:`open_water_field`):
  a seeded forward photon walk from the surface (HG scattering, survival
  weights, Russian roulette) gives the downwelling irradiance ``E_d`` at the
  camera (beam plus the diffuse light the water makes of it), and the
  diffuse radiance per direction bin from a track-length estimator, whence
  the source of scattering orders >= 2, ``J_ms``, per depth (each zenith row's own depth profile).
- **Single scattering, exactly.** The unscattered beam at depth ``d`` has
  irradiance ``E_perp exp(-c d / mu_s)`` on a plane normal to it; scattered
  once into a view ray it gives the source ``b p(cos) E_perp exp(-c d / mu_s)``,
  whose integral along the ray is closed-form.
- **Multiple scattering, tabulated** (:meth:`InWaterLight.veil_table`, per
  block of view directions; :func:`multiple_scattering_veil`): the path
  radiance of orders >= 2 along a view ray that ends, at each tabulated
  range, on a black rectangle normal to the optical axis and as wide as the
  view (a surface lifted from the picture), and in open water. A backward
  walk from the camera takes the open-water source at each collision, takes
  off the open-water light of directions that come from the rectangle and
  traces those on. Paths leave through the sea surface into a dark sky.
- **The veil of a view ray** of direction ``v`` and range ``r``: single plus
  multiple scattering, interpolated in direction and range. Its limit at
  ``r -> inf`` is B_inf per view direction, the path radiance at infinity
  ``(1/c) int beta(psi) L(psi) dOmega`` (Mobley, *Light and Water*;
  Jaffe 1990), up to the depth variation along the ray.
- **The direct signal** of a surface at range ``r``: Beer-Lambert
  ``exp(-c r)`` ("beam"), plus ("forward", the default) the light of the
  surfaces around the ray that the water scatters into it: a backward
  photon walk from the camera scores its survival weight, per angle off the
  ray, where it first reaches a plane at each range (:func:`forward_spread`),
  a point-spread function the renderers apply to the image. With g = 0.9
  a surface filling the view keeps a share between ``exp(-a r)`` and
  ``exp(-c r)``, nearer the former, as volumetric renders show. The walk
  also records where each photon was first scattered: light from a farther
  surface reaches a pixel whose own surface is nearer only if it was
  scattered in front of that surface (``InWaterLight.spread_before``).

Scale. The MC runs with unit horizontal irradiance just below the surface.
The absolute scale is set by the measured optics: the downwelling
irradiance at the camera is ``pi * sun_at_depth`` (``sun_at_depth`` from the
Jerlov Kd spectrum, :mod:`aquastereo.media.resolve`), the irradiance under
which a white Lambertian target has radiance ``sun_at_depth``, i.e. exactly
the light the surface radiance ``J = clean * sun_at_depth`` assumes. So the
sun's irradiance just below the surface is
``F = pi * sun_at_depth / (E_d(depth) / E_d(0))`` with the ratio from the
same RTE, and the beam's is ``F / mu_s``. Both renderers use these numbers.

Not modelled: the scene's shadowing of the water column (small: the sun is
behind the cameras), light reflected by the sea floor, skylight (the sun's
beam is the only source; its diffuse field is built by the water itself),
the surface's Fresnel loss (folded into ``sun_at_depth``'s normalisation).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import torch

from aquastereo.errors import InputError
from aquastereo.media.condition import WaterCondition
from aquastereo.media.optics import WaterOptics

#: Photons per band of the open-water walk, and of the (cached, unit-attenuation) forward-spread walk.
PHOTONS = 1 << 16
SPREAD_PHOTONS = 1 << 14
#: Backward paths per tabulated view direction and band of the multiple-scattering veil.
VEIL_PATHS = 1 << 10
#: View-direction grid of a veil table: points per axis over the block of
#: directions asked for (in tan(x/z) and tan(y/z), camera frame).
VEIL_GRID = (5, 5)
#: Ranges (m) of a veil table; the table also holds open water (inf).
VEIL_RANGES_M = np.array([0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 64.0])
#: Russian roulette: below this share of the starting weight a photon survives with p = 0.1.
ROULETTE_WEIGHT, ROULETTE_SURVIVAL = 1e-3, 0.1
MAX_STEPS = 4000
#: Base seed of the walks. Every condition draws the same streams (common random numbers), so results are
#: reproducible and neighbouring conditions differ by their optics, not by their draws.
LIGHT_SEED = 0x11647
DIRECT_MODELS = ("forward", "beam")


def sun_direction(sun_zenith_deg: float) -> np.ndarray:
    """Travel direction of the in-water sun beam in the camera frame: down (+y), tilted forward (+z)."""
    t = math.radians(sun_zenith_deg)
    return np.array([0.0, math.cos(t), math.sin(t)])


def hg_phase(cos_theta: np.ndarray, g: float) -> np.ndarray:
    """Henyey-Greenstein phase function, 1/sr; ``cos_theta`` between travel directions before and after."""
    return (1.0 - g * g) / (4.0 * math.pi * (1.0 + g * g - 2.0 * g * cos_theta) ** 1.5)


def sample_hg_cos(g: float, xi: np.ndarray) -> np.ndarray:
    """Inverse-CDF sample of the HG scattering cosine from uniforms ``xi``."""
    if abs(g) < 1e-4:
        return 1.0 - 2.0 * xi
    s = (1.0 - g * g) / (1.0 - g + 2.0 * g * xi)
    return np.clip((1.0 + g * g - s * s) / (2.0 * g), -1.0, 1.0)


def _rotate(d: np.ndarray, cos_t: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Directions at angle acos(cos_t) from the unit vectors ``d`` (N x 3), azimuth ``phi`` about them."""
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    # An orthonormal basis (t1, t2) perpendicular to each d (Frisvad / Duff et al. 2017), by component.
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    sign = np.where(dz >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + dz)
    b = dx * dy * a
    u, v = sin_t * np.cos(phi), sin_t * np.sin(phi)
    out = np.empty_like(d)
    out[:, 0] = cos_t * dx + u * (1.0 + sign * dx * dx * a) + v * b          # t1 = (1 + s x^2 a, s b, -s x)
    out[:, 1] = cos_t * dy + u * (sign * b) + v * (sign + dy * dy * a)       # t2 = (b, s + y^2 a, -y)
    out[:, 2] = cos_t * dz - u * (sign * dx) - v * dy
    out /= np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]
    return out


def _kept(keep: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rows of each array where ``keep`` is True (the mask's indices found once for all of them)."""
    rows = np.flatnonzero(keep)
    return tuple(np.take(a, rows, axis=0) for a in arrays)


def _roulette(w: np.ndarray, w0: float, rng: np.random.Generator) -> np.ndarray:
    low = w < ROULETTE_WEIGHT * w0
    if low.any():
        keep = rng.random(int(low.sum())) < ROULETTE_SURVIVAL
        w = w.copy()
        w[np.flatnonzero(low)] = np.where(keep, w[low] / ROULETTE_SURVIVAL, 0.0)
    return w


#: Travel-direction grid of the open-water source table: zenith (0 = straight down) and azimuth
#: from the sun's (the field is symmetric about the sun's vertical plane), degrees.
SOURCE_ZENITH_DEG = np.arange(0.0, 180.0 + 1e-9, 7.5)
SOURCE_AZIMUTH_DEG = np.arange(0.0, 180.0 + 1e-9, 15.0)
#: Half-height of the depth window around the camera whose bins give the radiance there (m, clipped).
WINDOW_M = (0.25, 4.0)
#: Depth bins of the field's tally, in optical depth (c x depth), from the surface down to FIELD_TAU_BELOW
#: optical depths below the camera; each zenith row's depth profile is smoothed over FIELD_SMOOTH_BINS bins.
FIELD_TAU_STEP, FIELD_TAU_BELOW, FIELD_SMOOTH_BINS = 0.1, 8.0, 1.0
#: Quadrature nodes of the tabulated radiance of orders >= 2 along each grid direction.
FIELD_QUAD = 24
#: The open-water walk runs batches of ``photons`` while their flights stay within this many per photon
#: of the condition's photon count (at most FIELD_MAX_BATCHES): clear water, whose photons leave after a
#: few flights and whose field is the noisiest, gets more photons for the same time.
FIELD_FLIGHTS_PER_PHOTON, FIELD_MAX_BATCHES = 40, 4


def _travel_grid() -> np.ndarray:
    zen = np.radians(SOURCE_ZENITH_DEG)[:, None]
    azi = np.radians(SOURCE_AZIMUTH_DEG)[None, :]
    return np.stack(np.broadcast_arrays(np.sin(zen) * np.sin(azi), np.cos(zen), np.sin(zen) * np.cos(azi)), axis=-1)


@dataclass(frozen=True, eq=False)
class OpenWaterField:
    """The open-water light field of one band, for unit irradiance at the surface.

    ``source[n, i, j]``: the source function of scattering orders >= 2,
    ``J_ms = b int p L_diffuse dw'`` (radiance per metre), for light leaving
    along travel direction (zenith ``SOURCE_ZENITH_DEG[i]``, azimuth
    ``SOURCE_AZIMUTH_DEG[j]``) at depth ``depths[n]``; ``radiance_ms`` the
    radiance of orders >= 2 it makes there (``int e^{-cs} J_ms ds`` back
    along the direction). Interpolated in depth (held above the first
    depth, falling as ``exp(-k_deep d)`` past the last). The single-scattered
    beam is exact.
    """

    c: float
    b: float
    g: float
    sun: np.ndarray
    depth_m: float
    depths: np.ndarray
    source: np.ndarray
    radiance_ms: np.ndarray
    k_deep: float

    def _lookup(self, table: np.ndarray, travel: np.ndarray, depth: np.ndarray, cell=None) -> np.ndarray:
        """``table`` (depth, zenith, azimuth) for travel directions (N x 3) at depths (N,), trilinear
        (``cell``: the directions' :func:`_source_cell`, when already known)."""
        z0, a0, tz, ta = _source_cell(travel) if cell is None else cell
        depth = np.broadcast_to(np.asarray(depth, dtype=np.float64), z0.shape)
        fd = np.interp(depth, self.depths, np.arange(len(self.depths), dtype=np.float64))
        d0 = np.minimum(np.floor(fd).astype(np.int64), len(self.depths) - 2)
        td = fd - d0
        # The cell's corners as flat indices into the table (one gather each, not a 3-D fancy index).
        n_z, n_a = table.shape[1], table.shape[2]
        flat = np.ascontiguousarray(table).reshape(-1)
        corner = z0 * n_a + a0
        w00, w01, w10, w11 = (1 - tz) * (1 - ta), (1 - tz) * ta, tz * (1 - ta), tz * ta
        val = 0.0
        for dd, wd in ((d0, 1 - td), (d0 + 1, td)):
            k = dd * (n_z * n_a) + corner
            val = val + wd * (w00 * flat[k] + w01 * flat[k + 1] + w10 * flat[k + n_a] + w11 * flat[k + n_a + 1])
        last = self.depths[-1]
        return np.where(depth > last, val * np.exp(-self.k_deep * (depth - last)), val)

    def ms(self, travel: np.ndarray, depth: np.ndarray, cell=None) -> np.ndarray:
        """J_ms for travel directions (N x 3) at depths (N,)."""
        return self._lookup(self.source, travel, depth, cell)

    def ss(self, travel: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """The single-scattered beam's source for travel directions at depths, exact."""
        mu_s = float(self.sun[1])
        return self.b * hg_phase(travel @ self.sun, self.g) * np.exp(-self.c * depth / mu_s) / mu_s

    def radiance(self, travel: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Diffuse (scattered) radiance arriving along travel directions at depths, (N,).

        ``L = int_0^s e^{-c s'} J(d - s' w_y) ds'`` back along the ray, up to
        the sea surface for light travelling down: orders >= 2 from the
        table, the single-scattered beam exactly.
        """
        wy = travel[:, 1]
        with np.errstate(divide="ignore"):
            s_max = np.where(wy > 1e-9, depth / np.maximum(wy, 1e-9), np.inf)
        mu_s = float(self.sun[1])
        ss = self.ss(travel, depth) * _path_integral(self.c - self.c * wy / mu_s, s_max)
        return self._lookup(self.radiance_ms, travel, depth) + ss


def _source_cell(travel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Travel directions' (N x 3) cell of the source grid: its lower zenith and azimuth indices and the
    fractions past them."""
    zen = np.degrees(np.arccos(np.clip(travel[:, 1], -1.0, 1.0)))
    azi = np.degrees(np.arctan2(np.abs(travel[:, 0]), travel[:, 2]))
    fz = np.clip(zen / (SOURCE_ZENITH_DEG[1] - SOURCE_ZENITH_DEG[0]), 0, len(SOURCE_ZENITH_DEG) - 1)
    fa = np.clip(azi / (SOURCE_AZIMUTH_DEG[1] - SOURCE_AZIMUTH_DEG[0]), 0, len(SOURCE_AZIMUTH_DEG) - 1)
    z0 = np.minimum(np.floor(fz).astype(np.int64), len(SOURCE_ZENITH_DEG) - 2)
    a0 = np.minimum(np.floor(fa).astype(np.int64), len(SOURCE_AZIMUTH_DEG) - 2)
    return z0, a0, fz - z0, fa - a0


def _radiance_ms_table(f: OpenWaterField) -> np.ndarray:
    """``int_0^s_max e^{-cs} J_ms(w, d - s w_y) ds`` on the grid directions and ``f.depths``, by the
    midpoint rule in ``u = 1 - e^{-cs}`` (FIELD_QUAD nodes)."""
    grid = _travel_grid().reshape(-1, 3)
    n_d = len(f.depths)
    travel = np.repeat(grid, n_d, axis=0)
    depth = np.tile(f.depths, len(grid))
    wy = travel[:, 1]
    with np.errstate(divide="ignore"):
        s_max = np.where(wy > 1e-9, depth / np.maximum(wy, 1e-9), np.inf)
    u_max = -np.expm1(-f.c * np.where(np.isfinite(s_max), s_max, 1e30))
    acc = np.zeros(len(depth))
    cell = _source_cell(travel)  # the same directions at every node
    for q in range(FIELD_QUAD):
        s = -np.log1p(-u_max * (q + 0.5) / FIELD_QUAD) / f.c
        acc += f.ms(travel, np.maximum(depth - s * wy, 0.0), cell)
    out = (acc * u_max / (FIELD_QUAD * f.c)).reshape(len(grid), n_d).T
    return out.reshape((n_d,) + _travel_grid().shape[:2])


#: Histogram bins of the diffuse radiance (travel zenith, azimuth from the sun's, folded), degrees.
RADIANCE_BIN_DEG = (7.5, 15.0)
RADIANCE_ZENITH_EDGES = np.arange(0.0, 180.0 + 1e-9, RADIANCE_BIN_DEG[0])
RADIANCE_AZIMUTH_EDGES = np.arange(0.0, 180.0 + 1e-9, RADIANCE_BIN_DEG[1])


def _bin_index(travel: np.ndarray) -> np.ndarray:
    zen = np.degrees(np.arccos(np.clip(travel[:, 1], -1.0, 1.0)))
    azi = np.degrees(np.arctan2(np.abs(travel[:, 0]), travel[:, 2]))
    nz, na = len(RADIANCE_ZENITH_EDGES) - 1, len(RADIANCE_AZIMUTH_EDGES) - 1
    # The bins are even: a division, not a search.
    i = np.clip((zen * (1.0 / RADIANCE_BIN_DEG[0])).astype(np.int64), 0, nz - 1)
    j = np.clip((azi * (1.0 / RADIANCE_BIN_DEG[1])).astype(np.int64), 0, na - 1)
    return i * na + j


@lru_cache(maxsize=16)
def _bin_phase(g: float, sub: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """``(P, solid)``: ``P[bin, k] = int_bin p(w' . w_k) dw'`` over each folded radiance bin (both
    azimuth signs) for every source-grid direction ``w_k``, and each folded bin's solid angle."""
    ze, ae = np.radians(RADIANCE_ZENITH_EDGES), np.radians(RADIANCE_AZIMUTH_EDGES)
    nz, na = len(ze) - 1, len(ae) - 1
    f = (np.arange(sub) + 0.5) / sub
    mu = np.cos(ze[:-1])[:, None] + (np.cos(ze[1:]) - np.cos(ze[:-1]))[:, None] * f[None, :]   # (nz, sub)
    phi = ae[:-1][:, None] + np.diff(ae)[:, None] * f[None, :]                                  # (na, sub)
    sin = np.sqrt(np.maximum(0.0, 1.0 - mu**2))
    solid = 2.0 * (np.cos(ze[:-1]) - np.cos(ze[1:]))[:, None] * np.diff(ae)[None, :]            # (nz, na), folded
    grid = _travel_grid().reshape(-1, 3)
    out = np.zeros((nz * na, len(grid)))
    for sign in (1.0, -1.0):
        # Sub-directions of every bin: (nz, sub, na, sub, 3).
        d = np.stack(np.broadcast_arrays(
            sign * sin[:, :, None, None] * np.sin(phi)[None, None, :, :],
            mu[:, :, None, None] + 0 * phi[None, None, :, :],
            sin[:, :, None, None] * np.cos(phi)[None, None, :, :]), axis=-1)
        p = hg_phase(d.reshape(-1, 3) @ grid.T, g).reshape(nz, sub, na, sub, len(grid)).mean(axis=(1, 3))
        out += (p * (solid / 2.0)[:, :, None]).reshape(nz * na, len(grid))
    return out, solid.reshape(-1)


def open_water_field(
    c: float, albedo: float, g: float, sun_dir: np.ndarray, depth_m: float, photons: int, rng: np.random.Generator,
) -> tuple[float, float, OpenWaterField]:
    """``(E_d, diffuse part of E_d, field)`` at ``depth_m``, for unit horizontal irradiance below the surface.

    Forward walk: the beam's first collisions at depth ``mu_s Exp(c)``, then
    HG scattering with survival weights and Russian roulette; photons that
    reach the surface going up leave the water. Every crossing of the camera
    depth going down adds the photon's weight to ``E_d``. The flights of
    photons that have already scattered add ``weight x length`` inside each
    depth bin (FIELD_TAU_STEP optical depths, from the surface to
    FIELD_TAU_BELOW below the camera) to their direction bin: a track-length
    estimator of the diffuse radiance per direction bin
    (``L = sum w l / (dz dOmega)``). Its depth dependence is each zenith
    row's own profile (summed over azimuth, smoothed in depth), not one
    exponential: in clear water the diffuse light still builds up at the
    camera's depth and falls off only far below it, which no single
    ``exp(-k d)`` fitted near the camera follows. The radiance at the camera
    depth is the window's bins each divided by its row's profile there; the
    source of orders >= 2 at depth ``d`` is
    ``J_ms(w, d) = b sum_bins L_bin(d) int_bin p(w' . w) dw'``, the phase
    function integrated over each bin: no single flight can spike it, as a
    pointwise phase function at g = 0.9 would.
    """
    mu_s = float(sun_dir[1])
    beam = math.exp(-c * depth_m / mu_s) if c > 0 else 1.0
    grid = _travel_grid()
    b = c * albedo
    if c <= 0 or albedo <= 0:
        zero = np.zeros((2,) + grid.shape[:2])
        return beam, 0.0, OpenWaterField(c, b, g, sun_dir, depth_m, np.array([0.0, 1.0]), zero, zero, 0.0)
    n_bins = (len(RADIANCE_ZENITH_EDGES) - 1) * (len(RADIANCE_AZIMUTH_EDGES) - 1)
    dz = FIELD_TAU_STEP / c
    n_d = int(math.ceil((c * depth_m + FIELD_TAU_BELOW) / FIELD_TAU_STEP))
    # Track length per (depth bin, direction bin): partial bins directly, the whole bins a flight
    # crosses as a difference array along depth (row n_d: below the table, dropped).
    part = np.zeros((n_d + 1) * n_bins)
    steps = np.zeros((n_d + 2) * n_bins)
    # Each batch draws from its own child stream, so batch k sees the same random numbers in every
    # condition (common random numbers: neighbouring conditions give neighbouring fields).
    streams = rng.spawn(FIELD_MAX_BATCHES)
    walk = (c, albedo, g, sun_dir, depth_m, photons)
    down, flights = _field_walk(part, steps, *walk, streams[0], dz, n_d)
    # Clear water costs few flights per photon but leaves the field noisy: more batches, up to a budget.
    # The count is fractional, its last batch weighted by the fraction, so it changes continuously.
    batches = float(np.clip(FIELD_FLIGHTS_PER_PHOTON * photons / max(flights, 1), 1, FIELD_MAX_BATCHES))
    for k in range(1, int(math.ceil(batches))):
        share = min(batches - k, 1.0)
        p_k, s_k = np.zeros_like(part), np.zeros_like(steps)
        down += share * _field_walk(p_k, s_k, *walk, streams[k], dz, n_d)[0]
        part += share * p_k
        steps += share * s_k
    down /= batches
    part /= batches
    steps /= batches
    tally = (np.cumsum(steps.reshape(n_d + 2, n_bins), axis=0)[: n_d + 1] + part.reshape(n_d + 1, n_bins))[:n_d]
    return beam + down, down, _field_from_tally(tally, c, b, g, sun_dir, depth_m, dz)


def _field_walk(part: np.ndarray, steps: np.ndarray, c: float, albedo: float, g: float, sun_dir: np.ndarray,
                depth_m: float, photons: int, rng: np.random.Generator, dz: float, n_d: int) -> tuple[float, int]:
    """One batch of ``photons`` of :func:`open_water_field`'s walk: adds its track lengths to ``part`` and
    ``steps`` (depth bins of ``dz``, ``n_d`` of them); returns (E_d crossing weight, flights)."""
    n_bins = (len(RADIANCE_ZENITH_EDGES) - 1) * (len(RADIANCE_AZIMUTH_EDGES) - 1)
    d = rng.exponential(1.0 / c, photons) * float(sun_dir[1])
    w = np.full(photons, albedo / photons)
    dirs = _rotate(np.repeat(sun_dir[None, :], photons, axis=0), sample_hg_cos(g, rng.random(photons)),
                   2 * math.pi * rng.random(photons))
    down, flights = 0.0, 0
    for _ in range(MAX_STEPS):
        if len(d) == 0:
            break
        t = rng.exponential(1.0 / c, len(d))
        flights += len(d)
        d_new = d + dirs[:, 1] * t
        down += float(w[(d < depth_m) & (d_new >= depth_m)].sum())
        top, bottom = np.maximum(np.minimum(d, d_new), 0.0), np.maximum(d, d_new)
        direction = _bin_index(dirs)
        i_top = np.minimum((top / dz).astype(np.int64), n_d)
        i_bot = np.minimum((bottom / dz).astype(np.int64), n_d)
        wl = w * t
        one = (i_top == i_bot) | (bottom - top < 1e-9 * np.maximum(t, 1e-30))  # within one bin (or flat)
        m = ~one
        rate = wl[m] / (bottom[m] - top[m])  # weight x length per metre of depth
        it, ib, dm = i_top[m], i_bot[m], direction[m]
        # Partial bins: a one-bin flight whole, else its first and last bins; whole bins: +/- at the ends.
        part += np.bincount(np.concatenate([i_top[one] * n_bins + direction[one], it * n_bins + dm, ib * n_bins + dm]),
                            weights=np.concatenate([wl[one], rate * ((it + 1) * dz - top[m]), rate * (bottom[m] - ib * dz)]),
                            minlength=len(part))
        steps += np.bincount(np.concatenate([(it + 1) * n_bins + dm, ib * n_bins + dm]),
                             weights=np.concatenate([rate * dz, -rate * dz]), minlength=len(steps))
        keep = d_new >= 0.0
        d, w, dirs = _kept(keep, d_new, w, dirs)
        w = w * albedo
        dirs = _rotate(dirs, sample_hg_cos(g, rng.random(len(d))), 2 * math.pi * rng.random(len(d)))
        w = _roulette(w, 1.0 / photons, rng)
        keep = w > 0
        d, w, dirs = _kept(keep, d, w, dirs)
    return down, flights


def _field_from_tally(tally: np.ndarray, c: float, b: float, g: float, sun_dir: np.ndarray, depth_m: float,
                      dz: float) -> OpenWaterField:
    """The :class:`OpenWaterField` of the walk's track lengths per (depth bin, direction bin)."""
    from scipy.ndimage import gaussian_filter1d

    nz, na = len(RADIANCE_ZENITH_EDGES) - 1, len(RADIANCE_AZIMUTH_EDGES) - 1
    n_d, n_bins = tally.shape
    grid = _travel_grid()
    phase, solid = _bin_phase(round(float(g), 6))
    depths = dz * (np.arange(n_d) + 0.5)
    # Each zenith row's depth profile (all azimuths, smoothed), relative to the camera depth.
    rows = gaussian_filter1d(tally.reshape(n_d, nz, na).sum(axis=2), FIELD_SMOOTH_BINS, axis=0, mode="nearest")
    at_camera = np.array([np.interp(depth_m, depths, rows[:, i]) for i in range(nz)])
    profile = np.repeat(np.divide(rows, at_camera, out=np.zeros_like(rows), where=at_camera > 0), na, axis=1)
    # The radiance per direction bin at the camera depth, from the window around it.
    half = float(np.clip(1.0 / c, *WINDOW_M))
    window = np.abs(depths - depth_m) <= max(half, dz)
    radiance = tally / (dz * solid[None, :])
    den = profile[window].sum(axis=0)
    l_camera = np.divide(radiance[window].sum(axis=0), den, out=np.zeros(n_bins), where=den > 0)
    source = (b * (l_camera[None, :] * profile) @ phase).reshape((n_d,) + grid.shape[:2])
    # Past the table: the decay of the deepest quarter (the asymptotic field).
    total, deep = rows.sum(axis=1), slice(3 * n_d // 4, n_d)
    ok = total[deep] > 0
    k_deep = max(float(-np.polyfit(depths[deep][ok], np.log(total[deep][ok]), 1)[0]), 0.0) if ok.sum() >= 3 else 0.0
    field_ = OpenWaterField(c, b, g, sun_dir, depth_m, depths, source, np.zeros_like(source), k_deep)
    return dataclasses.replace(field_, radiance_ms=_radiance_ms_table(field_))


def _hits_rectangle(origin: np.ndarray, direction: np.ndarray, z: np.ndarray, half_x: np.ndarray,
                    y_lo: np.ndarray, y_hi: np.ndarray, max_t: np.ndarray | None = None) -> np.ndarray:
    """Whether rays (N x 3) meet the rectangle ``|x| <= half_x, y_lo <= y <= y_hi`` of the plane ``z`` (within max_t)."""
    uz = direction[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - origin[:, 2]) / uz
    ok = (np.abs(uz) > 1e-12) & (t > 0)
    if max_t is not None:
        ok &= t <= max_t
    t = np.where(ok, t, 0.0)
    x = origin[:, 0] + t * direction[:, 0]
    y = origin[:, 1] + t * direction[:, 1]
    return ok & (np.abs(x) <= half_x) & (y >= y_lo) & (y <= y_hi)


def multiple_scattering_veil(
    view_dirs: np.ndarray, ranges: np.ndarray, paths: int, rng: np.random.Generator, field_: OpenWaterField,
    frustum: tuple[float, float, float],
) -> np.ndarray:
    """Path radiance of scattering orders >= 2 along view rays, for unit horizontal irradiance at the surface.

    The scene a ray meets at range ``r`` is taken to be a black rectangle
    normal to the optical axis at the ray's depth there, as wide as the view
    (``frustum``: ``|tan x| <= frustum[0]``, ``frustum[1] <= tan y <=
    frustum[2]``): what a surface lifted from the picture is. Without it the
    veil is ``int_0^inf e^{-ct} J_ms dt`` with the open-water source. With
    it, the light reaching a point of the ray from the rectangle's side is
    not the open water's: the source there is
    ``J_open - b int_{w' to the rectangle} p (L_open - L) dw'``, and ``L``
    along those directions is the same problem again, one scattering
    further. A backward walk estimates this: free flights ``Exp(c)`` along
    the ray (into the rectangle: the path ends), at each collision the
    open-water source (the exact single scattering included from the second
    collision on; the first is the camera ray's own, added in closed form),
    then a direction drawn from the HG phase function; if it meets the
    rectangle, the open-water radiance along it is taken off and the walk
    goes on along it with weight ``albedo``, else it stops. The sun lies
    behind the cameras, so the rectangle never shadows its beam. Paths draw
    common random numbers across ranges (smooth in range); a flight through
    the sea surface ends the path.

    Returns (K, len(ranges) + 1): the veil in front of the scene at each
    range, and in open water (last column).
    """
    view_dirs = np.asarray(view_dirs, dtype=np.float64)
    n_dirs, n_cols = len(view_dirs), len(ranges) + 1
    c, albedo = field_.c, (field_.b / field_.c if field_.c > 0 else 0.0)
    if c <= 0 or albedo <= 0:
        return np.zeros((n_dirs, n_cols))
    # Widened by a hair, so that the rays along the block's edges meet their rectangle.
    tx, ty_lo, ty_hi = frustum[0] + 1e-9, frustum[1] - 1e-9, frustum[2] + 1e-9
    rr = np.concatenate([np.asarray(ranges, dtype=np.float64), [np.inf]])
    cfg = np.arange(n_dirs * n_cols)
    k_of, j_of = cfg // n_cols, cfg % n_cols
    zs = rr[j_of] * view_dirs[k_of, 2]
    zs = np.where(np.isfinite(zs), zs, 1e30)
    which = np.repeat(cfg, paths)
    pid = (k_of[which] * paths + np.tile(np.arange(paths), len(cfg))).astype(np.int64)
    pos = np.zeros((len(which), 3))
    dirs = view_dirs[k_of[which]].copy()
    w = np.ones(len(which))
    acc = np.zeros(len(cfg))
    n_streams = n_dirs * paths
    step = 0
    while len(w) and step < MAX_STEPS:
        draws = rng.random((4, n_streams))[:, pid]
        z = zs[which]
        t = -np.log1p(-draws[0]) / c
        blocked = _hits_rectangle(pos, dirs, z, tx * z, ty_lo * z, ty_hi * z, max_t=t)
        pos = pos + dirs * t[:, None]
        depth = field_.depth_m + pos[:, 1]
        keep = (depth >= 0.0) & ~blocked  # into the scene, or out through the sea surface: dark
        pos, dirs, w, which, depth, pid = _kept(keep, pos, dirs, w, which, depth, pid)
        draws = draws[:, keep]
        z = zs[which]
        # The source at the collision, for light travelling back along the path; /c for the flight's pdf.
        j = field_.ms(-dirs, depth) + (field_.ss(-dirs, depth) if step > 0 else 0.0)
        acc += np.bincount(which, weights=w * j / c, minlength=len(cfg))
        new_dirs = _rotate(dirs, sample_hg_cos(field_.g, draws[1]), 2 * math.pi * draws[2])
        towards = _hits_rectangle(pos, new_dirs, z, tx * z, ty_lo * z, ty_hi * z)
        w = w * albedo
        lost = field_.radiance(-new_dirs, depth)
        acc -= np.bincount(which, weights=np.where(towards, w * lost, 0.0), minlength=len(cfg))
        dirs = new_dirs
        low = w < ROULETTE_WEIGHT
        w = np.where(low, np.where(draws[3] < ROULETTE_SURVIVAL, w / ROULETTE_SURVIVAL, 0.0), w)
        keep = (w > 0) & towards
        pos, dirs, w, which, pid = _kept(keep, pos, dirs, w, which, pid)
        step += 1
    return np.maximum(acc.reshape(n_dirs, n_cols) / paths, 0.0)


#: Planes (m) at which the forward-scattering spread of a surface's light is tallied: 0, then geometric
#: (the analytic renderer finds a range's two planes from that).
SPREAD_RANGES_M = np.concatenate([[0.0], np.geomspace(0.05, 200.0, 40)])
#: Angular bins (degrees off the pixel's ray) of that spread.
SPREAD_EDGES_DEG = np.concatenate([[0.0], np.geomspace(0.05, 90.0, 48)])


def forward_spread(
    c: float, albedo: float, g: float, photons: int, rng: np.random.Generator,
    ranges: np.ndarray = SPREAD_RANGES_M, edges_deg: np.ndarray = SPREAD_EDGES_DEG, by_first: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """How a surface's light reaches the camera through scattering water, for a plane at each range.

    A backward photon walk from the camera along its ray (+z): where a photon
    first crosses the plane ``z = r`` it scores its survival weight in the
    bin of the angle, seen from the camera, between the ray and the point it
    crossed at. A surface's radiance seen by the camera is then its
    unscattered part, ``exp(-c r)`` times the radiance on the ray, plus the
    radiance around the ray weighted by this spread (a point-spread function
    in angle; with g = 0.9 most of it lies within a few degrees).

    Returns ``(unscattered (R,), spread (R, n_bins))``: the scattered weight per
    angular bin (the unscattered share is not in ``spread``). With ``by_first``
    the spread is split by where the photon was first scattered,
    ``(R, R, n_bins)``: ``[level, i]`` holds the weight whose first collision
    lay between ``ranges[i]`` and ``ranges[i + 1]`` (its sum over ``i`` is the
    plain spread). A surface nearer than ``ranges[i]`` in the pixel's own
    direction stops that light: the ray meets it first.
    """
    ranges = np.asarray(ranges, dtype=np.float64)
    n_bins = len(edges_deg) - 1
    spread = np.zeros((len(ranges), len(ranges), n_bins) if by_first else (len(ranges), n_bins))
    unscattered = np.exp(-c * ranges) if c > 0 else np.ones_like(ranges)
    if c <= 0 or albedo <= 0:
        return unscattered, spread
    pos = np.zeros((photons, 3))
    dirs = np.tile([0.0, 0.0, 1.0], (photons, 1))
    w = np.ones(photons)
    # The first flight is the unscattered beam (scored in closed form): start at the first collision.
    pos[:, 2] = rng.exponential(1.0 / c, photons)
    reached = np.searchsorted(ranges, pos[:, 2], side="right")
    first = reached - 1  # the slab of the first collision: ranges[first] <= z < ranges[first + 1]
    dirs = _rotate(dirs, sample_hg_cos(g, rng.random(photons)), 2 * math.pi * rng.random(photons))
    w = w * albedo
    tan_edges = np.tan(np.radians(np.minimum(edges_deg, 89.999)))
    for _ in range(MAX_STEPS):
        keep = (w > 0) & (reached < len(ranges))
        pos, dirs, w, reached, first = _kept(keep, pos, dirs, w, reached, first)
        if len(w) == 0:
            break
        new_pos = pos + dirs * rng.exponential(1.0 / c, len(w))[:, None]
        new = np.searchsorted(ranges, new_pos[:, 2], side="right")
        count = np.maximum(new - reached, 0)
        if count.any():
            who = np.repeat(np.arange(len(w)), count)
            level = reached[who] + (np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count))
            z0, z1 = pos[who, 2], new_pos[who, 2]
            f = (ranges[level] - z0) / np.where(z1 > z0, z1 - z0, 1.0)
            lateral = np.hypot(*(pos[who, :2] + f[:, None] * (new_pos[who, :2] - pos[who, :2])).T)
            tan_a = lateral / np.maximum(ranges[level], 1e-12)
            bins = np.clip(np.searchsorted(tan_edges, tan_a, side="right") - 1, 0, n_bins - 1)
            np.add.at(spread, (level, first[who], bins) if by_first else (level, bins), w[who])
        reached = np.maximum(reached, new)
        pos = new_pos
        w = w * albedo
        dirs = _rotate(dirs, sample_hg_cos(g, rng.random(len(w))), 2 * math.pi * rng.random(len(w)))
        w = _roulette(w, 1.0, rng)
    return unscattered, spread / photons


#: Optical depths (c r) of the unit-attenuation spread table that every band's spread is read from.
SPREAD_TAU = np.concatenate([[0.0], np.geomspace(1e-3, 200.0, 72)])


@lru_cache(maxsize=64)
def _unit_spread(albedo: float, g: float, photons: int) -> np.ndarray:
    """:func:`forward_spread` for c = 1 on :data:`SPREAD_TAU` by first collision (the same stream for every
    albedo and g),
    (len(tau), len(tau), n_bins).

    Lengths scale with 1/c and angles do not, so the spread of any c at range
    r is this one at optical depth c r: one walk serves every band and
    condition of the same albedo and phase function.
    """
    rng = np.random.default_rng(_seed_of("spread", photons))  # one stream for all albedos: common random numbers
    return forward_spread(1.0, albedo, g, photons, rng, ranges=SPREAD_TAU, by_first=True)[1]


def _tau_weights(tau: np.ndarray) -> np.ndarray:
    """Weights (len(tau), len(SPREAD_TAU)) reading a table on :data:`SPREAD_TAU` at optical depths ``tau``:
    linear in log optical depth, clamped to the table's ends; a row of zeros where ``tau`` is 0."""
    log_t = np.log(SPREAD_TAU[1:])
    out = np.zeros((len(tau), len(SPREAD_TAU)))
    for i, t in enumerate(tau):
        if t <= 0:
            continue
        x = np.clip(np.log(t), log_t[0], log_t[-1])
        k = min(int(np.searchsorted(log_t, x, side="right")) - 1, len(log_t) - 2)
        f = (x - log_t[k]) / (log_t[k + 1] - log_t[k])
        out[i, k + 1], out[i, k + 2] = 1.0 - f, f
    return out


def spread_for(c: float, albedo: float, g: float, photons: int) -> np.ndarray:
    """The forward-scattering spread of one band on :data:`SPREAD_RANGES_M`, by the range in front of it,
    (R, R, n_bins).

    ``[j, k]``: the part of plane ``j``'s spread (:func:`forward_spread`) whose
    first collision lay nearer than plane ``k``, the light of a surface at
    ``j`` that still reaches a pixel whose own surface is at ``k``; for
    ``k >= j`` all of it (``[j, j]`` is plane ``j``'s whole spread). Read from
    :func:`_unit_spread` (albedo to 1e-3) at optical depth ``c r``, linearly
    in log optical depth.
    """
    n_bins, n = len(SPREAD_EDGES_DEG) - 1, len(SPREAD_RANGES_M)
    if c <= 0 or albedo <= 0:
        return np.zeros((n, n, n_bins))
    unit = _unit_spread(round(float(albedo), 3), round(float(g), 6), int(photons))
    w = _tau_weights(c * SPREAD_RANGES_M)
    whole = w @ unit.sum(axis=1)
    # first collision nearer than optical depth SPREAD_TAU[m]: the slabs below m
    nearer = np.cumsum(unit, axis=1) - unit
    before = np.matmul(w, np.tensordot(w, nearer, axes=(1, 0)))  # w[j, l] nearer[l, m, b] w[k, m], summed over l, m
    farther = np.arange(n)[None, :] >= np.arange(n)[:, None]  # k >= j
    before[farther] = np.broadcast_to(whole[:, None], before.shape)[farther]
    return before


@dataclass(frozen=True, eq=False)
class VeilTable:
    """Multiple-scattering veil on a grid of view directions and ranges, image units.

    ``values[i, j, k, band]``: direction ``(tan_x[j], tan_y[i])`` (``tan_x`` is
    ``|x| / z``, the scene being symmetric in x), range ``ranges[k]`` (the last
    entry inf: open water).

    Read with :meth:`lookup` (torch tensors, any dtype and device) or by
    calling it (NumPy, float64): bilinear in direction, linear in range from
    ``V(0) = 0`` up to the last finite range, then linear in ``1/r`` out to
    open water. One trilinear ``grid_sample`` does it, on the table with a
    zero column for ``r = 0`` put in front and the range turned into a
    fractional column.
    """

    tan_x: np.ndarray
    tan_y: np.ndarray
    ranges: np.ndarray
    values: np.ndarray
    _volumes: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        for name in ("tan_x", "tan_y"):
            grid = getattr(self, name)
            if len(grid) > 2 and not np.allclose(np.diff(grid), grid[1] - grid[0], rtol=1e-9, atol=0.0):
                raise ValueError(f"VeilTable.{name} must be evenly spaced")

    def __call__(self, dirs: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """The veil for view directions (..., 3) and ranges (...), NumPy in and out (float64)."""
        dirs_t = torch.as_tensor(np.asarray(dirs, dtype=np.float64))
        with one_cpu_thread():
            return self.lookup(dirs_t, torch.as_tensor(np.asarray(ranges, dtype=np.float64)))[0].numpy()

    def lookup(self, dirs: torch.Tensor, *ranges: torch.Tensor) -> list[torch.Tensor]:
        """The veil along view directions ``dirs`` (..., 3) at each of ``ranges`` (...), each (..., 3).

        Several ranges along the same rays share one lookup. Non-finite or
        negative ranges read open water.
        """
        shape = dirs.shape[:-1]
        d = dirs.reshape(-1, 3)
        volume = self._volume(dirs.dtype, dirs.device)
        n_cols = volume.shape[2]
        gx = _uniform_coordinate(self.tan_x, d[:, 0].abs() / d[:, 2])
        gy = _uniform_coordinate(self.tan_y, d[:, 1] / d[:, 2])
        gz = torch.stack([_normalised(self._column(torch.broadcast_to(r, shape).reshape(-1)), n_cols) for r in ranges])
        grid = torch.stack(torch.broadcast_tensors(gx[None], gy[None], gz), dim=-1)  # (R, P, 3): x, y, z
        out = torch.nn.functional.grid_sample(volume, grid[None, :, :, None, :], mode="bilinear",
                                              padding_mode="border", align_corners=True)  # (1, 3, R, P, 1)
        return [v.T.reshape(*shape, 3) for v in out[0, :, :, :, 0].permute(1, 0, 2)]

    def _column(self, r: torch.Tensor) -> torch.Tensor:
        """Fractional column of ranges in the table with the zero column in front (0: r = 0; last: inf)."""
        finite = self.ranges[:-1]
        n = len(finite)
        r = torch.where(torch.isfinite(r) & (r >= 0), r, torch.inf)
        inside = r <= float(finite[-1])
        near = _grid_index(np.concatenate([[0.0], finite]), torch.where(inside, r, 0.0))
        far = n + 1.0 - float(finite[-1]) / torch.where(inside, float(finite[-1]), r)
        return torch.where(inside, near, far)

    def _volume(self, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """The table as a (1, 3, columns, ny, nx) tensor, the zero column first (cached per dtype and device)."""
        key = (dtype, str(device))
        if key not in self._volumes:
            v = np.concatenate([np.zeros_like(self.values[:, :, :1]), self.values], axis=2)
            self._volumes[key] = torch.as_tensor(v, dtype=dtype, device=device).permute(3, 2, 0, 1)[None].contiguous()
        return self._volumes[key]


def _grid_index(grid: np.ndarray, x: torch.Tensor) -> torch.Tensor:
    """Fractional index of ``x`` in the ascending ``grid``, clamped to its ends."""
    if len(grid) == 1:
        return torch.zeros_like(x)
    g = torch.as_tensor(grid, dtype=x.dtype, device=x.device)
    i = (torch.searchsorted(g, x.contiguous(), right=True) - 1).clamp(0, len(grid) - 2)
    lo, hi = g[i], g[i + 1]
    return i + ((x - lo) / (hi - lo)).clamp(0.0, 1.0)


def _uniform_coordinate(grid: np.ndarray, x: torch.Tensor) -> torch.Tensor:
    """``x`` on the evenly spaced ``grid`` as ``grid_sample``'s coordinate (align_corners), clamped to its ends."""
    if len(grid) == 1:
        return torch.zeros_like(x)
    return ((x - float(grid[0])) * (2.0 / float(grid[-1] - grid[0])) - 1.0).clamp(-1.0, 1.0)


def _normalised(index: torch.Tensor, size: int) -> torch.Tensor:
    """A fractional index on an axis of ``size`` points as ``grid_sample``'s coordinate (align_corners)."""
    return index * (2.0 / (size - 1)) - 1.0 if size > 1 else torch.zeros_like(index)


#: :meth:`InWaterLight.veil` works on images in row bands of about this many pixels.
VEIL_BAND_PIXELS = 1 << 19


@dataclass(frozen=True, eq=False)
class InWaterLight:
    """The light field's summary for one condition, per band (R, G, B), in image radiance units.

    Image units: a white Lambertian target under the surface daylight has
    radiance 1 (so the downwelling irradiance there is pi).
    """

    depth_m: float
    sun_zenith_deg: float
    g: float
    c: np.ndarray                 # (3,) 1/m
    b: np.ndarray                 # (3,) 1/m
    surface_irradiance: np.ndarray  # (3,) F: horizontal irradiance just below the surface
    ed_at_camera: np.ndarray      # (3,) E_d at the camera = pi * sun_at_depth
    ed_ratio: np.ndarray          # (3,) E_d(depth) / E_d(0) from the RTE
    diffuse_share: np.ndarray     # (3,) scattered share of E_d at the camera
    spread_before: np.ndarray     # (R, R, n_bins, 3) [j, k]: of plane j's spread, first scattered nearer than plane k
    fields: tuple                 # per band OpenWaterField (unit surface irradiance)
    photons: int
    paths: int
    seed: int
    _tables: dict = field(default_factory=dict, repr=False)

    @property
    def spread(self) -> np.ndarray:
        """The forward-scattering spread of each plane, whole (len(SPREAD_RANGES_M), n_bins, 3): ``spread_before[j, j]``."""
        j = np.arange(self.spread_before.shape[0])
        return self.spread_before[j, j]

    @property
    def sun_direction(self) -> np.ndarray:
        return sun_direction(self.sun_zenith_deg)

    @property
    def beam_irradiance(self) -> np.ndarray:
        """Irradiance of the sun's beam just below the surface, on a plane normal to it (3,)."""
        return self.surface_irradiance / float(self.sun_direction[1])

    @property
    def albedo(self) -> np.ndarray:
        return np.divide(self.b, self.c, out=np.zeros(3), where=self.c > 0)

    # -- the veil -------------------------------------------------------------------------------

    def veil_table(self, tan_x_max: float, tan_y_min: float, tan_y_max: float) -> VeilTable:
        """The multiple-scattering veil over a block of view directions (cached; seeded by the block)."""
        # The block is also the extent of the scene the table assumes (a surface lifted from the
        # picture ends with it), so it is kept as given, to a thousandth.
        q = 1e-3
        key = (round(max(tan_x_max, 0.0) / q) * q, round(tan_y_min / q) * q, round(tan_y_max / q) * q)
        if key not in self._tables:
            nx = VEIL_GRID[0] if key[0] > 0 else 1
            ny = VEIL_GRID[1] if key[2] > key[1] else 1
            tan_x = np.linspace(0.0, key[0], nx)
            tan_y = np.linspace(key[1], key[2], ny)
            grid = np.stack(np.broadcast_arrays(tan_x[None, :], tan_y[:, None], np.ones((1, 1))), axis=-1)
            grid = grid / np.linalg.norm(grid, axis=-1, keepdims=True)
            values = np.zeros((ny, nx, len(VEIL_RANGES_M) + 1, 3))
            for band in range(3):  # each band its own stream, the same in every condition
                rng = np.random.default_rng([self.seed, band, *(int(round(k / q)) + 100_000 for k in key)])
                ms = multiple_scattering_veil(grid.reshape(-1, 3), VEIL_RANGES_M, self.paths, rng,
                                              self.fields[band], key)
                values[..., band] = ms.reshape(ny, nx, -1) * self.surface_irradiance[band]
            self._tables[key] = VeilTable(tan_x, tan_y, np.concatenate([VEIL_RANGES_M, [np.inf]]), values)
        return self._tables[key]

    def table_for(self, dirs: np.ndarray | torch.Tensor) -> VeilTable:
        """The veil table covering the view directions ``dirs`` (..., 3), all looking forward (z > 0).

        The block of directions is also taken as the extent of the scene
        (a surface lifted from the picture ends with it): ask with a whole
        view's rays, not one.
        """
        if not bool((dirs[..., 2] > 1e-6).all()):
            raise InputError("the veil is tabulated for forward-looking cameras (every ray with z > 0)")
        tx = abs(dirs[..., 0]) / dirs[..., 2]
        ty = dirs[..., 1] / dirs[..., 2]
        return self.veil_table(float(tx.max()), float(ty.min()), float(ty.max()))

    def single_scattering(self, dirs: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """The sun's beam scattered once into each view ray, exactly, (..., 3) (NumPy; see :meth:`veil_tensor`).

        A ray that ends on a surface is taken to end on a plane normal to it
        (as the table's rays do): when the sun lies on that plane's far side
        the plane shadows the beam along the ray.
        """
        with one_cpu_thread():
            return self._single_scattering(*_tensors(dirs, ranges)).numpy()

    def _single_scattering(self, dirs: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        closed = torch.isfinite(r) & (r >= 0)
        r = torch.where(closed, r, torch.inf)
        vy = dirs[..., 1]
        t_surf = torch.where(vy < 0, self.depth_m / (-vy).clamp(min=1e-12), torch.inf)
        c = _like(self.c, dirs)
        mu_s = float(self.sun_direction[1])
        cos = dirs @ _like(-self.sun_direction, dirs)
        j_ss = _like(self.b * self.beam_irradiance * np.exp(-self.c * self.depth_m / mu_s), dirs) * \
            hg_phase(cos, self.g)[..., None]
        path = _path_integral(c * (1.0 + vy[..., None] / mu_s), torch.minimum(r, t_surf)[..., None])
        return torch.where((closed & (cos > 0.0))[..., None], 0.0, j_ss * path)

    def veil_parts(self, dirs: np.ndarray, ranges: np.ndarray, blocker_ranges: np.ndarray | None = None,
                   table: VeilTable | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Single- and multiple-scattering path radiance along view rays, each (..., 3) (NumPy, float64).

        Args:
            dirs: (..., 3) unit view directions, camera frame, looking forward (z > 0).
            ranges: (...) range to the surface the ray meets, m (inf or NaN: open water).
            blocker_ranges: (...) range, along the same ray, of the scene that
                shades the water around the ray's end (>= ``ranges``; default:
                the ray's own surface). A near object before a far wall shades
                less of the water in front of it than a wall at its own range.

        With the table's veil ``V(R)`` in front of a scene at range ``R``, and
        the shading of the source depending only on the distance to it, the
        veil of a ray ending at ``r`` before a scene at ``R >= r`` is
        ``V(R) - exp(-c r) V(R - r)``.

        ``table``: the multiple-scattering table to read (default: :meth:`table_for` these ``dirs``).
        """
        dirs_t, r_t, blocker_t = _tensors(dirs, ranges, blocker_ranges)
        table = table if table is not None else self.table_for(dirs)
        with one_cpu_thread():
            ss, ms = self._veil_parts(dirs_t, r_t, blocker_t, table)
        return ss.numpy(), ms.numpy()

    def _veil_parts(self, dirs: torch.Tensor, r: torch.Tensor, blocker: torch.Tensor | None,
                    table: VeilTable) -> tuple[torch.Tensor, torch.Tensor]:
        ss = self._single_scattering(dirs, r)
        if blocker is None:
            return ss, table.lookup(dirs, r)[0]
        closed = torch.isfinite(r)
        r0 = torch.where(closed, r, 0.0)
        big = torch.maximum(blocker, torch.where(closed, r, torch.inf))
        rest = torch.where(closed, big - r0, torch.inf)
        rest = torch.where(torch.isfinite(rest), rest, torch.inf)
        v_big, v_rest = table.lookup(dirs, big, torch.where(closed, rest, 0.0))
        ms = v_big - torch.where(closed[..., None], torch.exp(-_like(self.c, dirs) * r0[..., None]) * v_rest, 0.0)
        return ss, ms.clamp(min=0.0)

    def veil(self, dirs: np.ndarray, ranges: np.ndarray, blocker_ranges: np.ndarray | None = None) -> np.ndarray:
        """Path radiance (the veil) along view rays, (..., 3), image units (NumPy, float64; see :meth:`veil_parts`)."""
        with one_cpu_thread():
            return self.veil_tensor(*_tensors(dirs, ranges, blocker_ranges)).numpy()

    def veil_tensor(self, dirs: torch.Tensor, ranges: torch.Tensor,
                    blocker_ranges: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`veil` on tensors, in their dtype and on their device.

        An image (H x W x 3 ``dirs``) is evaluated in row bands of about
        :data:`VEIL_BAND_PIXELS` pixels, all reading the whole view's table,
        so that the temporaries scale with the band, not the image.
        """
        table = self.table_for(dirs)
        if dirs.ndim != 3 or dirs.shape[0] * dirs.shape[1] <= VEIL_BAND_PIXELS:
            ss, ms = self._veil_parts(dirs, ranges, blocker_ranges, table)
            return ss + ms
        out = torch.empty(dirs.shape, dtype=dirs.dtype, device=dirs.device)
        rows = max(1, VEIL_BAND_PIXELS // dirs.shape[1])
        for y in range(0, dirs.shape[0], rows):
            band = slice(y, y + rows)
            ss, ms = self._veil_parts(dirs[band], ranges[band], None if blocker_ranges is None else blocker_ranges[band],
                                      table)
            out[band] = ss + ms
        return out

    def b_inf(self, dirs: np.ndarray) -> np.ndarray:
        """The veil at infinite range per view direction (open water), (..., 3)."""
        dirs = np.asarray(dirs, dtype=np.float64)
        return self.veil(dirs, np.full(dirs.shape[:-1], np.inf))

    # -- the direct signal --------------------------------------------------------------------

    def direct_transmission(self, ranges: np.ndarray, model: str = "forward") -> np.ndarray:
        """Share of a surface's radiance reaching the camera over ``ranges`` (...,) -> (..., 3).

        "beam": exp(-c r). "forward": that plus all the forward-scattered
        light of a uniform surface filling the view (the spread summed).
        """
        r = np.asarray(ranges, dtype=np.float64)
        beam = np.exp(-self.c * r[..., None])
        if model == "beam":
            return beam
        if model != "forward":
            raise InputError(f"direct model must be one of {', '.join(DIRECT_MODELS)}, got {model!r}")
        total = self.spread.sum(axis=1)  # (R, 3)
        scattered = np.stack([np.interp(r, SPREAD_RANGES_M, total[:, k]) for k in range(3)], axis=-1)
        return beam + scattered

    def effective_beta_d(self, range_m: float = 1.0) -> np.ndarray:
        """-ln(T_forward(r)) / r per band (1/m)."""
        return -np.log(self.direct_transmission(np.array(range_m))) / range_m

    def to_record(self) -> dict[str, Any]:
        """What a sample records of the light model (JSON-ready)."""
        horizontal = np.array([0.0, 0.0, 1.0])
        lst = lambda a: [float(x) for x in np.asarray(a).reshape(-1)]  # noqa: E731
        return {
            "model": "plane-parallel RTE: exact single scattering + backward Monte Carlo multiple scattering (media.light)",
            "surface_depth_m": float(self.depth_m),
            "sun_zenith_deg": float(self.sun_zenith_deg),
            "surface_irradiance": lst(self.surface_irradiance),
            "ed_at_camera": lst(self.ed_at_camera),
            "ed_ratio_rte": lst(self.ed_ratio),
            "kd_rte": lst(-np.log(self.ed_ratio) / self.depth_m) if self.depth_m > 0 else None,
            "diffuse_share": lst(self.diffuse_share),
            "b_inf_horizontal": lst(self.b_inf(horizontal)),
            "beta_d_forward_1m": lst(self.effective_beta_d(1.0)),
            "photons": int(self.photons),
            "veil_paths": int(self.paths),
            "seed": int(self.seed),
        }


#: The scene that shades the water around a ray's end is taken at the larger of the ray's own range
#: and the range map smoothed with a Gaussian of this share of the image width.
BLOCKER_SIGMA = 0.1


def blocker_range(rng: np.ndarray) -> np.ndarray:
    """Per pixel, the range of the scene that shades the water near the ray's end (H x W, m).

    A near object in front of a far wall shades the water in front of it as
    the wall does, not as a wall at its own range would; the smoothed range
    map (non-finite: open water, kept as such) stands for the wall.
    """
    from scipy.ndimage import gaussian_filter

    r = np.asarray(rng, dtype=np.float64)
    finite = np.isfinite(r)
    if not finite.any():
        return r
    # A smooth field: filtered at reduced resolution, then taken back up (nearest).
    f = max(1, int(r.shape[1] // 96))
    h, w = r.shape
    sub = (slice(None, None, f), slice(None, None, f))
    sigma = BLOCKER_SIGMA * w / f
    num = gaussian_filter(np.where(finite, r, 0.0)[sub], sigma, mode="nearest")
    den = gaussian_filter(finite.astype(float)[sub], sigma, mode="nearest")
    small = np.divide(num, den, out=np.full_like(num, np.inf), where=den > 1e-6)
    smooth = np.repeat(np.repeat(small, f, axis=0), f, axis=1)[:h, :w]
    return np.where(finite, np.maximum(smooth, r), np.inf)


# -- the rig's lights ----------------------------------------------------------------------------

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


def tyler1958_field(depth_m: float = 4.24) -> dict[str, float]:
    """Tyler's (1958) measured field at one depth, for the field check of the veil.

    Returns ``pi_lh_over_ed`` (pi times the horizontal radiance looking away
    from the sun, azimuth 180 degrees, over the downwelling irradiance
    integrated from his table), ``c`` (his beam attenuation, 1/m), ``kd``
    (from his own E_d at this depth and the next), ``sun_altitude_deg``.
    """
    import warnings

    import jerlov

    def ed_and_table(depth):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the suspect cells lie in the sun's direction, not the horizon
            t = jerlov.tyler1958_radiance(depth)
        tilt = np.radians(t.tilt_deg)
        per_tilt = 2 * np.trapezoid(t.radiance, np.radians(t.azimuth_deg), axis=1)  # symmetric about the sun
        up = tilt <= math.pi / 2  # looking up: light travelling down
        return float(np.trapezoid((per_tilt * np.cos(tilt) * np.sin(tilt))[up], tilt[up])), t

    depths = list(jerlov.TYLER1958_DEPTHS)
    ed, t = ed_and_table(depth_m)
    nxt = depths[min(depths.index(depth_m) + 1, len(depths) - 1)]
    ed2, _ = ed_and_table(nxt)
    horizontal = float(t.radiance[list(t.tilt_deg).index(90.0), -1])
    return {"pi_lh_over_ed": math.pi * horizontal / ed, "c": float(t.beam_attenuation),
            "kd": math.log(ed / ed2) / (nxt - depth_m) if nxt != depth_m else float("nan"),
            "sun_altitude_deg": float(t.sun_altitude_deg)}


def _path_integral(k, r):
    """int_0^r exp(-k t) dt, elementwise, stable at k -> 0 and r = inf (k > 0 there); NumPy or torch."""
    if isinstance(k, torch.Tensor) or isinstance(r, torch.Tensor):
        xp = torch
        k, r = torch.broadcast_tensors(*(x if isinstance(x, torch.Tensor) else torch.as_tensor(x) for x in (k, r)))
    else:
        xp = np
        k, r = np.broadcast_arrays(np.asarray(k, dtype=np.float64), np.asarray(r, dtype=np.float64))
    small = xp.abs(k) < 1e-9
    ks = xp.where(small, 1.0, k)
    finite = xp.isfinite(r)
    rf = xp.where(finite, r, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        val = xp.where(finite, -xp.expm1(-ks * rf) / ks, xp.where(ks > 0, 1.0 / ks, xp.inf))
    return xp.where(small, xp.where(finite, rf, xp.inf), val)


@contextmanager
def one_cpu_thread(device: torch.device | str = "cpu"):
    """Run torch's CPU work inside on one thread (restored after): the same bits in every process.

    On this project's machines torch 2.13's ``log`` gave results up to 1500 ulps apart for the part of
    a tensor a second intra-op thread computed, in some processes and not others; on one thread it
    is the same, and accurate to 1.2e-7, every time.
    """
    if torch.device(device).type != "cpu":
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _tensors(*arrays) -> list:
    """NumPy inputs as float64 CPU tensors (None stays None)."""
    return [None if a is None else torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in arrays]


def _like(values: np.ndarray, ref: torch.Tensor) -> torch.Tensor:
    """Constants as a tensor of ``ref``'s dtype and device."""
    return torch.as_tensor(values, dtype=ref.dtype, device=ref.device)


def _seed_of(*key: Any) -> int:
    import zlib

    return (LIGHT_SEED * 1_000_003 + zlib.crc32(_key_text(key).encode())) % 2**63


def _key_text(x: Any) -> str:
    """``repr`` of a seed key as it reads under NumPy's legacy 1.13 printing, in any thread.

    colour-science turns that printing on when imported, but NumPy keeps print
    options per thread (a context variable): a light model built in another
    thread read its NumPy floats' ``repr`` differently, so it was seeded
    differently. The key's text is now made here: NumPy floats as 17
    significant digits (``.0`` added to an integral value), the seeds every
    light model was drawn with.
    """
    if isinstance(x, tuple):
        items = [_key_text(v) for v in x]
        return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"
    if isinstance(x, np.floating):
        text = "%.17g" % float(x)
        return text if any(ch in text for ch in ".ein") else text + ".0"
    if isinstance(x, np.integer):
        return repr(int(x))
    return repr(x)


#: Light models kept per process (3.6-7.7 MB each with their veil tables): with random conditions every
#: sample has its own, so only the recent ones (a sweep's values of one sample) are worth keeping.
LIGHTS_KEPT = 32


@lru_cache(maxsize=LIGHTS_KEPT)
def _light(optics: WaterOptics, depth_m: float, sun_zenith_deg: float, photons: int, paths: int) -> InWaterLight:
    c = np.asarray(optics.c, dtype=np.float64)
    b = np.asarray(optics.b, dtype=np.float64)
    albedo = np.asarray(optics.albedo, dtype=np.float64)
    # Common random numbers: every condition draws the same streams (one per band), so a small change of
    # the water changes the light model by that change, not by a new Monte Carlo draw.
    seed = _seed_of("common", photons, paths)
    sun = sun_direction(sun_zenith_deg)
    ed = np.zeros(3)
    ed_diffuse = np.zeros(3)
    n_r, n_bins = len(SPREAD_RANGES_M), len(SPREAD_EDGES_DEG) - 1
    before = np.zeros((n_r, n_r, n_bins, 3))
    fields = []
    # The bands' spreads (each walk seeded by its own albedo) in a second thread while the open-water
    # fields draw from the condition's stream in this one: NumPy lets go of the GIL in its loops.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="aquastereo-spread") as pool:
        spreads = [pool.submit(spread_for, c[band], albedo[band], optics.g, SPREAD_PHOTONS) for band in range(3)]
        for band in range(3):
            ed[band], ed_diffuse[band], field_ = open_water_field(c[band], albedo[band], optics.g, sun, depth_m,
                                                                  photons, np.random.default_rng([seed, band]))
            fields.append(field_)
        for band in range(3):
            before[..., band] = spreads[band].result()
    ed_cam = math.pi * np.asarray(optics.sun_at_depth, dtype=np.float64)
    scale = np.divide(ed_cam, ed, out=np.zeros(3), where=ed > 0)  # F, the irradiance just below the surface
    return InWaterLight(
        depth_m=float(depth_m), sun_zenith_deg=float(sun_zenith_deg), g=float(optics.g), c=c, b=b,
        surface_irradiance=scale, ed_at_camera=ed_cam, ed_ratio=ed,
        diffuse_share=np.divide(ed_diffuse, ed, out=np.zeros(3), where=ed > 0),
        spread_before=before, photons=photons, paths=paths, seed=seed,
        fields=tuple(fields),
    )


def light_for(optics: WaterOptics, depth_m: float, sun_zenith_deg: float, photons: int = PHOTONS,
              paths: int = VEIL_PATHS) -> InWaterLight:
    """The :class:`InWaterLight` of band optics with the camera ``depth_m`` below the surface (cached, seeded)."""
    if depth_m < 0:
        raise InputError(f"depth_m must be >= 0, got {depth_m}")
    if not 0.0 <= sun_zenith_deg < 90.0:
        raise InputError(f"sun zenith must be in [0, 90) degrees, got {sun_zenith_deg}")
    if not -1.0 < optics.g < 1.0:
        raise InputError(f"g must lie in (-1, 1), got {optics.g}")
    key = (optics, float(depth_m), float(sun_zenith_deg), int(photons), int(paths))
    with _building_lock:  # one build per condition: a caller that finds it under way waits for it
        pending = _building.get(key)
        if pending is None:
            pending = _building[key] = Future()
            owner = True
        else:
            owner = False
    if owner:
        try:
            pending.set_result(_light(*key))
        except BaseException as exc:  # the caller and anyone waiting get the same error
            pending.set_exception(exc)
        finally:
            with _building_lock:
                del _building[key]
    return pending.result()


_building: dict[tuple, Future] = {}
_building_lock = threading.Lock()


def prefetch_light(optics: WaterOptics, depth_m: float, sun_zenith_deg: float) -> threading.Thread:
    """Start building the light model of a condition in a background thread (daemon) and return it.

    :func:`light_for` for the same condition then takes the finished model,
    or waits for the build under way. The model is the same as when built in
    the caller's thread (it depends only on the condition). A build that fails
    is left for the caller's own :func:`light_for` to report.
    """
    def build():
        try:
            light_for(optics, depth_m, sun_zenith_deg)
        except Exception:  # noqa: BLE001 - reported when the sample itself asks for it
            pass

    thread = threading.Thread(target=build, name="aquastereo-light-prefetch", daemon=True)
    thread.start()
    return thread


def in_water_light(cond: WaterCondition, optics: WaterOptics | None = None, photons: int = PHOTONS,
                   paths: int = VEIL_PATHS) -> InWaterLight:
    """The :class:`InWaterLight` of a condition (cached; deterministic in the condition)."""
    if optics is None:
        from aquastereo.media.resolve import resolve_optics

        optics = resolve_optics(cond)
    return light_for(optics, cond.depth_m, cond.sun_zenith_deg, photons, paths)
