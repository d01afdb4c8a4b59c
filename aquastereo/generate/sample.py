"""One sample: the physical render, the optional diffusion refinement, the observable mask, the files'
bytes and the record (no store is touched)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..media import WaterCondition
from ..sample import StereoSample, as_float
from ..sources import resize_sample
from ..sources.scale import rescale_range, scene_scale
from .config import GenerateConfig
from .plan import PlannedSample, _resolve_quietly


def _exposure_gain(config: GenerateConfig, left: np.ndarray) -> float:
    """'auto': the gain that puts the left view's 99.5th percentile of max-channel radiance at 0.9
    (``left`` finite: the caller has set its non-finite values to 0)."""
    if config.exposure != "auto":
        return float(config.exposure)
    peak = float(np.percentile(left.max(axis=2), 99.5))
    return 0.9 / peak if peak > 1e-8 else 1.0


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
    from ..io import linear_to_srgb8, srgb_to_linear

    t1 = time.perf_counter()
    if config.data_mode == "diffusion":  # the paper's pipeline: text + depth from the clean pair, no physical render
        from ..geometry import right_view_disparity

        d_right, _ = right_view_disparity(src.disparity, doffs=src.calibration.doffs)
        return _Physical(None, None, None, None, np.isfinite(d_right),
                         {"name": "none (diffusion mode: generated from text and depth)"}, {}, d_right=d_right)
    left_lin, right_lin = srgb_to_linear(src.left), srgb_to_linear(src.right)
    settings: dict[str, Any] = {"name": config.renderer}
    if config.renderer == "analytic":
        from ..render.analytic import render_pair_analytic

        r = render_pair_analytic(left_lin, right_lin, src.disparity, src.calibration, optics, cond.lights,
                                 cond.spot_power, depth_m=cond.depth_m, sun_zenith_deg=cond.sun_zenith_deg,
                                 keep_parts=False, keep_unscattered=True, device=config.device,
                                 margin=config.margin(), shading=config.shading)
        directs = (r.unscattered[0], r.unscattered[1])
        timings = {"render_s": time.perf_counter() - t1}
        settings["model"] = "revised (Akkaynak & Treibitz 2018) with the media.light veil and direct transmission"
        settings.update(r.settings)
    else:
        from ..geometry import fill_disparity_holes
        from ..render.mitsuba_render import render_pair

        r = render_pair(left_lin, fill_disparity_holes(src.disparity), src.calibration, optics,
                        lights=cond.lights, sun_zenith_deg=cond.sun_zenith_deg, spot_power=cond.spot_power,
                        spp=config.spp, seed=render_seed, denoise=config.denoise, depth_m=cond.depth_m,
                        veil=config.veil, right_linear=right_lin, shading=config.shading, margin=config.margin())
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
    from ..geometry import right_view_disparity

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
    from ..render.observability import DEFAULT_MARGIN, CameraNoise, pair_observable, record, view_observable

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

    Its steps are reported (:mod:`aquastereo.progress`) as ``"ID: step"``.
    """
    from ..progress import prefixed, report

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
    from ..geometry import lr_consistency, seen_by_both
    from ..progress import report
    from ..io import srgb_to_linear, write_exr, write_mask, write_pfm, write_png
    from ..io.images import to_uint8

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


_refiners: dict[tuple, Any] = {}


def _refiner(config: GenerateConfig):
    """The diffusion refiner of this process (weights loaded once)."""
    key = (config.sd, config.sd_config, config.controlnet, config.controlnet_config, config.device,
           config.refiner)
    if key not in _refiners:
        from ..diffusion.refiner import Refiner
        from ..diffusion.weights import load_components

        comps = load_components(config.sd, config.controlnet, config.sd_config, config.controlnet_config, config.device)
        _refiners.clear()
        _refiners[key] = Refiner(comps, config.refiner, config.device)
    return _refiners[key]
