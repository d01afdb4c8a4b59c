"""The physics-inspired prompt pool.

Each :class:`Prompt` is a short underwater description (for the diffusion
stage, and for people) tied to a distribution over the physical parameters
that make it true: which Jerlov types, what camera depth, how turbid, which
lights, where the sun is. :func:`sample_condition` draws a
:class:`WaterCondition` from it, deterministically from the generator, so
that the text and the physics of a sample agree and can be reproduced.

The pool ships as ``aquastereo/media/data/prompts.json``; each entry::

    {"id": "coastal-green-shallow-sunlit", "text": "...", "tags": [...],
     "water": {"3C": 0.6, "5C": 0.4},      # type -> weight
     "depth_m": [1, 6], "turbidity": [0.8, 1.5],   # uniform ranges
     "lights": {"sun": 1.0},               # choice -> weight
     "sun_zenith_deg": [10, 30], "spot_power": [0.5, 1.5],   # optional
     "g": [0.85, 0.92]}                    # optional; else the base's g
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from aquastereo.errors import InputError
from aquastereo.media.condition import LIGHTS, WATER_TYPES, WaterCondition
from aquastereo.media.spectra import MAX_SUN_ZENITH_DEG

_SLUG = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*$")
_KEYS = {"id", "text", "tags", "water", "depth_m", "turbidity", "lights", "sun_zenith_deg", "spot_power", "g"}
#: Where a prompt names no sun zenith or spot power range.
DEFAULT_SUN_ZENITH_DEG = (15.0, 35.0)
DEFAULT_SPOT_POWER = (0.5, 1.5)
#: Sampled values are rounded to this many decimals so that records read well.
DECIMALS = 3


@dataclass(frozen=True)
class Prompt:
    """One pool entry: text plus the distribution of its physical parameters.

    Ranges are ``(low, high)`` for uniform draws: depth_m in m, turbidity
    (multiplier on b), sun_zenith_deg (in-water, degrees), spot_power
    (relative), g (HG asymmetry; None keeps the base condition's g).
    """

    id: str
    text: str
    tags: tuple[str, ...]
    water_types: tuple[str, ...]
    water_weights: tuple[float, ...]
    depth_m: tuple[float, float]
    turbidity: tuple[float, float]
    lights: tuple[str, ...]
    light_weights: tuple[float, ...]
    sun_zenith_deg: tuple[float, float] = DEFAULT_SUN_ZENITH_DEG
    spot_power: tuple[float, float] = DEFAULT_SPOT_POWER
    g: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        """The JSON form of the entry (as in the data file)."""
        out = {
            "id": self.id, "text": self.text, "tags": list(self.tags),
            "water": dict(zip(self.water_types, self.water_weights)),
            "depth_m": list(self.depth_m), "turbidity": list(self.turbidity),
            "lights": dict(zip(self.lights, self.light_weights)),
            "sun_zenith_deg": list(self.sun_zenith_deg), "spot_power": list(self.spot_power),
        }
        if self.g is not None:
            out["g"] = list(self.g)
        return out


def _range(entry: dict, key: str, lo: float, hi: float, default=None) -> tuple[float, float]:
    where = f"prompt {entry.get('id')!r}: {key}"
    value = entry.get(key, default)
    if value is None:
        raise InputError(f"{where} is missing")
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"{where} must be [low, high]") from None
    if not lo <= low <= high <= hi:
        raise InputError(f"{where} [{low:g}, {high:g}] must satisfy {lo:g} <= low <= high <= {hi:g}")
    return low, high


def _weights(entry: dict, key: str, allowed: tuple[str, ...]) -> tuple[tuple[str, ...], tuple[float, ...]]:
    where = f"prompt {entry.get('id')!r}: {key}"
    value = entry.get(key)
    if not isinstance(value, dict) or not value:
        raise InputError(f"{where} must map choices to weights")
    bad = [k for k in value if k not in allowed]
    if bad:
        raise InputError(f"{where} has unknown choice(s) {', '.join(bad)}")
    weights = tuple(float(w) for w in value.values())
    if any(not w > 0 for w in weights):
        raise InputError(f"{where} weights must be positive")
    return tuple(value), weights


def prompt_from_dict(entry: dict) -> Prompt:
    """Build and validate one pool entry; errors raise :class:`InputError`."""
    if not isinstance(entry, dict):
        raise InputError("a prompt entry must be a mapping")
    unknown = sorted(set(entry) - _KEYS)
    if unknown:
        raise InputError(f"prompt {entry.get('id')!r}: unknown key(s) {', '.join(unknown)}")
    pid, text = entry.get("id"), entry.get("text")
    if not isinstance(pid, str) or not _SLUG.match(pid):
        raise InputError(f"prompt id {pid!r} must be a lower-case slug like coastal-green-shallow-sunlit")
    if not isinstance(text, str) or not text.strip() or "\n" in text:
        raise InputError(f"prompt {pid!r}: text must be one non-empty line")
    water_types, water_weights = _weights(entry, "water", WATER_TYPES)
    lights, light_weights = _weights(entry, "lights", LIGHTS)
    return Prompt(
        id=pid, text=text.strip(), tags=tuple(str(t) for t in entry.get("tags", ())),
        water_types=water_types, water_weights=water_weights,
        depth_m=_range(entry, "depth_m", 0.0, 1e4),
        turbidity=_range(entry, "turbidity", 0.0, 1e3),
        lights=lights, light_weights=light_weights,
        sun_zenith_deg=_range(entry, "sun_zenith_deg", 0.0, MAX_SUN_ZENITH_DEG, DEFAULT_SUN_ZENITH_DEG),
        spot_power=_range(entry, "spot_power", 0.0, 1e3, DEFAULT_SPOT_POWER),
        g=None if entry.get("g") is None else _range(entry, "g", -0.999, 0.999),
    )


def read_pool(path: str | Path) -> list[Prompt]:
    """Read and validate a pool file (a JSON list of entries)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise InputError(f"cannot read prompt pool {path}: {err}".replace("\n", " ")) from None
    if not isinstance(data, list) or not data:
        raise InputError(f"prompt pool {path} must be a non-empty JSON list")
    pool = [prompt_from_dict(e) for e in data]
    seen: set[str] = set()
    for p in pool:
        if p.id in seen:
            raise InputError(f"prompt pool {path}: duplicate id {p.id!r}")
        seen.add(p.id)
    return pool


@lru_cache(maxsize=1)
def _shipped() -> tuple[Prompt, ...]:
    with resources.as_file(resources.files("aquastereo.media").joinpath("data/prompts.json")) as path:
        return tuple(read_pool(path))


def load_pool() -> list[Prompt]:
    """The shipped prompt pool (validated once, cached), in file order."""
    return list(_shipped())


def get_prompt(prompt_id: str) -> Prompt:
    """The prompt with id ``prompt_id``."""
    for p in _shipped():
        if p.id == prompt_id:
            return p
    raise InputError(f"unknown prompt {prompt_id!r}; run `aquastereo prompts list` to see the ids")


def random_prompt(rng: np.random.Generator) -> Prompt:
    """One prompt drawn uniformly from the pool with ``rng``."""
    pool = _shipped()
    return pool[int(rng.integers(len(pool)))]


def _pick(rng: np.random.Generator, choices: tuple[str, ...], weights: tuple[float, ...]) -> str:
    p = np.asarray(weights, dtype=float)
    return choices[int(rng.choice(len(choices), p=p / p.sum()))]


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return round(float(rng.uniform(bounds[0], bounds[1])), DECIMALS)


def sample_condition(prompt: Prompt, rng: np.random.Generator, base: WaterCondition | None = None) -> WaterCondition:
    """Draw a condition from ``prompt``'s distribution.

    Every parameter is drawn in a fixed order (water, depth, turbidity,
    lights, sun zenith, spot power, g) whether used or not, so equal
    generators give equal conditions. Fields the prompt does not describe
    (IOP source, camera, and g when the prompt has no g range) come from
    ``base`` (default: ``WaterCondition()``). spot_power is taken from the
    draw only when the lights include "spot".
    """
    base = base or WaterCondition()
    water = _pick(rng, prompt.water_types, prompt.water_weights)
    depth = _uniform(rng, prompt.depth_m)
    turbidity = _uniform(rng, prompt.turbidity)
    lights = _pick(rng, prompt.lights, prompt.light_weights)
    zenith = min(_uniform(rng, prompt.sun_zenith_deg), MAX_SUN_ZENITH_DEG)
    spot = _uniform(rng, prompt.spot_power)
    g = _uniform(rng, prompt.g) if prompt.g is not None else None
    return base.replace(
        water_type=water, custom_iops=None, depth_m=depth, turbidity=turbidity, lights=lights,
        sun_zenith_deg=zenith, spot_power=spot if "spot" in lights else base.spot_power,
        g=base.g if g is None else g, prompt_id=prompt.id, prompt_text=prompt.text,
    )
