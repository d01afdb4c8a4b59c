"""The main job: plan samples, render them through water, write the dataset store.

A plan is ``source pairs x base conditions x sweep values``. Sample ``k``
comes from base index ``i`` (source pair ``i mod size``, condition drawn
from ``(seed, i)``) and one combination of sweep values, so every value of
a sweep sees the same geometry and the same other parameters. Render noise
is seeded from ``(seed, i)`` too: a sweep compares conditions, not noise.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import sys
import time
import warnings
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .diffusion.settings import RefineSettings
from .errors import InputError, RunError
from .io.store import ClaimState, DatasetStore
from .media import WaterCondition, apply_sweep, get_prompt, parse_sweep, random_prompt, resolve_optics, sample_condition
from .sample import StereoSample, as_float
from .sources import open_source, resize_sample
from .sources.scale import ScenePolicy, placement_draws, rescale_range, scene_scale
from .versions import package_versions

DEFAULT_NUM = 4
DEFAULT_SPP = {"mitsuba": 16, "analytic": 1}
EXECUTORS = ("local", "ray")
REFINE_FLAGS = ("refine", "sd", "sd_config", "controlnet", "controlnet_config", "device", "max_break_px",
                "max_attempts")
DIFFUSION_FLAGS = ("mode", "strength", "steps", "guidance", "noise", "noise_warp", "lr_module", "cross_view",
                   "epipolar_band")  # RefineSettings


#: GenerateConfig fields that fix a condition field (flag ``--depth-m`` is field ``depth_m``); what a prompt
#: would sample, these override.
CONDITION_FLAGS = {"water": "water_type", "depth_m": "depth_m", "turbidity": "turbidity", "lights": "lights",
                   "g": "g", "iop_source": "iop_source", "iops": "custom_iops"}


#: The kinds of the values a run's mapping gives (YAML and the command line hand over text or numbers).
_FIELD_TYPES = {"num": int, "seed": int, "spp": int, "workers": int, "max_attempts": int, "steps": int,
                "epipolar_band": int, "scale": float, "depth_m": float, "turbidity": float, "g": float,
                "max_break_px": float, "observable_margin": float, "strength": float, "guidance": float,
                "out": str, "source": str, "exposure": str, "range_m": str, "visibility": str}


def _coerce(value: Any, kind: type, key: str, where: str) -> Any:
    """``value`` as ``kind``, or one line naming the key."""
    flag = key.replace("_", "-")
    if kind is str:
        if isinstance(value, (str, int, float)) and not isinstance(value, bool):
            return str(value)
    elif kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lstrip("+-").isdigit():
            return int(value)
    elif isinstance(value, (int, float, str)) and not isinstance(value, bool):
        try:
            return float(value)
        except ValueError:
            pass
    raise InputError(f"{where}: {flag} must be {'a whole number' if kind is int else 'a number' if kind is float else 'text'}, "
                     f"got {value!r}")


@dataclass
class GenerateConfig:
    """Everything that defines a generate run; saved, resolved, in dataset.json."""

    out: str
    source: str = "middlebury-motorcycle"
    pseudo_gt: str | None = None
    num: int = DEFAULT_NUM
    seed: int = 0
    scale: float = 1.0
    water: str | None = None
    prompt: str | None = None
    depth_m: float | None = None
    turbidity: float | None = None
    lights: str | None = None
    g: float | None = None
    iop_source: str | None = None
    iops: dict | None = None
    sweeps: list[str] = field(default_factory=list)
    renderer: str = "mitsuba"
    spp: int = 16
    denoise: bool = True
    veil: str = "table"
    exposure: str = "auto"
    workers: int = 1
    executor: str = "local"
    ray_address: str | None = None
    refine: str | None = None
    sd: str | None = None
    sd_config: str | None = None
    controlnet: str | None = None
    controlnet_config: str | None = None
    diffusion: RefineSettings = field(default_factory=RefineSettings)  # mode, strength, steps, noise, ...
    device: str = "cpu"
    max_break_px: float | None = None
    max_attempts: int = 3
    range_m: str | None = None  # the scene's median range, LOW:HIGH metres, or "native"
    visibility: str | None = None  # the scene's median range in attenuation lengths, LOW:HIGH
    hold: str = "range"  # what a sweep over water holds: the range, or the visibility
    observable_margin: float | None = None  # None: aquastereo.render.observability.DEFAULT_MARGIN
    verify: bool = False  # check the sha256 of every listed file before resuming (sizes are always checked)
    command: list[str] = field(default_factory=list)

    @classmethod
    def from_args(cls, args, argv: list[str] | None = None) -> "GenerateConfig":
        """The run the command line's flags give (an argparse namespace of ``generate``'s flags)."""
        values = {k: v for k, v in vars(args).items() if k not in ("func", "verb", "progress")}
        return cls.from_dict(values, argv=argv, where="generate")

    @classmethod
    def check_keys(cls, values: dict[str, Any], where: str = "generate") -> None:
        """Refuse keys that name no field or flag of a run (``depth-m`` and ``depth_m`` are one key)."""
        names = {f.name for f in dataclasses.fields(cls)}
        known = (names | set(DIFFUSION_FLAGS) | {"no_denoise", "sweep", "iops"}) - {"diffusion", "command"}
        unknown = sorted({str(k).replace("-", "_") for k in values} - known)
        if unknown:
            raise InputError(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}")

    @classmethod
    def from_dict(cls, values: dict[str, Any], argv: list[str] | None = None,
                  where: str = "generate") -> "GenerateConfig":
        """The run that ``values`` give: field names or flag names (``depth-m`` or ``depth_m``), a flag's
        value as the command line takes it (``lr-module: "on"``, ``no-denoise: true``, ``sweep: [...]``) or
        as the field holds it. What is missing or None takes its default; an unknown key is refused."""
        d = {str(k).replace("-", "_"): v for k, v in values.items()}
        d = {k: v for k, v in d.items() if v is not None}
        cls.check_keys(d, where)
        if "out" not in d:
            raise InputError(f"{where}: 'out' names no dataset folder")
        for key, kind in _FIELD_TYPES.items():
            if key in d:
                d[key] = _coerce(d[key], kind, key, where)
        if "lr_module" in d and not isinstance(d["lr_module"], bool):
            if d["lr_module"] not in ("on", "off"):
                raise InputError(f"{where}: lr-module must be on or off, got {d['lr_module']!r}")
            d["lr_module"] = d["lr_module"] == "on"
        if d.get("cross_view") in ("on", True):
            d["cross_view"] = "epipolar"
        elif d.get("cross_view") is False:
            d["cross_view"] = "off"
        if "refine" not in d:  # a refiner flag given at its default value is still ignored: refuse it
            given = [f"--{k.replace('_', '-')}" for k in (*DIFFUSION_FLAGS, "max_break_px", "max_attempts")
                     if k in d]
            if given:
                raise InputError(f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for the diffusion "
                                 "refiner, which this command does not run: add --refine diffusion (or drop them)")
        if d.pop("no_denoise", False):
            d["denoise"] = False
        sweeps = d.pop("sweep", None)
        if sweeps is not None:
            d["sweeps"] = [sweeps] if isinstance(sweeps, str) else list(sweeps)
        iops = d.pop("iops", None)
        if isinstance(iops, (str, Path)):
            iops = _read_iops(str(iops))
        if iops is not None:
            if "water" in d or "prompt" in d:
                raise InputError("--iops gives the water itself; drop --water/--prompt")
            d["water"], d["iops"] = "custom", iops
        elif "water" not in d and "prompt" not in d:
            d["prompt"] = "random"
        d.setdefault("renderer", "mitsuba")
        if d["renderer"] in DEFAULT_SPP:
            d.setdefault("spp", DEFAULT_SPP[d["renderer"]])
        diffusion = RefineSettings(**{k: d.pop(k) for k in DIFFUSION_FLAGS if k in d})
        cfg = cls(**d, diffusion=diffusion, command=list(argv or []))
        cfg.validate()
        return cfg

    def validate(self) -> None:
        _check_out(self.out)
        if self.renderer not in DEFAULT_SPP:
            raise InputError(f"--renderer must be one of {', '.join(DEFAULT_SPP)}, got {self.renderer!r}")
        if self.num < 1:
            raise InputError(f"--num must be at least 1, got {self.num}")
        if self.spp < 1:
            raise InputError(f"--spp must be at least 1, got {self.spp}")
        if self.workers < 1:
            raise InputError(f"--workers must be at least 1, got {self.workers}")
        if self.pseudo_gt is not None:
            if not self.source.startswith("folder:"):
                raise InputError("--pseudo-gt labels the pairs of a --source folder:PATH; other sources have disparity")
            name = self.pseudo_gt.partition(":")[0]
            if name != "sgbm" and not Path(self.pseudo_gt).expanduser().is_file():
                raise InputError(f"--pseudo-gt: checkpoint not found: {self.pseudo_gt} (give a matcher checkpoint "
                                 "file, e.g. one made by 'aquastereo import-weights', or sgbm)")
        self._validate_device()
        if self.renderer == "mitsuba" and os.environ.get("AQUASTEREO_MITSUBA_VARIANT"):
            from .render.variant import select_variant

            select_variant()  # a forced variant this machine cannot run is refused before anything is written
        self._validate_refine()
        if self.executor not in EXECUTORS:
            raise InputError(f"--executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        if self.ray_address and self.executor != "ray":
            raise InputError("--ray-address names a Ray cluster: it needs --executor ray")
        if self.veil not in ("table", "volumetric"):
            raise InputError(f"--veil must be 'table' or 'volumetric', got {self.veil!r}")
        if self.veil == "volumetric" and self.renderer != "mitsuba":
            raise InputError("--veil volumetric path-traces the veil: it needs --renderer mitsuba")
        if not (0 < self.scale <= 4):
            raise InputError(f"--scale must be in (0, 4], got {self.scale}")
        if self.exposure != "auto":
            try:
                gain = float(self.exposure)
            except ValueError:
                raise InputError(f"--exposure must be 'auto' or a positive number, got {self.exposure!r}") from None
            if not gain > 0:
                raise InputError(f"--exposure must be positive, got {self.exposure}")
        if self.prompt not in (None, "random"):
            get_prompt(self.prompt)  # unknown id -> InputError
        if self.observable_margin is not None and not (self.observable_margin >= 0 and
                                                       np.isfinite(self.observable_margin)):
            raise InputError(f"--observable-margin must be a number >= 0, got {self.observable_margin:g}")
        self.scene_policy()  # validates --range-m, --visibility, --hold
        self.base_condition()  # validates water type, depth, turbidity, lights
        self.sweep_grid()  # validates sweep params and values

    def refine_settings(self) -> RefineSettings:
        return self.diffusion

    def scene_policy(self) -> ScenePolicy:
        """How each sample's metric range is chosen (:mod:`aquastereo.sources.scale`)."""
        return ScenePolicy.from_flags(self.range_m, self.visibility, self.hold,
                                      makes_geometry=self.source.startswith("procedural"))

    def _validate_refine(self) -> None:
        if self.refine is None:
            given = [f"--{k.replace('_', '-')}" for k in ("sd", "controlnet", "sd_config", "controlnet_config")
                     if getattr(self, k)]
            given += self.diffusion.changed()
            if self.max_break_px is not None:
                given.append("--max-break-px")
            if self.max_attempts != 3:
                given.append("--max-attempts")
            if given:
                raise InputError(f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for the diffusion "
                                 "refiner, which this command does not run: add --refine diffusion (or drop them)")
            return
        if self.max_break_px is not None and not self.max_break_px >= 0:
            raise InputError(f"--max-break-px must be >= 0, got {self.max_break_px}")
        if self.max_attempts < 1:
            raise InputError(f"--max-attempts must be at least 1, got {self.max_attempts}")
        if self.refine != "diffusion":
            raise InputError(f"--refine must be 'diffusion', got {self.refine!r}")
        if not self.sd or not self.controlnet:
            raise InputError("--refine diffusion needs --sd SD_PATH (Stable Diffusion 1.5) and --controlnet CN_PATH "
                             "(control_v11f1p_sd15_depth); 'python -m aquastereo.diffusion.tiny DIR' writes random "
                             "ones for a dry run")
        from .diffusion.weights import check_paths

        self.refine_settings().validate()
        check_paths(self.sd, self.controlnet, self.sd_config, self.controlnet_config)

    def _validate_device(self) -> None:
        if self.device.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise InputError(f"--device {self.device}: no CUDA device here (use --device cpu)")
        elif self.device != "cpu":
            raise InputError(f"--device must be cpu or cuda[:N], got {self.device!r}")

    @property
    def data_mode(self) -> str:
        """What kind of data this run makes: cg (the physical render), hybrid or diffusion."""
        return "cg" if self.refine is None else self.diffusion.mode

    def base_condition(self) -> WaterCondition:
        """The condition the flags state; prompt sampling starts from it."""
        changes: dict[str, Any] = {}
        if self.water is not None:
            changes["water_type"] = self.water
        if self.depth_m is not None:
            changes["depth_m"] = self.depth_m
        if self.turbidity is not None:
            changes["turbidity"] = self.turbidity
        if self.lights is not None:
            changes["lights"] = self.lights
        if self.g is not None:
            changes["g"] = self.g
        if self.iop_source is not None:
            changes["iop_source"] = self.iop_source
        if self.iops is not None:
            changes["custom_iops"] = self.iops
        return WaterCondition().replace(**changes) if changes else WaterCondition()

    def explicit(self) -> dict[str, Any]:
        """The condition fields fixed by flags, which override what a prompt samples."""
        base = self.base_condition()
        return {field_: getattr(base, field_) for flag, field_ in CONDITION_FLAGS.items()
                if getattr(self, flag) is not None}

    def sweep_grid(self) -> list[tuple[tuple[str, Any], ...]]:
        """Every combination of sweep values (one empty combination without sweeps)."""
        parsed = [parse_sweep(text) for text in self.sweeps]
        names = [p for p, _ in parsed]
        if len(set(names)) != len(names):
            raise InputError(f"a parameter is swept twice: {', '.join(names)}")
        return [tuple(zip(names, combo)) for combo in itertools.product(*[v for _, v in parsed])]

    def identity(self) -> dict[str, Any]:
        """What must match to resume into an existing store (not the count or workers)."""
        d = dataclasses.asdict(self)
        for key in ("out", "num", "workers", "executor", "ray_address", "command", "verify"):
            d.pop(key)
        if self.refine is None:  # the refiner's settings do not make a CG dataset
            for key in ("diffusion", *REFINE_FLAGS):
                d.pop(key, None)
        return d


def _check_out(out: str) -> None:
    """--out must name a folder this file system can hold: not empty, each name within its length limit."""
    if not str(out).strip():
        raise InputError("--out is empty: name the dataset folder to write")
    path = Path(out).expanduser()
    def is_dir(p: Path) -> bool:
        try:
            return p.is_dir()
        except OSError:  # a name too long for the file system, among others
            return False

    try:
        limit = os.pathconf(next((p for p in path.parents if is_dir(p)), Path(".")), "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    for part in path.parts:
        if len(part.encode()) > limit:
            raise InputError(f"--out: the name {part[:24]}... is {len(part.encode())} bytes long; this file system "
                             f"allows {limit}")


def _read_iops(path: str) -> dict:
    """A user's IOP spectra: JSON {"wavelength_nm": [...], "a": [...], "b": [...], "kd"?: [...]}."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"--iops file not found: {p}")
    try:
        data = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"--iops {p}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"--iops {p}: expected a JSON object with wavelength_nm, a, b")
    return data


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
    from .media.condition import sweep_field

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
    from .media.condition import sweep_field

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


def _exposure_gain(config: GenerateConfig, left: np.ndarray) -> float:
    """'auto': the gain that puts the left view's 99.5th percentile of max-channel radiance at 0.9
    (``left`` finite: the caller has set its non-finite values to 0)."""
    if config.exposure != "auto":
        return float(config.exposure)
    peak = float(np.percentile(left.max(axis=2), 99.5))
    return 0.9 / peak if peak > 1e-8 else 1.0


def _resolve_quietly(cond: WaterCondition):
    """resolve_optics with its provenance warnings kept in the record (WaterOptics.warnings), not on stderr.

    :func:`run_generate` prints each distinct warning once for the whole run.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return resolve_optics(cond)


def _announce_provenance(items: list["PlannedSample"]) -> None:
    shown: set[str] = set()
    distinct = {json.dumps(it.condition.to_dict(), sort_keys=True): it.condition for it in items}
    for cond in distinct.values():
        for msg in _resolve_quietly(cond).warnings:
            if msg not in shown:
                shown.add(msg)
                print(f"warning: {msg.splitlines()[0]}", file=sys.stderr)


@dataclass
class _Physical:
    """The physical render of one sample, linear and as written (sRGB), with its record."""

    left_s: np.ndarray | None
    right_s: np.ndarray | None
    left_x: np.ndarray | None
    right_x: np.ndarray | None
    right_valid: np.ndarray
    settings: dict[str, Any]
    timings: dict[str, float]
    gain: float | None = None
    repaired: dict[str, int] = field(default_factory=lambda: {"left": 0, "right": 0})
    d_right: np.ndarray | None = None
    left_unscattered: np.ndarray | None = None  # the unscattered direct (scene) signal, exposed as the images are
    right_unscattered: np.ndarray | None = None


def _render_physical(config: GenerateConfig, src: StereoSample, cond: WaterCondition, optics, render_seed: int) -> _Physical:
    """The Mitsuba or analytic render, exposed; in the diffusion mode, only the right view's coverage."""
    from .io import linear_to_srgb8, srgb_to_linear

    t1 = time.perf_counter()
    if config.data_mode == "diffusion":  # the paper's pipeline: text + depth from the clean pair, no physical render
        from .geometry import right_view_disparity

        d_right, _ = right_view_disparity(src.disparity, doffs=src.calibration.doffs)
        return _Physical(None, None, None, None, np.isfinite(d_right),
                         {"name": "none (diffusion mode: generated from text and depth)"}, {}, d_right=d_right)
    left_lin, right_lin = srgb_to_linear(src.left), srgb_to_linear(src.right)
    settings: dict[str, Any] = {"name": config.renderer}
    if config.renderer == "analytic":
        from .render.analytic import render_pair_analytic

        r = render_pair_analytic(left_lin, right_lin, src.disparity, src.calibration, optics, cond.lights,
                                 cond.spot_power, depth_m=cond.depth_m, sun_zenith_deg=cond.sun_zenith_deg,
                                 keep_parts=False, keep_unscattered=True, device=config.device)
        directs = (r.unscattered[0], r.unscattered[1])
        timings = {"render_s": time.perf_counter() - t1}
        settings["model"] = "revised (Akkaynak & Treibitz 2018) with the media.light veil and direct transmission"
        settings.update(r.settings)
    else:
        from .geometry import fill_disparity_holes
        from .render.mitsuba_render import render_pair

        r = render_pair(left_lin, fill_disparity_holes(src.disparity), src.calibration, optics,
                        lights=cond.lights, sun_zenith_deg=cond.sun_zenith_deg, spot_power=cond.spot_power,
                        spp=config.spp, seed=render_seed, denoise=config.denoise, depth_m=cond.depth_m,
                        veil=config.veil, right_linear=right_lin)
        timings = {f"render_{k}": float(v) for k, v in r.timings.items()}
        settings.update(r.settings)
        settings.pop("renderer", None)
        directs = (r.left_unscattered, r.right_unscattered)
    # The render's own arrays, exposed in place (a large pair keeps no second copy of each view).
    left, right = (x if x.flags.writeable else x.copy() for x in (r.left_linear, r.right_linear))
    right_valid = r.right_valid
    del r, left_lin, right_lin
    repaired = {"left": int(np.count_nonzero(~np.isfinite(left).all(axis=2))),
                "right": int(np.count_nonzero(~np.isfinite(right).all(axis=2)))}
    for x in (left, right):
        np.nan_to_num(x, copy=False)
    gain = _exposure_gain(config, left)
    left *= gain
    right *= gain
    left_x, right_x = left.astype(np.float32, copy=False), right.astype(np.float32, copy=False)
    del left, right
    exposed = []
    for x in directs:
        x = np.nan_to_num(np.asarray(x, dtype=np.float32))
        x *= gain
        exposed.append(x)
    # The display images are the 8-bit codes written (left.png, right.png), as floats k / 255.
    left_s, right_s = (as_float(linear_to_srgb8(x)) for x in (left_x, right_x))
    return _Physical(left_s, right_s, left_x, right_x, right_valid, settings, timings, gain, repaired,
                     left_unscattered=exposed[0], right_unscattered=exposed[1])


def _refine(config: GenerateConfig, item: PlannedSample, src: StereoSample, cond: WaterCondition, phys: _Physical,
            measure) -> tuple[Any, Any]:
    """The diffusion refinement (with --max-break-px retries); returns (the kept result, its LR measure)."""
    from .geometry import right_view_disparity

    d_right = phys.d_right
    if d_right is None:
        d_right, _ = right_view_disparity(src.disparity, doffs=src.calibration.doffs)
    prompt = cond.prompt_text or f"underwater scene in Jerlov {cond.water_type} water, {cond.depth_m:g} m deep"
    base = (phys.left_s, phys.right_s) if config.data_mode == "hybrid" else (src.left, src.right)
    attempts, best = [], None
    for attempt in range(config.max_attempts if config.max_break_px is not None else 1):
        seed = int(np.random.default_rng([config.seed, item.base_index, 0xD1, attempt]).integers(0, 2**31 - 1))
        out = _refiner(config).refine(base[0], base[1], src.disparity, d_right, prompt, seed)
        lr = measure(out.left, out.right)
        attempts.append({"seed": seed, "break_px": lr.break_px, "warp_error": lr.warp_error})
        phys.timings["refine_s"] = phys.timings.get("refine_s", 0.0) + out.seconds
        if best is None or lr.break_px < best[1].break_px:
            best = (out, lr)
        if config.max_break_px is None or lr.break_px <= config.max_break_px:
            break
    best[0].info.update(prompt=prompt, attempts=attempts, max_break_px=config.max_break_px,
                        max_break_px_met=None if config.max_break_px is None
                        else bool(best[1].break_px <= config.max_break_px))
    return best


def _observability(config: GenerateConfig, phys: _Physical, disp: np.ndarray, valid: np.ndarray):
    """The sample's observable mask (valid pixels whose direct signal clears the floor in both views) and
    its record; the diffusion mode has no physical render to judge, so its mask is ``valid``."""
    from .render.observability import DEFAULT_MARGIN, CameraNoise, pair_observable, record, view_observable

    noise = CameraNoise()
    margin = DEFAULT_MARGIN if config.observable_margin is None else config.observable_margin
    if phys.left_unscattered is None:
        rec = record(valid, valid, margin, noise, "none (diffusion mode: no physical render); the mask is valid.png")
        rec["fraction"] = None
        return valid, rec
    maps = [view_observable(total, direct, margin, noise)
            for total, direct in ((phys.left_x, phys.left_unscattered), (phys.right_x, phys.right_unscattered))]
    phys.left_unscattered = phys.right_unscattered = None
    observable = pair_observable(valid, disp, *maps)
    how = "the unscattered direct signal J exp(-c r) of the render's surfaces and ranges"
    if config.data_mode == "hybrid":
        how += "; of the physical pair the refiner started from"
    return observable, record(observable, valid, margin, noise, how)


def _encode(images: dict[str, tuple[Any, np.ndarray]]) -> dict[str, bytes]:
    """Each file's bytes: ``{name: (writer, array)}`` written through a private temporary folder."""
    import tempfile

    from concurrent.futures import ThreadPoolExecutor

    with tempfile.TemporaryDirectory(prefix="aquastereo-") as tmp:
        def encoded(name: str) -> bytes:
            write, array = images[name]
            path = Path(tmp) / name
            write(path, array)
            return path.read_bytes()

        # In threads (zlib and OpenEXR release the GIL); each file's bytes are those of a serial write.
        workers = max(1, min(len(images), os.cpu_count() or 1, 4))
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="aquastereo-encode") as pool:
            return dict(zip(images, pool.map(encoded, images)))


def render_sample(config: GenerateConfig, item: PlannedSample, source: StereoSample) -> tuple[dict[str, bytes], dict[str, Any], dict[str, float]]:
    """Render one planned sample: its files' bytes, its meta record and its timings (no store is touched).

    Its steps are reported (:mod:`aquastereo.stage`) as ``"ID: step"``.
    """
    from .stage import prefixed, report

    with prefixed(item.id):
        report(f"rendering ({config.renderer})")
        return _render_sample(config, item, source)


def placed_pair(config: GenerateConfig, item: PlannedSample, source: StereoSample) -> tuple[StereoSample, dict]:
    """The source pair as rendered: resized by ``--scale`` and put at its range (:mod:`.sources.scale`),
    with the scale's record."""
    src = resize_sample(source, config.scale)
    water = _resolve_quietly(item.scale_condition or item.condition)
    factor, scale_record = scene_scale(config.scene_policy(), src, item.scale_draw, float(np.min(water.c)))
    return rescale_range(src, factor), scale_record


def _render_sample(config: GenerateConfig, item: PlannedSample, source: StereoSample):
    from .geometry import lr_consistency, seen_by_both
    from .stage import report
    from .io import srgb_to_linear, write_exr, write_mask, write_pfm, write_png
    from .io.images import to_uint8

    t0 = time.perf_counter()
    cond = item.condition
    optics = _resolve_quietly(cond)
    src, scale_record = placed_pair(config, item, source)
    render_seed = int(np.random.default_rng([config.seed, item.base_index, 0x5E]).integers(0, 2**31 - 1))
    phys = _render_physical(config, src, cond, optics, render_seed)
    # Left pixels with ground truth that the right camera sees: not occluded, landing on a covered right pixel.
    disp = src.disparity
    valid = seen_by_both(disp, phys.right_valid)
    if not valid.any():
        raise InputError(f"source pair {item.source_index} ({src.id}): no pixel is seen by both views; "
                         "check its disparity and calibration")

    def measure(a, b):  # on the 8-bit images that are written, so `check` reproduces it exactly
        return lr_consistency(to_uint8(a) / np.float32(255), to_uint8(b) / np.float32(255), disp, valid)

    left_s, right_s, left_x, right_x = phys.left_s, phys.right_s, phys.left_x, phys.right_x
    refined = physical_lr = None
    if config.refine is not None:
        refined, lr = _refine(config, item, src, cond, phys, measure)
        left_s, right_s = refined.left, refined.right
        left_x, right_x = srgb_to_linear(left_s), srgb_to_linear(right_s)
        if config.data_mode == "hybrid":
            physical_lr = measure(phys.left_s, phys.right_s).to_dict()
    else:
        lr = measure(left_s, right_s)
    observable, observability = _observability(config, phys, disp, valid)
    images = {"left.png": (write_png, left_s), "right.png": (write_png, right_s),
              "left.exr": (write_exr, left_x), "right.exr": (write_exr, right_x),
              "clean_left.png": (write_png, src.left), "clean_right.png": (write_png, src.right),
              "disparity.pfm": (write_pfm, disp), "valid.png": (write_mask, valid),
              "observable.png": (write_mask, observable)}
    if physical_lr is not None:  # the physical pair the hybrid refiner started from
        images.update({"physical_left.png": (write_png, phys.left_s), "physical_right.png": (write_png, phys.right_s)})
    report("encoding and checksums")
    files = _encode(images)
    meta = {
        "id": item.id,
        "source": {"spec": config.source, "reference": f"{src.source}#{src.id}", "index": item.source_index,
                   **{k: src.meta[k] for k in ("gt_masked", "pseudo_gt") if src.meta.get(k)}},
        "seed": {"seed": config.seed, "base_index": item.base_index, "condition_rng": [config.seed, item.base_index, 0xC0],
                 "render_rng": [config.seed, item.base_index, 0x5E], "render_seed": render_seed},
        "base_index": item.base_index,
        "sweep": {k: v for k, v in item.sweep},
        "size": [src.height, src.width],
        "scale": config.scale,
        "calibration": src.calibration.to_dict(),
        "scene_scale": scale_record,
        "ndisp": src.meta.get("ndisp"),
        "condition": cond.to_dict(),
        "optics": optics.to_dict(),
        "renderer": phys.settings,
        "exposure_gain": phys.gain,
        "repaired_pixels": {"non_finite_set_to_0": phys.repaired},
        "encodings": {"left.png": "sRGB 8-bit", "left.exr": "linear float32, exposure applied",
                      "disparity.pfm": "left disparity px, NaN invalid, x_right = x_left - d",
                      "valid.png": "255 = ground truth seen by both views",
                      "observable.png": "255 = valid and its direct signal clears the camera's floor in both views"},
        "observability": observability,
        "lr_consistency": lr.to_dict(),
        "data_mode": config.data_mode,
        **({"refiner": refined.info} if refined is not None else {}),
        **({"physical_lr_consistency": physical_lr} if physical_lr is not None else {}),
        "stats": {"disparity_min": float(np.nanmin(disp)), "disparity_max": float(np.nanmax(disp)),
                  "valid_fraction": float(valid.mean()), "observable_fraction": observability["fraction"],
                  "left_mean_srgb": [float(v) for v in left_s.mean(axis=(0, 1))]},
    }
    timings = dict(phys.timings, total_s=time.perf_counter() - t0)
    return files, meta, {k: round(float(v), 4) for k, v in timings.items()}


# --- executors: where samples are rendered ---------------------------------------------------
#
# The driver (the `generate` process) claims each sample in the store, hands it to an executor,
# and commits what comes back. Executors only compute: they return the files' bytes, so a Ray
# worker on another machine needs no access to the dataset's file system. At most `capacity`
# samples are claimed and in flight at once: nothing is queued that an interrupt would have to
# wait for, and other writers on the same store find the rest unclaimed.

_refiners: dict[tuple, Any] = {}


def _refiner(config: GenerateConfig):
    """The diffusion refiner of this process (weights loaded once)."""
    key = (config.sd, config.sd_config, config.controlnet, config.controlnet_config, config.device,
           config.refine_settings())
    if key not in _refiners:
        from .diffusion.refiner import Refiner
        from .diffusion.weights import load_components

        comps = load_components(config.sd, config.controlnet, config.sd_config, config.controlnet_config, config.device)
        _refiners.clear()
        _refiners[key] = Refiner(comps, config.refine_settings(), config.device)
    return _refiners[key]


# Worker processes keep their source open between samples.
_worker_source: dict[str, Any] = {}


def make_labeler(spec: str):
    """The pseudo-ground-truth labeler for ``--pseudo-gt METHOD`` (a checkpoint file or sgbm[:options])."""
    import hashlib
    from types import SimpleNamespace

    from .sources.pseudo import PseudoLabeler
    from .stereo.methods import open_method

    method = open_method(spec)

    def predict(left, right, ndisp):
        pair = SimpleNamespace(left=left, right=right, meta={"ndisp": ndisp} if ndisp else {}, id="pseudo-gt")
        return method.predict(pair).disparity

    record: dict[str, Any] = {"method": method.name, "settings": method.to_dict()}
    path = Path(spec).expanduser()
    if path.is_file():
        record["checkpoint"] = str(path)
        record["checkpoint_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return PseudoLabeler(predict, record)


def open_config_source(config: GenerateConfig):
    labeler = make_labeler(config.pseudo_gt) if config.pseudo_gt else None
    return open_source(config.source, config.seed, labeler=labeler)


def _work(config: GenerateConfig, item: PlannedSample):
    """Render one sample in a worker (pool process or Ray task), one thread, source kept open."""
    import torch

    torch.set_num_threads(1)
    key = (config.source, config.seed, config.pseudo_gt)
    if _worker_source.get("key") != key:
        _worker_source.update(key=key, source=open_config_source(config))
    return render_sample(config, item, _worker_source["source"].get(item.source_index))


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:  # the driver died (reparented): stop rendering for nobody
            os._exit(1)
        time.sleep(0.5)


def _pool_worker_init(parent: int) -> None:
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle: it terminates us
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


class _InlineExecutor:
    """Render in this process, one sample at a time."""

    name = "inline"

    def __init__(self, config: GenerateConfig, source) -> None:
        self.config, self.source, self.capacity = config, source, 1

    def submit(self, item: PlannedSample) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(render_sample(self.config, item, self.source.get(item.source_index)))
        except InputError as exc:
            fut.set_exception(exc)
        return fut

    def ahead(self, item: PlannedSample) -> None:
        """Start building the light model of ``item``, the sample rendered next, in a background thread:
        the light model is NumPy and the renders leave the second core idle, so the two overlap."""
        cfg, cond = self.config, item.condition
        if cfg.data_mode == "diffusion" or (cfg.renderer != "analytic" and "sun" not in cond.lights):
            return
        from .media.light import prefetch_light

        prefetch_light(_resolve_quietly(cond), cond.depth_m, cond.sun_zenith_deg)

    def close(self, cancel: bool = False) -> None:
        pass


class _PoolExecutor:
    """Local worker processes (spawned; they ignore SIGINT and exit when the driver dies)."""

    name = "local"

    def __init__(self, config: GenerateConfig, todo: int) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.config = config
        self.capacity = max(1, min(config.workers, todo))
        self.pool = ProcessPoolExecutor(self.capacity, mp_context=mp.get_context("spawn"),
                                        initializer=_pool_worker_init, initargs=(os.getpid(),))

    def submit(self, item: PlannedSample) -> Future:
        return self.pool.submit(_work, self.config, item)

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for proc in list(getattr(self.pool, "_processes", {}).values()):
                proc.terminate()  # running renders are abandoned; their claims die with this process
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


def _check_ray_address(address: str) -> None:
    import socket

    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray-address must be HOST:PORT (or ray://HOST:PORT, or auto), got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise InputError(f"no Ray cluster answers at {address} ({exc.strerror or exc}); "
                         "start one with 'ray start --head' or drop --ray-address for a local one") from None


class _RayExecutor:
    """Samples as Ray tasks: one CPU each, retried by Ray when a worker or node is lost."""

    name = "ray"
    MAX_RETRIES = 3

    def __init__(self, config: GenerateConfig, ray_address: str | None) -> None:
        import ray

        self.ray = ray
        self.started_here = not ray.is_initialized()
        if self.started_here:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "logging_level": "ERROR", "configure_logging": True}
            if ray_address:
                kwargs["address"] = ray_address
            else:  # a local cluster of --workers CPUs
                kwargs["num_cpus"] = config.workers
            try:
                ray.init(**kwargs)
            except Exception as exc:  # noqa: BLE001 - Ray raises bare Exceptions (e.g. a node timed out at start-up)
                where = f"the Ray cluster at {ray_address}" if ray_address else "a local Ray node"
                first = (str(exc).splitlines() or [type(exc).__name__])[0]
                raise InputError(f"could not start {where}: {first}; nothing was rendered: try again, or use "
                                 "--executor local") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.capacity = max(1, cpus if ray_address else config.workers)
        self.config = config
        self.remote = ray.remote(num_cpus=1, max_retries=self.MAX_RETRIES)(_work)
        self.refs: list[Any] = []

    def submit(self, item: PlannedSample) -> Future:
        ref = self.remote.remote(self.config, item)
        self.refs.append(ref)
        fut = ref.future()
        fut.add_done_callback(lambda _f, r=ref: self.refs.remove(r) if r in self.refs else None)
        return fut

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for ref in list(self.refs):
                try:
                    self.ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 - a task that has just finished cannot be cancelled
                    pass
        if self.started_here:
            self.ray.shutdown()


def make_executor(config: GenerateConfig, source, todo: int, ray_address: str | None = None):
    if config.executor == "ray":
        return _RayExecutor(config, ray_address)
    if config.workers == 1:
        return _InlineExecutor(config, source)
    return _PoolExecutor(config, todo)


# --- the run -------------------------------------------------------------------------------


def _check_sea_surface(first: StereoSample, items: list["PlannedSample"]) -> None:
    """A path-traced veil needs the scene under the sea surface: check the first pair before writing anything."""
    from .geometry import fill_disparity_holes
    from .render.mesh import disparity_to_mesh
    from .render.mitsuba_render import surface_y

    # the mesh render_pair builds (its skirt can reach higher than the bare sheet)
    mesh = disparity_to_mesh(fill_disparity_holes(first.disparity), first.calibration, skirt=True)
    surface_y(mesh, min(it.condition.depth_m for it in items if it.source_index == 0))


def _precheck_source(source, items: list[PlannedSample]) -> None:
    """Refuse a bad source before anything is written: every pair the plan uses is checked (cheaply)."""
    used = sorted({it.source_index for it in items})
    if source.size is None:
        return
    first = source.get(used[0])  # the first pair in full
    disp = first.disparity
    xs = np.broadcast_to(np.arange(disp.shape[1], dtype=np.float32), disp.shape)
    known = np.isfinite(disp)
    if not np.any(xs[known] - disp[known] >= -0.5):
        raise InputError(f"source pair {used[0]} ({first.id}): no pixel lands inside the right image "
                         f"(disparity up to {float(np.nanmax(disp)):.0f} px on a {disp.shape[1]} px wide image)")
    for index in used[1:]:
        source.check(index)


def _drive(store: DatasetStore, items: list[PlannedSample], executor, bar, progress: bool) -> int:
    """Claim, render and commit until every planned sample is complete. Returns how many this run rendered."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pending = [it for it in items if it.id not in store.completed_ids()]
    pending.reverse()  # pop() takes them in plan order
    inflight: dict[Future, tuple[PlannedSample, Any]] = {}
    busy: list[PlannedSample] = []
    rendered, waiting_said, failure = 0, False, None
    try:
        while pending or inflight or busy:
            while pending and len(inflight) < executor.capacity and failure is None:
                item = pending.pop()
                try:
                    state, claim = store.claim(item.id)
                except OSError as exc:
                    raise InputError(f"cannot claim sample {item.id} in {store.root}: {exc.strerror or exc}") from None
                if state is ClaimState.DONE:
                    bar.update()
                elif state is ClaimState.BUSY:
                    busy.append(item)
                else:
                    if pending and hasattr(executor, "ahead"):
                        executor.ahead(pending[-1])  # the next one's light model, while this one renders
                    inflight[executor.submit(item)] = (item, claim)
            if not inflight:
                if failure is not None:
                    break
                if busy:  # others are rendering these: wait, and take over any whose holder dies
                    if progress and not waiting_said:
                        bar.write(f"waiting for {len(busy)} samples that another process is rendering")
                        waiting_said = True
                    time.sleep(0.5)
                    pending.extend(reversed(busy))
                    busy.clear()
                continue
            done, _ = wait(list(inflight), timeout=1.0, return_when=FIRST_COMPLETED)
            for fut in done:
                item, claim = inflight.pop(fut)
                try:
                    files, meta, timings = fut.result()
                except InputError as exc:
                    store.release(claim)
                    failure = failure or exc
                    continue
                except Exception as exc:  # noqa: BLE001 - a lost worker (killed, out of memory)
                    store.release(claim)
                    name = type(exc).__name__
                    if name in ("BrokenProcessPool", "WorkerCrashedError", "NodeDiedError", "TaskCancelledError"):
                        raise RunError(f"a worker died while rendering sample {item.id} ({name}); what finished is "
                                       "kept: rerun the same command to resume") from None
                    raise
                try:
                    store.commit(claim, files, meta, {"timings": timings})
                except OSError as exc:
                    raise InputError(f"cannot write sample {item.id} to {store.root}: {exc.strerror or exc}") from None
                rendered += 1
                bar.update()
    finally:
        for _item, claim in inflight.values():
            store.release(claim)
    if failure is not None:
        raise InputError(f"{str(failure).splitlines()[0]} (the samples already complete are kept; "
                         "fix the source and rerun the same command)")
    return rendered


def run_generate(config: GenerateConfig, progress: bool = True) -> DatasetStore:
    """Run the main job: plan, render what the store lacks (with other writers), write the contact sheet."""
    from tqdm import tqdm

    from .io.contact_sheet import write_contact_sheet
    from .stage import listening

    source = open_config_source(config)
    items = plan(config, source.size)
    _refuse_idle_sweeps(config, items)
    _precheck_source(source, items)
    if config.veil == "volumetric" and source.size is not None:
        _check_sea_surface(source.get(0), items)
    ray_address = config.ray_address
    if config.executor == "ray":
        _require_ray()
        if ray_address:
            _check_ray_address(ray_address)
    cpus = os.cpu_count() or 1
    if config.workers > cpus and progress:
        print(f"warning: --workers {config.workers} is more than the {cpus} CPUs here; "
              "each worker holds its own renderer (about 1 GB)", file=sys.stderr)
    info = {"command": config.command, "config": dataclasses.asdict(config), "packages": package_versions(),
            "num_samples": len(items)}
    store = DatasetStore.open(config.out, config.identity(), info)
    if progress:
        _announce_provenance(items)
        for line in held_by_prompt(config, items):
            print(line, file=sys.stderr)
        if config.refine is not None:
            from .diffusion.weights import is_random

            if any(is_random(Path(p).expanduser()) for p in (config.sd, config.controlnet)):
                print("warning: --sd/--controlnet hold RANDOM weights (aquastereo.diffusion.tiny): the refined "
                      "images show that the pipeline runs, not what it makes with trained weights", file=sys.stderr)
    _set_aside_damage(store, {it.id for it in items}, config.verify, progress)
    done = store.completed_ids() & {it.id for it in items}
    todo = len(items) - len(done)
    if store.read_only:
        if todo:
            raise InputError(f"{store.root} is on a read-only file system and lacks {todo} of the {len(items)} "
                             "planned samples: mount it writable, or give another --out")
        if progress:
            print(f"{len(items)} samples complete in {store.root} (read-only: nothing to write)", file=sys.stderr)
            _report_observability(store, {it.id for it in items})
        return store
    if done and progress:
        print(f"resuming: {len(done)} samples already complete, {todo} to go", file=sys.stderr)
    executor = make_executor(config, source, todo, ray_address) if todo else None  # a failed start: one line
    bar = tqdm(total=len(items), initial=len(done), desc="generate", unit="pair", disable=not progress,
               file=sys.stderr)
    rendered = 0
    try:
        if executor is not None:
            # Steps within a sample show beside the bar (samples rendered in this process only).
            with listening(lambda step: bar.set_postfix_str(step, refresh=True)):
                rendered = _drive(store, items, executor, bar, progress)
            bar.set_postfix_str("")
    except BaseException:
        if executor is not None:
            executor.close(cancel=True)
        raise
    finally:
        bar.close()  # the bar's line ends before any message that follows
    if executor is not None:
        executor.close()
    try:
        write_contact_sheet(store.root)
    except OSError as exc:
        raise InputError(f"cannot write the contact sheet in {store.root}: {exc.strerror or exc}") from None
    if progress:
        print(f"{len(items)} samples complete in {store.root}, {rendered} rendered by this run "
              f"(contact sheet: {store.root / 'contact_sheet.png'})", file=sys.stderr)
        _report_observability(store, {it.id for it in items})
    return store


def _report_observability(store: DatasetStore, ids: set[str]) -> None:
    """Print the set's observable fraction; warn in one line when it is below WARN_BELOW."""
    from .check import observability_summary, observability_text
    from .io.store import read_manifest
    from .render.observability import WARN_BELOW

    summary = observability_summary([line for line in read_manifest(store.root) if line["id"] in ids])
    print(f"observable: {observability_text(summary)}", file=sys.stderr)
    if summary.get("samples_judged") and summary["pooled_fraction"] < WARN_BELOW:
        print(f"warning: only {100 * summary['pooled_fraction']:.0f} % of the pixels with ground truth show their "
              f"scene above the camera's floor (< {100 * WARN_BELOW:.0f} %): the water hides most of it; "
              "bring the scene nearer (--range-m, --visibility) or use clearer water", file=sys.stderr)


def _set_aside_damage(store: DatasetStore, ids: set[str], verify: bool, progress: bool) -> None:
    """Before resuming, check what the planned samples' lines list (sizes; sha256 with --verify): damaged
    samples are moved to .damaged/ (nothing deleted) and rendered again, said in one line."""
    from .io.store import DAMAGED, damaged_samples, read_manifest

    damaged = damaged_samples(store.root, [line for line in read_manifest(store.root) if line["id"] in ids], verify)
    if not damaged:
        return
    if store.read_only:
        first = sorted(damaged)[0]
        raise InputError(f"{store.root} is on a read-only file system and {len(damaged)} of its samples are "
                         f"damaged ({first}: {damaged[first]}): mount it writable to set them aside and render "
                         "them again")
    try:
        store.set_aside(damaged)
    except OSError as exc:
        raise InputError(f"cannot move damaged samples aside in {store.root}: {exc.strerror or exc}") from None
    if progress:
        first = sorted(damaged)[0]
        print(f"{len(damaged)} damaged sample{'s' if len(damaged) > 1 else ''} ({first}: {damaged[first]}"
              f"{', ...' if len(damaged) > 1 else ''}) moved to {store.root / DAMAGED}; rendering again",
              file=sys.stderr)


def _require_ray() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        raise InputError("--executor ray needs Ray: pip install -e '.[ray]' (or pip install 'ray>=2.9')") from None
