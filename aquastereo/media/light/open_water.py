"""The open-water field around the camera depth: a forward photon walk from the sea surface gives E_d and
the diffuse radiance per direction bin, whence the source of scattering orders >= 2."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from .common import _path_integral
from .phase import MAX_STEPS, _kept, _rotate, _roulette, hg_phase, sample_hg_cos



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
