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
import platform
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .geometry import lr_consistency, seen_by_both
from .io.images import to_uint8
from .io import linear_to_srgb, srgb_to_linear, write_exr, write_mask, write_pfm, write_png
from .io.store import DatasetStore
from .media import WaterCondition, apply_sweep, get_prompt, parse_sweep, random_prompt, resolve_optics, sample_condition
from .sample import StereoSample
from .sources import open_source, resize_sample

DEFAULT_NUM = 4
DEFAULT_SPP = {"mitsuba": 16, "analytic": 1}


@dataclass
class GenerateConfig:
    """Everything that defines a generate run; saved, resolved, in dataset.json."""

    out: str
    source: str = "middlebury-motorcycle"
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
    command: list[str] = field(default_factory=list)

    @classmethod
    def from_args(cls, args, argv: list[str] | None = None) -> "GenerateConfig":
        water, prompt = args.water, args.prompt
        iops = _read_iops(args.iops) if args.iops else None
        if iops is not None:
            if water is not None or prompt is not None:
                raise InputError("--iops gives the water itself; drop --water/--prompt")
            water = "custom"
        elif water is None and prompt is None:
            prompt = "random"
        cfg = cls(
            out=args.out, source=args.source, num=DEFAULT_NUM if args.num is None else args.num,
            seed=args.seed, scale=1.0 if args.scale is None else args.scale, water=water, prompt=prompt,
            depth_m=args.depth_m, turbidity=args.turbidity, lights=args.lights, g=args.g,
            iop_source=args.iop_source, iops=iops, sweeps=list(args.sweep),
            renderer=args.renderer, spp=DEFAULT_SPP[args.renderer] if args.spp is None else args.spp,
            denoise=not args.no_denoise, veil=getattr(args, "veil", "table"), exposure=args.exposure,
            workers=args.workers,
            command=list(argv or []),
        )
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.num < 1:
            raise InputError(f"--num must be at least 1, got {self.num}")
        if self.spp < 1:
            raise InputError(f"--spp must be at least 1, got {self.spp}")
        if self.workers < 1:
            raise InputError(f"--workers must be at least 1, got {self.workers}")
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
        self.base_condition()  # validates water type, depth, turbidity, lights
        self.sweep_grid()  # validates sweep params and values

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
        names = {"water": "water_type", "depth_m": "depth_m", "turbidity": "turbidity", "lights": "lights",
                 "g": "g", "iop_source": "iop_source", "iops": "custom_iops"}
        return {field_: getattr(base, field_) for flag, field_ in names.items() if getattr(self, flag) is not None}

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
        for key in ("out", "num", "workers", "command"):
            d.pop(key)
        return d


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

    @property
    def id(self) -> str:
        return f"{self.index:06d}"


def plan(config: GenerateConfig, source_size: int | None) -> list[PlannedSample]:
    """The full list of samples, deterministic in the config."""
    grid = config.sweep_grid()
    explicit = config.explicit()
    base = config.base_condition()
    out = []
    for i in range(config.num):
        rng = np.random.default_rng([config.seed, i, 0xC0])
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
            out.append(PlannedSample(len(out), i, src, combo, c))
    return out


def package_versions() -> dict[str, str]:
    names = ["aquastereo", "numpy", "torch", "mitsuba", "drjit", "jerlov", "colour-science", "trimesh",
             "kornia", "OpenEXR", "opencv-python-headless", "scikit-image", "pyoidn"]
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _exposure_gain(config: GenerateConfig, left: np.ndarray) -> float:
    """'auto': the gain that puts the left view's 99.5th percentile of max-channel radiance at 0.9."""
    if config.exposure != "auto":
        return float(config.exposure)
    peak = float(np.percentile(np.nan_to_num(left).max(axis=2), 99.5))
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


def render_sample(config: GenerateConfig, item: PlannedSample, source: StereoSample, root: Path) -> dict[str, Any]:
    """Render one planned sample into the store's partial folder and commit it. Returns its manifest line."""
    import torch

    torch.set_num_threads(1 if config.workers > 1 else torch.get_num_threads())
    t0 = time.perf_counter()
    src = resize_sample(source, config.scale)
    cond = item.condition
    optics = _resolve_quietly(cond)
    left_lin_clean = srgb_to_linear(src.left)
    right_lin_clean = srgb_to_linear(src.right)
    render_seed = int(np.random.default_rng([config.seed, item.base_index, 0x5E]).integers(0, 2**31 - 1))
    t1 = time.perf_counter()
    settings: dict[str, Any] = {"name": config.renderer}
    if config.renderer == "analytic":
        from .render.analytic import render_pair_analytic

        r = render_pair_analytic(left_lin_clean, right_lin_clean, src.disparity, src.calibration, optics,
                                 cond.lights, cond.spot_power, depth_m=cond.depth_m,
                                 sun_zenith_deg=cond.sun_zenith_deg)
        left, right, right_valid = r.left_linear, r.right_linear, r.right_valid
        timings = {"render_s": time.perf_counter() - t1}
        settings["model"] = "revised (Akkaynak & Treibitz 2018) with the media.light veil and direct transmission"
        settings.update(r.settings)
    else:
        from .geometry import fill_disparity_holes
        from .render.mitsuba_render import render_pair

        r = render_pair(left_lin_clean, fill_disparity_holes(src.disparity), src.calibration, optics,
                        lights=cond.lights, sun_zenith_deg=cond.sun_zenith_deg, spot_power=cond.spot_power,
                        spp=config.spp, seed=render_seed, denoise=config.denoise, depth_m=cond.depth_m,
                        veil=config.veil)
        left, right, right_valid = r.left_linear, r.right_linear, r.right_valid
        timings = {f"render_{k}": float(v) for k, v in r.timings.items()}
        settings.update(r.settings)
        settings.pop("renderer", None)
    gain = _exposure_gain(config, left)
    left_x, right_x = (np.nan_to_num(left) * gain).astype(np.float32), (np.nan_to_num(right) * gain).astype(np.float32)
    left_s, right_s = linear_to_srgb(left_x), linear_to_srgb(right_x)

    # Left pixels with ground truth that the right camera sees: not occluded, landing on a covered right pixel.
    disp = src.disparity
    valid = seen_by_both(disp, right_valid)
    # Measured on the 8-bit images that are written, so `check` reproduces it exactly.
    lr = lr_consistency(to_uint8(left_s) / np.float32(255), to_uint8(right_s) / np.float32(255), disp, valid)

    store_partial = DatasetStore.partial_dir(root, item.id)
    write_png(store_partial / "left.png", left_s)
    write_png(store_partial / "right.png", right_s)
    write_exr(store_partial / "left.exr", left_x)
    write_exr(store_partial / "right.exr", right_x)
    write_png(store_partial / "clean_left.png", src.left)
    write_png(store_partial / "clean_right.png", src.right)
    write_pfm(store_partial / "disparity.pfm", disp)
    write_mask(store_partial / "valid.png", valid)
    meta = {
        "id": item.id,
        "source": {"spec": config.source, "reference": f"{src.source}#{src.id}", "index": item.source_index},
        "seed": [config.seed, item.index],
        "base_index": item.base_index,
        "sweep": {k: v for k, v in item.sweep},
        "size": [src.height, src.width],
        "scale": config.scale,
        "calibration": src.calibration.to_dict(),
        "ndisp": src.meta.get("ndisp"),
        "condition": cond.to_dict(),
        "optics": optics.to_dict(),
        "renderer": settings,
        "exposure_gain": gain,
        "encodings": {"left.png": "sRGB 8-bit", "left.exr": "linear float32, exposure applied",
                      "disparity.pfm": "left disparity px, NaN invalid, x_right = x_left - d",
                      "valid.png": "255 = ground truth seen by both views"},
        "lr_consistency": lr.to_dict(),
        "stats": {"disparity_min": float(np.nanmin(disp)), "disparity_max": float(np.nanmax(disp)),
                  "valid_fraction": float(valid.mean()), "left_mean_srgb": [float(v) for v in left_s.mean(axis=(0, 1))]},
    }
    (store_partial / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    timings["total_s"] = time.perf_counter() - t0
    record = {k: meta[k] for k in ("source", "seed", "calibration", "ndisp", "condition", "optics", "renderer",
                                   "lr_consistency")}
    record["timings"] = {k: round(float(v), 4) for k, v in timings.items()}
    return DatasetStore.finalise(root, item.id, record)


# Worker processes keep their source open between samples.
_worker_source: dict[str, Any] = {}


def _work(config: GenerateConfig, item: PlannedSample, root: str) -> dict[str, Any]:
    key = (config.source, config.seed)
    if _worker_source.get("key") != key:
        _worker_source.update(key=key, source=open_source(config.source, config.seed))
    return render_sample(config, item, _worker_source["source"].get(item.source_index), Path(root))


def _check_sea_surface(first: StereoSample, items: list["PlannedSample"]) -> None:
    """A path-traced veil needs the scene under the sea surface: check the first pair before writing anything."""
    from .geometry import fill_disparity_holes
    from .render.mesh import disparity_to_mesh
    from .render.mitsuba_render import surface_y

    mesh = disparity_to_mesh(fill_disparity_holes(first.disparity), first.calibration)
    surface_y(mesh, min(it.condition.depth_m for it in items if it.source_index == 0))


def run_generate(config: GenerateConfig, progress: bool = True) -> DatasetStore:
    """Run the main job: plan, render what the store lacks, write the contact sheet."""
    from tqdm import tqdm

    from .io.contact_sheet import write_contact_sheet

    source = open_source(config.source, config.seed)
    first = source.get(0) if source.size is not None else None  # fail early on unreadable source files
    items = plan(config, source.size)
    if config.veil == "volumetric" and first is not None:
        _check_sea_surface(first, items)
    info = {"command": config.command, "config": dataclasses.asdict(config), "packages": package_versions(),
            "num_samples": len(items)}
    store = DatasetStore.open(config.out, config.identity(), info)
    if progress:
        _announce_provenance(items)
    done = store.completed_ids()
    todo = [it for it in items if it.id not in done]
    if done and progress:
        print(f"resuming: {len(done)} samples already complete, {len(todo)} to go", file=sys.stderr)
    bar = tqdm(total=len(items), initial=len(items) - len(todo), desc="generate", unit="pair",
               disable=not progress, file=sys.stderr)
    if config.workers == 1:
        for it in todo:
            store.append(render_sample(config, it, source.get(it.source_index), store.root))
            bar.update()
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(config.workers, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(_work, config, it, str(store.root)) for it in todo]
            for fut in futures:  # appended in plan order, so the manifest's order is deterministic
                store.append(fut.result())
                bar.update()
    bar.close()
    write_contact_sheet(store.root)
    if progress:
        print(f"wrote {len(items)} samples to {store.root} (contact sheet: {store.root / 'contact_sheet.png'})",
              file=sys.stderr)
    return store
