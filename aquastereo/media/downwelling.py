"""Downwelling irradiance at depth from the water's own a, b and g (the radiative transfer equation).

``E_d(λ, z) / E_d(λ, 0-)`` for the refracted sun beam alone (in-water zenith
``θ_w``, plane-parallel water, no light from below): the beam's own share,
``exp(-c z / μ_w)``, exactly, and the scattered light's by a photon walk.

The walk runs once per (g, θ_w) in optical-depth units, without absorption:
a photon's path in τ = c·depth does not depend on c, and the survival of
``k`` scatterings is ``ω^k`` (ω = b / c). So one walk tallies, per
scattering order ``k`` and per node of an optical-depth grid, the photons
that cross the node going down, and every wavelength of every water of that
g and sun takes its E_d from the same tally:
``E_d(τ) = exp(-τ / μ_w) + Σ_k ω^k T_k(τ)``. The same random numbers serve
every condition (common random numbers), so neighbouring waters give
neighbouring light, and a pure absorber (ω = 0) gives the beam exactly.

Below the tally's deepest node (:data:`TAU_MAX`) the light falls as the
tally's last :data:`TAU_FIT` optical depths do. Orders past
:data:`MAX_ORDERS` are dropped, which matters only where ω is within a few
% of 1.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from aquastereo.media.walk import scatter_cosine, tally_nodes

#: Optical-depth grid of the tally: nodes every TAU_STEP from 0 to TAU_MAX.
TAU_STEP, TAU_MAX = 0.05, 40.0


#: Optical depths at the bottom of the grid whose slope carries the light below it; photons are
#: followed WALK_BELOW optical depths past the grid, so that light coming back up reaches its last nodes.
TAU_FIT, WALK_BELOW = 8.0, 10.0


#: Photons of the walk and the scattering orders it follows.
PHOTONS, MAX_ORDERS = 40_000, 600


#: Seed of the walk (one stream for every g and sun: common random numbers).
SEED = 20261225


@lru_cache(maxsize=64)
def order_tally(g: float, mu_w: float, photons: int = PHOTONS) -> np.ndarray:
    """``T[k - 1, j]``: photons (per photon started) that cross optical depth ``j * TAU_STEP`` going down
    after exactly ``k`` scatterings, for unit survival; shape (MAX_ORDERS, nodes)."""
    rng = np.random.default_rng(SEED)
    n_nodes = int(round(TAU_MAX / TAU_STEP)) + 1
    # A difference array along depth per order: +1 at the first node a flight crosses, -1 past its last.
    diff = np.zeros(MAX_ORDERS * (n_nodes + 1))
    tau = rng.exponential(1.0, photons) * mu_w       # the first collisions
    mu = np.full(photons, mu_w)
    for k in range(MAX_ORDERS):
        if len(tau) == 0:
            break
        mu = scatter_cosine(mu, g, rng)
        new = tau + mu * rng.exponential(1.0, len(tau))
        first = np.floor(tau / TAU_STEP).astype(np.int64) + 1              # nodes with tau < node <= new
        last = np.minimum(np.floor(new / TAU_STEP).astype(np.int64), n_nodes - 1)
        tally_nodes(diff, k * (n_nodes + 1), first, last, (new > tau) & (last >= first))
        keep = (new >= 0.0) & (new <= TAU_MAX + WALK_BELOW)   # out through the surface, or far below the grid
        tau, mu = new[keep], mu[keep]
    return np.cumsum(diff.reshape(MAX_ORDERS, n_nodes + 1), axis=1)[:, :n_nodes] / photons


def ed_ratio(a, b, g: float, sun_zenith_deg: float, depth_m) -> np.ndarray:
    """``E_d(depth) / E_d(0-)`` for absorption ``a`` and scattering ``b`` (1/m, arrays of one shape, e.g.
    a spectrum), HG asymmetry ``g`` and the in-water sun zenith; ``depth_m`` a scalar (m)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c = a + b
    mu_w = math.cos(math.radians(sun_zenith_deg))
    tau = c * float(depth_m)
    beam = np.exp(-tau / mu_w)
    omega = np.divide(b, c, out=np.zeros_like(c), where=c > 0)
    if not np.any(omega > 0) or float(depth_m) <= 0:
        return beam
    tally = order_tally(round(float(g), 6), round(mu_w, 9))
    survive = omega.reshape(-1, 1) ** np.arange(1, MAX_ORDERS + 1, dtype=np.float64)[None, :]   # (n, K)
    t = tau.reshape(-1)
    f = np.minimum(t, TAU_MAX) / TAU_STEP
    i0 = np.minimum(np.floor(f).astype(np.int64), tally.shape[1] - 2)
    w = f - i0

    def at(nodes):  # each water's diffuse E_d at its own nodes (n,)
        return np.einsum("nk,kn->n", survive, tally[:, nodes])

    diffuse = (1 - w) * at(i0) + w * at(i0 + 1)
    deep = t > TAU_MAX
    if deep.any():
        j0 = int(round((TAU_MAX - TAU_FIT) / TAU_STEP))
        top = at(np.full(len(t), j0))[deep]
        bottom = at(np.full(len(t), tally.shape[1] - 1))[deep]
        slope = (np.log(np.maximum(bottom, 1e-300)) - np.log(np.maximum(top, 1e-300))) / TAU_FIT
        diffuse[deep] = bottom * np.exp(np.minimum(slope, 0.0) * (t[deep] - TAU_MAX))
    return beam + diffuse.reshape(beam.shape)
