"""One water condition, as a user states it, and sweeps over its parameters.

A :class:`WaterCondition` is what gets recorded per sample: the Jerlov type
(or the user's own IOPs), where the IOPs come from, how deep the camera is,
how turbid the water is, which lights are on, the phase function, the camera
whose bands are integrated, and the prompt it was drawn from. It is validated
when made, so a bad value fails at the command line and not mid-render.

A sweep varies one parameter over listed values with everything else fixed::

    param, values = parse_sweep("turbidity=0.5,1,2")
    conds = [apply_sweep(base, param, v) for v in values]
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable

from aquastereo.errors import InputError
from aquastereo.media.spectra import (
    DEFAULT_CAMERA,
    DEFAULT_IOP_SOURCE,
    IOP_SOURCES,
    MAX_SUN_ZENITH_DEG,
    camera_names,
)

#: The ten Jerlov water types, clearest oceanic to most turbid coastal.
WATER_TYPES: tuple[str, ...] = ("I", "IA", "IB", "II", "III", "1C", "3C", "5C", "7C", "9C")
#: The water type of a condition that carries its own IOPs.
CUSTOM = "custom"
#: Which lights are on: daylight from above, daylight plus the rig's lights, rig lights only.
LIGHTS: tuple[str, ...] = ("sun", "sun+spot", "spot")


def _number(name: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, not {value!r}") from None
    if not math.isfinite(out):
        raise InputError(f"{name} must be a finite number, not {value!r}")
    return out


def _check_custom(custom: Any) -> dict[str, list[float]]:
    """Validate user IOPs and return them as plain lists of floats."""
    if not isinstance(custom, dict):
        raise InputError("custom_iops must be a mapping with wavelength_nm, a, b (and optional kd)")
    unknown = sorted(set(custom) - {"wavelength_nm", "a", "b", "kd"})
    missing = [k for k in ("wavelength_nm", "a", "b") if k not in custom]
    if unknown or missing:
        raise InputError(
            "custom_iops needs keys wavelength_nm, a, b (optional kd)"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(unknown)}" if unknown else "")
        )
    out: dict[str, list[float]] = {}
    for key, values in custom.items():
        try:
            seq = [float(v) for v in values]
        except (TypeError, ValueError):
            raise InputError(f"custom_iops[{key!r}] must be a list of numbers") from None
        if not all(math.isfinite(v) for v in seq):
            raise InputError(f"custom_iops[{key!r}] must hold finite numbers")
        out[key] = seq
    wl = out["wavelength_nm"]
    if len(wl) < 2:
        raise InputError("custom_iops needs at least two wavelengths")
    for key in out:
        if len(out[key]) != len(wl):
            raise InputError(f"custom_iops[{key!r}] has {len(out[key])} values for {len(wl)} wavelengths")
    if any(b <= a for a, b in zip(wl, wl[1:])):
        raise InputError("custom_iops wavelength_nm must be strictly ascending")
    if wl[0] > 400.0 or wl[-1] < 700.0:
        raise InputError(f"custom_iops must span 400-700 nm (given {wl[0]:g}-{wl[-1]:g} nm)")
    for key in ("a", "b", "kd"):
        if key in out and min(out[key]) < 0:
            raise InputError(f"custom_iops[{key!r}] cannot be negative (1/m)")
    return out


@dataclass(frozen=True)
class WaterCondition:
    """A body of water, the camera's place in it, and its lights.

    water_type: a Jerlov type from :data:`WATER_TYPES`, or ``"custom"`` with
        ``custom_iops``.
    iop_source: the ``jerlov`` source of a and b (``solonenko2015`` covers
        all ten types; ``williamson2022`` is measured but covers IB-5C; a
        type it lacks falls back to solonenko2015, with a warning).
    depth_m: camera depth below the surface, m (>= 0).
    turbidity: multiplier on the scattering coefficient b (>= 0; 0 = no
        particles nor water scattering, a pure absorber).
    lights: one of :data:`LIGHTS`.
    g: Henyey-Greenstein asymmetry of the phase function, in (-1, 1).
    camera: a colour-science camera sensitivity name.
    prompt_id, prompt_text: the prompt the condition was drawn from, if any.
    sun_zenith_deg: in-water zenith of the sun, degrees, 0 to 48.6 (the
        critical angle).
    spot_power: radiant power of the rig's lights relative to surface
        daylight over 400-700 nm (>= 0); used when ``lights`` has "spot".
    custom_iops: ``{"wavelength_nm": [...], "a": [...], "b": [...]}`` in nm
        and 1/m, spanning 400-700 nm, with optional ``"kd"``.
    """

    water_type: str = "II"
    iop_source: str = DEFAULT_IOP_SOURCE
    depth_m: float = 5.0
    turbidity: float = 1.0
    lights: str = "sun"
    g: float = 0.9
    camera: str = DEFAULT_CAMERA
    prompt_id: str | None = None
    prompt_text: str | None = None
    sun_zenith_deg: float = 30.0
    spot_power: float = 1.0
    custom_iops: dict | None = field(default=None)

    def __post_init__(self) -> None:
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        if self.water_type not in WATER_TYPES + (CUSTOM,):
            raise InputError(
                f"unknown water type {self.water_type!r}; choose one of {', '.join(WATER_TYPES)} or custom"
            )
        if self.water_type == CUSTOM:
            if self.custom_iops is None:
                raise InputError("water type 'custom' needs custom_iops (wavelength_nm, a, b)")
            put("custom_iops", _check_custom(self.custom_iops))
        elif self.custom_iops is not None:
            raise InputError(f"custom_iops given with water type {self.water_type!r}; use water type 'custom'")
        if self.iop_source not in IOP_SOURCES:
            raise InputError(
                f"unknown IOP source {self.iop_source!r}; sources with a and b: {', '.join(IOP_SOURCES)}"
            )
        for name in ("depth_m", "turbidity", "g", "sun_zenith_deg", "spot_power"):
            put(name, _number(name, getattr(self, name)))
        if self.depth_m < 0:
            raise InputError(f"depth_m must be >= 0 (camera depth below the surface), not {self.depth_m:g}")
        if self.turbidity < 0:
            raise InputError(f"turbidity must be >= 0, not {self.turbidity:g}")
        if not -1.0 < self.g < 1.0:
            raise InputError(f"g must lie in (-1, 1), not {self.g:g}")
        if not 0.0 <= self.sun_zenith_deg <= MAX_SUN_ZENITH_DEG:
            raise InputError(f"sun_zenith_deg must lie in 0-{MAX_SUN_ZENITH_DEG:g} (in water), not {self.sun_zenith_deg:g}")
        if self.spot_power < 0:
            raise InputError(f"spot_power must be >= 0, not {self.spot_power:g}")
        if self.lights not in LIGHTS:
            raise InputError(f"unknown lights {self.lights!r}; choose one of {', '.join(LIGHTS)}")
        if self.camera not in camera_names():
            raise InputError(f"unknown camera {self.camera!r}; known cameras: {', '.join(camera_names())}")
        for name in ("prompt_id", "prompt_text"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, str):
                raise InputError(f"{name} must be text or null")

    def __hash__(self) -> int:  # custom_iops is a dict, so hash the canonical JSON
        return hash(self.key())

    def key(self) -> str:
        """Canonical JSON of the condition (equal conditions, equal keys)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "WaterCondition":
        """Rebuild from :meth:`to_dict` output; unknown keys are refused."""
        if not isinstance(d, dict):
            raise InputError("a water condition must be a mapping")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise InputError(f"unknown water condition field(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
        return cls(**d)

    def replace(self, **changes: Any) -> "WaterCondition":
        """A copy with ``changes`` applied, validated again."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise InputError(f"unknown water condition field(s) {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)


# -- sweeps ----------------------------------------------------------------

def _choice(name: str, options: tuple[str, ...]) -> Callable[[str], str]:
    folded = {o.lower(): o for o in options}

    def parse(text: str) -> str:
        value = folded.get(str(text).strip().lower())
        if value is None:
            raise InputError(f"{name}: unknown value {text!r}; choose from {', '.join(options)}")
        return value

    return parse


def _bounded(name: str, lo: float, hi: float, *, open_ends: bool = False) -> Callable[[str], float]:
    def parse(text: str) -> float:
        value = _number(name, str(text).strip())
        bad = (value <= lo or value >= hi) if open_ends else (value < lo or value > hi)
        if bad:
            ends = f"({lo:g}, {hi:g})" if open_ends else (f">= {lo:g}" if hi == math.inf else f"{lo:g}-{hi:g}")
            raise InputError(f"{name}: value {value:g} out of range (must be {ends})")
        return value

    return parse


def _camera(text: str) -> str:
    text = str(text).strip()
    if text not in camera_names():
        raise InputError(f"camera: unknown value {text!r}; choose from {', '.join(camera_names())}")
    return text


_WATER = _choice("water", WATER_TYPES)
_DEPTH = _bounded("depth_m", 0.0, math.inf)

#: Sweep parameter name (with aliases) -> parser of one value from text.
SWEEPABLE: dict[str, Callable[[str], Any]] = {
    "water": _WATER,
    "water_type": _WATER,
    "depth": _DEPTH,
    "depth_m": _DEPTH,
    "turbidity": _bounded("turbidity", 0.0, math.inf),
    "lights": _choice("lights", LIGHTS),
    "g": _bounded("g", -1.0, 1.0, open_ends=True),
    "sun_zenith_deg": _bounded("sun_zenith_deg", 0.0, MAX_SUN_ZENITH_DEG),
    "spot_power": _bounded("spot_power", 0.0, math.inf),
    "iop_source": _choice("iop_source", IOP_SOURCES),
    "camera": _camera,
}

#: Alias -> WaterCondition field.
_FIELD = {"water": "water_type", "depth": "depth_m"}


def sweep_field(param: str) -> str:
    """The WaterCondition field a sweep parameter name (or alias) sets."""
    if param not in SWEEPABLE:
        raise InputError(f"cannot sweep {param!r}; sweepable: {', '.join(SWEEPABLE)}")
    return _FIELD.get(param, param)


def parse_sweep(text: str) -> tuple[str, list]:
    """Parse ``"PARAM=V1,V2,..."`` into (field name, parsed values).

    Every value is validated here; a bad one raises :class:`InputError`
    naming the parameter. Aliases map to fields: water -> water_type,
    depth -> depth_m.
    """
    param, sep, rest = str(text).partition("=")
    param = param.strip()
    if not sep or not param:
        raise InputError(f"sweep {text!r} must look like PARAM=V1,V2,... (e.g. turbidity=0.5,1,2)")
    name = sweep_field(param)
    raw = [v.strip() for v in rest.split(",")]
    if not rest.strip() or any(not v for v in raw):
        raise InputError(f"sweep {param}: give a comma-separated list of values, e.g. {param}=V1,V2")
    return name, [SWEEPABLE[param](v) for v in raw]


def apply_sweep(cond: WaterCondition, param: str, value: Any) -> WaterCondition:
    """``cond`` with the sweep parameter set to ``value`` (text or parsed)."""
    name = sweep_field(param)
    if isinstance(value, str):
        value = SWEEPABLE[param](value)
    return cond.replace(**{name: value})
