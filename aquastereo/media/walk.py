"""What the plane-parallel walks in optical depth share (:mod:`.downwelling`, :mod:`.forward`): one HG
scattering of a direction given by its cosine with the vertical axis, and the tally of the grid nodes a
flight passes, per scattering order, as a difference array (NumPy only)."""

from __future__ import annotations

import math

import numpy as np

from aquastereo.media.phase import sample_hg_cos


def scatter_cosine(mu: np.ndarray, g: float, rng: np.random.Generator) -> np.ndarray:
    """The direction cosines with the axis after one HG scattering of directions with cosines ``mu``
    (the scattering cosine drawn first, then the azimuth, from ``rng``)."""
    cos_t = sample_hg_cos(g, rng.random(len(mu)))
    phi = 2.0 * math.pi * rng.random(len(mu))
    return np.clip(mu * cos_t + np.sqrt(np.maximum(0.0, (1 - mu * mu) * (1 - cos_t * cos_t))) * np.cos(phi), -1, 1)


def tally_nodes(diff: np.ndarray, row: int, first: np.ndarray, last: np.ndarray, crossing: np.ndarray) -> None:
    """Add one to the nodes ``first..last`` (inclusive) of the flights where ``crossing``, in the
    difference array ``diff`` (an order's nodes start at ``row``; a cumulative sum recovers the counts)."""
    n = int(crossing.sum())
    diff += np.bincount(np.concatenate([row + first[crossing], row + last[crossing] + 1]),
                        weights=np.repeat([1.0, -1.0], n), minlength=len(diff))
