"""The forward-scattered light of an extended surface, by scattering order (for any a, b of one g).

A uniform Lambertian surface of radiance L filling the view at range r,
seen along its normal through water of absorption a and scattering b:
the camera receives ``L (exp(-c r) + S(r))``. ``S`` is the light scattered
on the way that still arrives, what a backward walk from the camera scores
where it first crosses the surface's plane.

As in :mod:`aquastereo.media.downwelling`, the walk runs once per g in
optical-depth units without absorption: a path in τ = c r does not depend
on c, and surviving ``k`` scatterings is ``ω^k`` (ω = b / c). One walk
tallies, per order ``k`` and node of an optical-depth grid, the photons
whose first crossing of that node comes after exactly ``k`` scatterings,
so that ``S(r) = Σ_k ω^k P_k(c r)`` for every wavelength of every water of
that g, from the same random numbers. The medium is unbounded (no sea
surface), as the light model's forward spread assumes. Orders past
:data:`MAX_ORDERS` are dropped, and past :data:`TAU_MAX` the light falls as
it does over the tally's last :data:`TAU_FIT` optical depths.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from aquastereo.media.walk import scatter_cosine, tally_nodes

#: Optical-depth grid of the tally: nodes every TAU_STEP from 0 to TAU_MAX.
TAU_STEP, TAU_MAX = 0.05, 30.0

#: Optical depths at the end of the grid whose slope carries the light past it.
TAU_FIT = 5.0

#: Photons of the walk and the scattering orders it follows.
PHOTONS, MAX_ORDERS = 20_000, 400

#: Seed of the walk (one stream for every g: common random numbers).
SEED = 20261226


@lru_cache(maxsize=16)
def first_crossing_tally(g: float, photons: int = PHOTONS) -> np.ndarray:
    """``P[k - 1, j]``: photons (per photon started along the normal) whose first crossing of optical
    depth ``j * TAU_STEP`` comes after exactly ``k`` scatterings, for unit survival;
    shape (MAX_ORDERS, nodes)."""
    rng = np.random.default_rng(SEED)
    n_nodes = int(round(TAU_MAX / TAU_STEP)) + 1
    diff = np.zeros(MAX_ORDERS * (n_nodes + 1))  # per order, +1 at the first new node a photon passes, -1 after
    tau = rng.exponential(1.0, photons)           # the first collisions (the beam before them is exp(-τ))
    front = tau.copy()                            # the deepest optical depth each photon has reached
    mu = np.ones(photons)
    for k in range(MAX_ORDERS):
        if len(tau) == 0:
            break
        mu = scatter_cosine(mu, g, rng)
        new = tau + mu * rng.exponential(1.0, len(tau))
        first = np.floor(front / TAU_STEP).astype(np.int64) + 1            # nodes with front < node <= new
        last = np.minimum(np.floor(new / TAU_STEP).astype(np.int64), n_nodes - 1)
        tally_nodes(diff, k * (n_nodes + 1), first, last, last >= first)
        front = np.maximum(front, new)
        keep = front <= TAU_MAX                                            # past the grid: nothing left to score
        tau, mu, front = new[keep], mu[keep], front[keep]
    return np.cumsum(diff.reshape(MAX_ORDERS, n_nodes + 1), axis=1)[:, :n_nodes] / photons


def scattered_transmission(a, b, g: float, ranges) -> np.ndarray:
    """``S(r)``: the forward-scattered share of an extended surface's light at each range (m), for
    absorption ``a`` and scattering ``b`` (1/m, arrays of one shape (N,), e.g. a spectrum or three bands),
    HG asymmetry ``g``; shape (R, N). The unscattered share ``exp(-c r)`` is not included."""
    a, b = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (a, b))
    r = np.atleast_1d(np.asarray(ranges, dtype=np.float64))
    c = a + b
    omega = np.divide(b, c, out=np.zeros_like(c), where=c > 0)
    tally = first_crossing_tally(round(float(g), 6))                            # (K, nodes)
    powers = omega[None, :] ** np.arange(1, tally.shape[0] + 1)[:, None]       # (K, N)
    full = c[None, :] * r[:, None]                                             # (R, N) optical depths
    tau = np.clip(full, 0.0, TAU_MAX) / TAU_STEP                                # in nodes, on the grid
    j = np.minimum(np.floor(tau).astype(np.int64), tally.shape[1] - 2)
    t = tau - j
    back = int(round(TAU_FIT / TAU_STEP))
    out = np.empty(tau.shape)
    for n in range(len(c)):  # per wavelength: the orders summed with its ω, read at its optical depths
        curve = powers[:, n] @ tally
        out[:, n] = (1.0 - t[:, n]) * curve[j[:, n]] + t[:, n] * curve[j[:, n] + 1]
        if curve[-1] > 0 and curve[-1 - back] > 0:  # past the grid: the last TAU_FIT's slope, never rising
            slope = min(0.0, math.log(curve[-1] / curve[-1 - back]) / TAU_FIT)
            out[:, n] *= np.exp(slope * np.maximum(full[:, n] - TAU_MAX, 0.0))
    return out
