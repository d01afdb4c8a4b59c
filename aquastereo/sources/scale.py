"""The scene's metric scale, set against the water.

A pair's images and disparity say nothing about its size: the same scene
built ``s`` times larger and seen by a rig with an ``s`` times wider
baseline gives the same images and the same disparity, at ``s`` times the
range (``z = fx * s * b / (d + doffs)``). So a source pair can be put at any
range by scaling its baseline alone; its images and disparity are kept
exactly (the pair is a miniature or a giant of itself).

Where the scene sits matters under water: once the direct signal has fallen
by many attenuation lengths the pixel is flat veil (see
:mod:`aquastereo.render.observability`). A :class:`ScenePolicy` says how each
sample's range is chosen:

- ``visibility``: the scene's median range ``r`` is put at a number of
  attenuation lengths ``c * r`` drawn log-uniformly from an interval, with
  ``c`` the water's clearest band (the band that carries the scene farthest);
- ``range``: the median range is drawn log-uniformly from an interval in metres;
- ``native``: the source's own calibration is kept.

The draw is a uniform ``u`` from ``(seed, base index)``: a sweep's values
share it (common random numbers), and with ``hold="range"`` (the default)
they share the range too, set by the base condition's water; with
``hold="visibility"`` each water value gets the range that puts the scene at
the same attenuation lengths, so an ablation compares water at equal
information.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..errors import InputError
from ..sample import Calibration, StereoSample

#: e^{-c r} < 1/255 beyond ln 255 attenuation lengths: the direct signal is below one 8-bit code of full
#: scale at any exposure, veil or none. No visibility target may ask for more.
MAX_ATTENUATION_LENGTHS = math.log(255.0)
#: The default visibility interval for sources that make their own geometry (c * median range).
DEFAULT_VISIBILITY = (0.2, 2.0)
POLICIES = ("visibility", "range", "native")
HOLDS = ("range", "visibility")


def placement_draws(seed: int, index: int) -> tuple[float, float]:
    """Pair ``index``'s two uniform draws in [0, 1): its baseline's (procedural sources) and its range's.

    They are the ``index``-th point of a scrambled 2-D Halton sequence of ``seed``: a low-discrepancy
    design, so that over any prefix of a set the two are spread evenly and show no chance correlation
    (independent draws of 32 pairs do, by about 1/sqrt(32)); a pair's draws do not depend on the set's size.
    """
    u = _halton_points(seed, 1 << max(6, int(index).bit_length()))[index]
    return float(u[0]), float(u[1])


@lru_cache(maxsize=8)
def _halton_points(seed: int, count: int) -> np.ndarray:
    """The first ``count`` points of ``seed``'s sequence (a prefix does not depend on ``count``), made once."""
    from scipy.stats import qmc

    return qmc.Halton(d=2, scramble=True, seed=np.random.default_rng([seed, 0x5CA1E])).random(count)


def parse_interval(text: str, flag: str) -> tuple[float, float]:
    """``"A:B"`` (or one number ``"A"``) as a positive, non-decreasing interval."""
    parts = str(text).split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{flag} must be A:B (two numbers), got {text!r}") from None
    if len(values) == 1:
        values = values * 2
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise InputError(f"{flag} must be A:B (two finite numbers), got {text!r}")
    lo, hi = values
    if lo <= 0 or hi <= 0:
        raise InputError(f"{flag} must be positive, got {text!r}")
    if lo > hi:
        raise InputError(f"{flag} is reversed ({lo:g} > {hi:g}): give it as LOW:HIGH")
    return lo, hi


@dataclass(frozen=True)
class ScenePolicy:
    """How a sample's metric range is chosen (see the module docstring)."""

    kind: str = "native"
    interval: tuple[float, float] | None = None
    hold: str = "range"

    def __post_init__(self) -> None:
        if self.kind not in POLICIES:
            raise InputError(f"scene scale must be one of {', '.join(POLICIES)}, got {self.kind!r}")
        if self.hold not in HOLDS:
            raise InputError(f"--hold must be one of {', '.join(HOLDS)}, got {self.hold!r}")
        if self.kind == "visibility" and self.interval[1] > MAX_ATTENUATION_LENGTHS:
            raise InputError(f"--visibility {self.interval[0]:g}:{self.interval[1]:g} asks for more than "
                             f"{MAX_ATTENUATION_LENGTHS:.2f} attenuation lengths (ln 255): beyond it the scene's "
                             "direct signal is below one 8-bit code in any water, at any range")

    @classmethod
    def from_flags(cls, range_m: str | None, visibility: str | None, hold: str, makes_geometry: bool) -> "ScenePolicy":
        """The policy the flags give (``makes_geometry``: the source has no real calibration)."""
        if range_m is not None and visibility is not None:
            raise InputError("--range-m fixes the range and --visibility sets it from the water: give one")
        if range_m == "native":
            return cls("native", None, hold)
        if range_m is not None:
            return cls("range", parse_interval(range_m, "--range-m"), hold)
        if visibility is not None:
            return cls("visibility", parse_interval(visibility, "--visibility"), hold)
        return cls("visibility", DEFAULT_VISIBILITY, hold) if makes_geometry else cls("native", None, hold)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "interval": list(self.interval) if self.interval else None, "hold": self.hold}


def median_range(sample: StereoSample) -> float:
    """The median range (m) of the pair's pixels with disparity, under its calibration."""
    from ..geometry import depth_to_range, disparity_to_depth  # torch comes with it: not before a render

    r = depth_to_range(disparity_to_depth(sample.disparity, sample.calibration), sample.calibration)
    r = r[np.isfinite(r) & (r > 0)]
    if r.size == 0:
        raise InputError(f"{sample.id}: no pixel with a finite range to set the scene's scale from")
    return float(np.median(r))


def scene_scale(policy: ScenePolicy, sample: StereoSample, u: float, c_clearest: float) -> tuple[float, dict]:
    """The factor the pair's baseline (and range) is scaled by, and its record.

    ``u`` in [0, 1) is the sample's draw; ``c_clearest`` the water's smallest band beam attenuation (1/m).
    """
    if policy.kind == "native":
        return 1.0, {**policy.to_dict(), "scale": 1.0}
    lo, hi = policy.interval
    target = lo * (hi / lo) ** u
    r0 = median_range(sample)
    r = target / c_clearest if policy.kind == "visibility" else target
    s = r / r0
    return s, {**policy.to_dict(), "draw": float(u), "target": float(target), "scale": float(s),
               "median_range_source_m": r0, "median_range_m": float(r),
               "c_clearest_per_m": float(c_clearest), "attenuation_lengths": float(c_clearest * r),
               "how": "baseline scaled; images and disparity kept (the scene and the rig scaled together)"}


def rescale_range(sample: StereoSample, factor: float) -> StereoSample:
    """The pair with its range scaled by ``factor``: baseline times ``factor``, images and disparity kept."""
    if factor == 1.0:
        return sample
    cal = sample.calibration
    scaled = Calibration(cal.fx, cal.fy, cal.cx, cal.cy, cal.baseline * factor, cal.doffs)
    return StereoSample(left=sample.left, right=sample.right, disparity=sample.disparity, calibration=scaled,
                        id=sample.id, source=sample.source, valid=sample.valid, meta=dict(sample.meta))
