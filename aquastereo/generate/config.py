"""A generate run as data (:class:`GenerateConfig`): from the command line's flags or a mapping, validated
before anything is written."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..diffusion.settings import RefineSettings
from ..errors import InputError
from ..media import WaterCondition, get_prompt, parse_sweep
from ..render.choices import SHADINGS, VEILS
from ..sources.scale import ScenePolicy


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


#: How far the analytic renderer carries each border outwards by default (a share of that side; past
#: it the scene goes on as its outer ring), and the most a run may ask for (each side's share costs FFT
#: area). A wall at 4 m filling 40 x 30 deg in 3C: edge / centre 0.95-0.97, against 0.56 without
#: (benchmarks/results/scene_witness.md).
SCENE_MARGIN, MAX_SCENE_MARGIN = 0.25, 2.0


#: The kinds of the values a run's mapping gives (YAML and the command line hand over text or numbers).
_FIELD_TYPES = {"num": int, "seed": int, "spp": int, "workers": int, "max_attempts": int, "steps": int,
                "epipolar_band": int, "scale": float, "depth_m": float, "turbidity": float, "g": float,
                "max_break_px": float, "observable_margin": float, "scene_margin": float, "strength": float, "guidance": float,
                "out": str, "source": str, "shading": str, "exposure": str, "range_m": str, "visibility": str}


def _refuse_refiner_flags(given: list[str]) -> None:
    """Refiner flags on a run without the refiner: one line naming them (none given: nothing)."""
    if given:
        raise InputError(f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for the diffusion "
                         "refiner, which this command does not run: add --refine diffusion (or drop them)")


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
    refiner: RefineSettings = field(default_factory=RefineSettings)  # the refiner's settings: mode, strength, steps, ...
    device: str = "cpu"
    max_break_px: float | None = None
    max_attempts: int = 3
    range_m: str | None = None  # the scene's median range, LOW:HIGH metres, or "native"
    visibility: str | None = None  # the scene's median range in attenuation lengths, LOW:HIGH
    hold: str = "range"  # what a sweep over water holds: the range, or the visibility
    observable_margin: float | None = None  # None: aquastereo.render.observability.DEFAULT_MARGIN
    scene_margin: float | None = None  # the scene past the frame, a share of each side; None: the renderer's own
    shading: str = "orientation"  # the sun's light at depth on each surface: by its orientation, or "flat"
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
        known = (names | set(DIFFUSION_FLAGS) | {"no_denoise", "sweep", "iops"}) - {"refiner", "command"}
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
            _refuse_refiner_flags(given)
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
        refiner = RefineSettings(**{k: d.pop(k) for k in DIFFUSION_FLAGS if k in d})
        cfg = cls(**d, refiner=refiner, command=list(argv or []))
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
            from ..render.variant import select_variant

            select_variant()  # a forced variant this machine cannot run is refused before anything is written
        self._validate_refine()
        if self.executor not in EXECUTORS:
            raise InputError(f"--executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        if self.ray_address and self.executor != "ray":
            raise InputError("--ray-address names a Ray cluster: it needs --executor ray")
        if self.veil not in VEILS:
            raise InputError(f"--veil must be one of {', '.join(VEILS)}, got {self.veil!r}")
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
        if self.shading not in SHADINGS:
            raise InputError(f"--shading must be one of {', '.join(SHADINGS)}, got {self.shading!r}")
        if self.scene_margin is not None:
            if not (np.isfinite(self.scene_margin) and 0 <= self.scene_margin <= MAX_SCENE_MARGIN):
                raise InputError(f"--scene-margin must lie in 0-{MAX_SCENE_MARGIN:g} (a share of each side), "
                                 f"got {self.scene_margin:g}")
        self.scene_policy()  # validates --range-m, --visibility, --hold
        self.base_condition()  # validates water type, depth, turbidity, lights
        self.sweep_grid()  # validates sweep params and values

    def margin(self) -> float:
        """How far the scene goes on past each border (a share of that side): :data:`SCENE_MARGIN` unless
        set. Mitsuba's mesh then goes on to the horizon (:func:`aquastereo.render.mesh.with_margin`)."""
        return float(self.scene_margin) if self.scene_margin is not None else SCENE_MARGIN

    def scene_policy(self) -> ScenePolicy:
        """How each sample's metric range is chosen (:mod:`aquastereo.sources.scale`)."""
        return ScenePolicy.from_flags(self.range_m, self.visibility, self.hold,
                                      makes_geometry=self.source.startswith("procedural"))

    def _validate_refine(self) -> None:
        if self.refine is None:
            given = [f"--{k.replace('_', '-')}" for k in ("sd", "controlnet", "sd_config", "controlnet_config")
                     if getattr(self, k)]
            given += self.refiner.changed()
            if self.max_break_px is not None:
                given.append("--max-break-px")
            if self.max_attempts != 3:
                given.append("--max-attempts")
            _refuse_refiner_flags(given)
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
        from ..diffusion.weights import check_paths

        self.refiner.validate()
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
        return "cg" if self.refine is None else self.refiner.mode

    def base_condition(self) -> WaterCondition:
        """The condition the flags state; prompt sampling starts from it."""
        changes = {field_: getattr(self, flag) for flag, field_ in CONDITION_FLAGS.items()
                   if getattr(self, flag) is not None}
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
            for key in ("refiner", *REFINE_FLAGS):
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
