"""The forward spread: the light of the surfaces around a ray that the water scatters into it, as a
point-spread function per range from a backward photon walk (cached at unit attenuation)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from .common import _seed_of
from .phase import MAX_STEPS, _kept, _rotate, _roulette, sample_hg_cos



SPREAD_PHOTONS = 1 << 14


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
