"""The Henyey-Greenstein phase function and the pieces of every photon walk: directions, survival, roulette."""

from __future__ import annotations

import math

import numpy as np

from ..phase import hg_phase, sample_hg_cos  # noqa: F401  (the walks' phase function, torch-free)


#: Russian roulette: below this share of the starting weight a photon survives with p = 0.1.
ROULETTE_WEIGHT, ROULETTE_SURVIVAL = 1e-3, 0.1


MAX_STEPS = 4000


def sun_direction(sun_zenith_deg: float) -> np.ndarray:
    """Travel direction of the in-water sun beam in the camera frame: down (+y), tilted forward (+z)."""
    t = math.radians(sun_zenith_deg)
    return np.array([0.0, math.cos(t), math.sin(t)])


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
