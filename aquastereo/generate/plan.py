"""The plan of a run: which source pair, condition and sweep values each sample gets, and the notes it
prints about what a sweep holds."""

from __future__ import annotations

import json
import sys
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..media import WaterCondition, apply_sweep, get_prompt, parse_sweep, random_prompt, resolve_optics, sample_condition
from ..sources.scale import placement_draws
from .config import CONDITION_FLAGS, GenerateConfig


@dataclass(frozen=True)
class PlannedSample:
    index: int  # position in the store
    base_index: int  # which (source pair, base condition)
    source_index: int
    sweep: tuple[tuple[str, Any], ...]
    condition: WaterCondition
    scale_draw: float = 0.0  # the uniform draw that places the scene (shared by a sweep's values)
    scale_condition: WaterCondition | None = None  # the water that sets the range (visibility policy)

    @property
    def id(self) -> str:
        return f"{self.index:06d}"


def plan(config: GenerateConfig, source_size: int | None) -> list[PlannedSample]:
    """The full list of samples, deterministic in the config."""
    grid = config.sweep_grid()
    explicit = config.explicit()
    base = config.base_condition()
    out = []
    hold_visibility = config.hold == "visibility"
    for i in range(config.num):
        rng = np.random.default_rng([config.seed, i, 0xC0])
        draw = placement_draws(config.seed, i)[1]
        if config.prompt is None:
            cond = base
        else:
            prompt = random_prompt(rng) if config.prompt == "random" else get_prompt(config.prompt)
            cond = sample_condition(prompt, rng, base)
            if explicit:
                cond = cond.replace(**explicit)
        for combo in grid:
            c = cond
            for param, value in combo:
                c = apply_sweep(c, param, value)
            src = i if source_size is None else i % source_size
            out.append(PlannedSample(len(out), i, src, combo, c, draw, c if hold_visibility else cond))
    return out


#: Sweep parameters that a condition's lights leave without effect: (field, the lights that use it, why).
_IDLE_UNLESS = {"spot_power": ("spot", "the lights are the sun alone"),
                "sun_zenith_deg": ("sun", "the lights are the rig's spots alone")}


def _refuse_idle_sweeps(config: GenerateConfig, items: list[PlannedSample]) -> None:
    """A sweep over a parameter that no planned sample's render uses would write copies: refused."""
    from ..media.condition import sweep_field

    for text in config.sweeps:
        name = sweep_field(parse_sweep(text)[0])
        if name in _IDLE_UNLESS:
            uses, why = _IDLE_UNLESS[name]
            if items and all(uses not in it.condition.lights for it in items):
                raise InputError(f"--sweep {text}: {why} in every sample, so {name} changes nothing; "
                                 f"choose lights that use it (--lights {'sun+spot'})")


#: What a prompt draws (WaterCondition field, how it is said): a sweep holds these at the draw unless flags set them.
PROMPT_DRAWS = (("water_type", "water {}"), ("depth_m", "depth {:.2f} m"), ("turbidity", "turbidity {:.2f}"),
                ("lights", "lights {}"), ("sun_zenith_deg", "sun at {:.1f} deg"), ("g", "g {:.3f}"))


def held_by_prompt(config: GenerateConfig, items: list[PlannedSample], limit: int = 3) -> list[str]:
    """One line per source sample (the first ``limit``) naming what a sweep holds from a prompt's draw.

    A sweep varies what it names and holds everything else; what the flags do not set, a prompt draws
    once per source sample, and every value of the sweep gets that draw. Nothing to say without sweeps
    or without a prompt.
    """
    if not config.sweeps or config.prompt is None:
        return []
    from ..media.condition import sweep_field

    swept = {sweep_field(parse_sweep(text)[0]) for text in config.sweeps}
    fixed = set(config.explicit())
    shown = [(name, fmt) for name, fmt in PROMPT_DRAWS if name not in swept and name not in fixed]
    if not shown:
        return []
    lines, seen = [], set()
    for it in items:
        if it.base_index in seen:
            continue
        seen.add(it.base_index)
        if len(seen) > limit:
            lines.append(f"note: ... and {len({i.base_index for i in items}) - limit} more samples, each with its "
                         "own draw (recorded in each sample's meta.json)")
            break
        c = it.condition
        held = ", ".join(fmt.format(getattr(c, name)) for name, fmt in shown)
        flags = [f"--{flag.replace('_', '-')}" for flag, field_ in CONDITION_FLAGS.items()
                 if any(field_ == n for n, _ in shown)]
        lines.append(f"note: the sweep holds what prompt {c.prompt_id} drew for sample {it.base_index}: {held} "
                     f"(set {', '.join(flags)} to choose)")
    return lines


def _resolve_quietly(cond: WaterCondition):
    """resolve_optics with its provenance warnings kept in the record (WaterOptics.warnings), not on stderr.

    :func:`run_generate` prints each distinct warning once for the whole run.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return resolve_optics(cond)


def _distinct_conditions(items: list["PlannedSample"]) -> list[WaterCondition]:
    """The planned samples' water conditions, each once, in plan order."""
    return list({json.dumps(it.condition.to_dict(), sort_keys=True): it.condition for it in items}.values())


def _announce_provenance(items: list["PlannedSample"]) -> None:
    shown: set[str] = set()
    for cond in _distinct_conditions(items):
        for msg in _resolve_quietly(cond).warnings:
            if msg not in shown:
                shown.add(msg)
                print(f"warning: {msg.splitlines()[0]}", file=sys.stderr)


def light_at_depth_lines(items: list["PlannedSample"], limit: int = 3) -> list[str]:
    """One line per distinct sunlit condition (the first ``limit``): E_d at the camera from the water's
    own a, b, g, and the Jerlov Kd's value as a multiple of it (the recorded cross-check)."""
    lit = [c for c in _distinct_conditions(items) if "sun" in c.lights and c.depth_m > 0]
    lines = []
    for cond in lit[:limit]:
        o = _resolve_quietly(cond)
        ratio = [j / e if e > 0 else float("nan") for j, e in zip(o.sun_at_depth_jerlov, o.sun_at_depth)]
        lines.append(f"note: light at {cond.depth_m:g} m in {cond.water_type} (turbidity {cond.turbidity:g}, sun at "
                     f"{cond.sun_zenith_deg:g} deg) from its a, b, g: E_d/E_d(0) "
                     f"{' / '.join(f'{v:.3f}' for v in o.sun_at_depth)} (R/G/B); the Jerlov Kd table gives "
                     f"{' / '.join(f'{v:.2f}' for v in ratio)} x that (a cross-check, recorded, not used)")
    if len(lit) > limit:
        lines.append(f"note: ... and {len(lit) - limit} more conditions (each sample's meta.json records both)")
    return lines

