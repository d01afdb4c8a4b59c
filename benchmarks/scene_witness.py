"""The scene past the frame, against a witness built from plain Mitsuba dicts.

A uniform wall at 4 m fills a 40 x 30 deg view and emits radiance 1 in every
band (a black, self-lit surface: what reaches the camera is its light, direct
and forward-scattered, and no veil). The witness is Mitsuba's ``volpath``
with the camera inside a homogeneous HG medium of the condition's resolved
a, b and g, written here by hand (no project scene code), for two walls: one
the size of the picture (the scene ends with the frame) and one 400 x 400 m
(the world goes on). The analytic renderer's direct light over J, with
``margin`` 0 / 0.1 / 0.25 / 0.5, and Mitsuba's surface pass (raw, the
project's mesh and estimator), with margin 0 and the default, are set beside both,
all with one wavelength per band (the witness's medium has one coefficient
per band; ``benchmarks/spectral_witness.py`` checks the wavelength integral), at the centre (7 x 7
mean) and in the edge columns (middle third of the rows). Prints a
Markdown table and writes ``benchmarks/results/scene_witness.{json,md}``.

    python benchmarks/scene_witness.py [--spp 1024] [--types II,3C]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import platform
import time
import warnings
from pathlib import Path

import numpy as np
from _machine import write_results

W, H, HFOV_DEG, WALL_Z = 96, 72, 40.0, 4.0
MARGINS = (0.0, 0.1, 0.25, 0.5)


def _witness(optics, half_x: float, half_y: float, spp: int, seed: int) -> np.ndarray:
    import mitsuba as mi

    c = [float(v) for v in optics.c]
    scale = max(c)
    scene = {
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": -1, "rr_depth": 64},
        "water": {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": [v / scale for v in c]},
                  "albedo": {"type": "rgb", "value": [float(v) for v in optics.albedo]},
                  "phase": {"type": "hg", "g": float(optics.g)}, "scale": scale},
        "camera": {"type": "perspective", "fov": HFOV_DEG, "fov_axis": "x",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
                   "medium": {"type": "ref", "id": "water"},
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp, "seed": seed}},
        "wall": {"type": "rectangle",
                 # rectangle: [-1, 1]^2 at z = 0 facing +z; turned to face the camera, then placed.
                 "to_world": mi.ScalarTransform4f().translate([0, 0, WALL_Z])
                 @ mi.ScalarTransform4f().rotate([1, 0, 0], 180)
                 @ mi.ScalarTransform4f().scale([half_x, half_y, 1]),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}},
                 "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1, 1, 1]}},
                 "exterior": {"type": "ref", "id": "water"}},
    }
    return np.array(mi.render(mi.load_dict(scene), spp=spp))[..., :3].astype(np.float64)


def _veil_witness(optics, depth_m: float, half_x: float | None, spp: int, seed: int) -> np.ndarray:
    """The veil before a black wall (``half_x``: its half-width; None: open water), lit by the sun
    through a flat sea surface, from plain dicts (world y up, the camera ``depth_m`` down looking along
    +z, the sun 30 deg in water from behind it); the wall ends just below the surface."""
    import mitsuba as mi

    c = [float(v) for v in optics.c]
    t = math.radians(30.0)
    scene = {
        "type": "scene", "integrator": {"type": "volpath", "max_depth": -1, "rr_depth": 64},
        "water": {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": [v / max(c) for v in c]},
                  "scale": max(c), "albedo": {"type": "rgb", "value": [float(v) for v in optics.albedo]},
                  "phase": {"type": "hg", "g": float(optics.g)}},
        "sea": {"type": "rectangle", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "water"},
                "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 1, 0], up=[0, 0, 1])
                @ mi.ScalarTransform4f().scale([1e4, 1e4, 1])},
        "sun": {"type": "directional", "direction": [0.0, -math.cos(t), math.sin(t)],
                "irradiance": {"type": "rgb", "value": [1.0 / math.cos(t)] * 3}},
        "camera": {"type": "perspective", "fov": HFOV_DEG, "fov_axis": "x", "medium": {"type": "ref", "id": "water"},
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, -depth_m, 0], target=[0, -depth_m, 1],
                                                              up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp, "seed": seed}},
    }
    if half_x is not None:
        half_y = half_x * H / W
        top = min(half_y, depth_m - 0.01)  # up to just below the sea surface
        bottom = half_y
        scene["wall"] = {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}},
                         "exterior": {"type": "ref", "id": "water"},
                         "to_world": mi.ScalarTransform4f().translate([0, -depth_m + (top - bottom) / 2, WALL_Z])
                         @ mi.ScalarTransform4f().rotate([0, 1, 0], 180)
                         @ mi.ScalarTransform4f().scale([half_x, (top + bottom) / 2, 1])}
    return np.array(mi.render(mi.load_dict(scene), spp=spp))[..., :3].astype(np.float64)


def _analytic_veil(optics, depth_m: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The light model's veil before the wall (as both renderers take it, with ``margin``) and in open water."""
    from aquastereo.geometry import depth_to_range, ray_directions
    from aquastereo.media.light import blocker_range, light_for
    from aquastereo.sample import Calibration

    fx = (W / 2) / math.tan(math.radians(HFOV_DEG / 2))
    cal = Calibration(fx, fx, W / 2 - 0.5, H / 2 - 0.5, 0.1, 0.0)
    light = light_for(optics, depth_m, 30.0)
    dirs = ray_directions(H, W, cal)
    r = depth_to_range(np.full((H, W), WALL_Z), cal)
    return light.veil(dirs, r, blocker_range(r), margin=margin), light.veil(dirs, np.full((H, W), np.inf))


def _analytic(optics, depth_m: float, margin: float) -> np.ndarray:
    from aquastereo.render.analytic import render_pair_analytic
    from aquastereo.sample import Calibration

    fx = (W / 2) / math.tan(math.radians(HFOV_DEG / 2))
    cal = Calibration(fx, fx, W / 2 - 0.5, H / 2 - 0.5, 0.1, 0.0)
    disp = np.full((H, W), fx * 0.1 / WALL_Z, np.float32)
    tex = np.full((H, W, 3), 0.5, np.float32)
    r = render_pair_analytic(tex, tex, disp, cal, optics, depth_m=depth_m, sun_zenith_deg=30.0, margin=margin)
    return r.direct[0] / (0.5 * np.asarray(optics.sun_at_depth))


def _mitsuba(optics, depth_m: float, margin: float, spp: int) -> np.ndarray:
    from aquastereo.media.light import light_for
    from aquastereo.render.mitsuba_render import render_pair
    from aquastereo.sample import Calibration

    fx = (W / 2) / math.tan(math.radians(HFOV_DEG / 2))
    cal = Calibration(fx, fx, W / 2 - 0.5, H / 2 - 0.5, 0.1, 0.0)
    disp = np.full((H, W), fx * 0.1 / WALL_Z, np.float32)
    tex = np.full((H, W, 3), 0.5, np.float32)
    r = render_pair(tex, disp, cal, optics, spp=spp, denoise=False, depth_m=depth_m, keep_passes=True,
                    light=light_for(optics, depth_m, 30.0), margin=margin, shading="flat", seed=7)
    return r.settings["passes"]["left"]["surface"] / (0.5 * np.asarray(optics.sun_at_depth))


def _centre(img: np.ndarray) -> np.ndarray:
    """The 7 x 7 centre's mean: a path-traced veil's noise is skewed (rare bright paths), so its median
    sits below its expectation and would read the witness low."""
    cy, cx = H // 2, W // 2
    return img[cy - 3: cy + 4, cx - 3: cx + 4].reshape(-1, 3).mean(axis=0)


def _probe(img: np.ndarray) -> dict[str, list[float]]:
    cy, cx = H // 2, W // 2
    centre = img[cy - 3: cy + 4, cx - 3: cx + 4].reshape(-1, 3).mean(axis=0)
    rows = slice(H // 3, 2 * H // 3)
    edge = np.concatenate([img[rows, 0], img[rows, -1]]).mean(axis=0)
    return {"centre": centre.round(4).tolist(), "edge": edge.round(4).tolist(),
            "edge_over_centre": (edge / centre).round(3).tolist()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spp", type=int, default=1024)
    p.add_argument("--types", default="II,3C")
    p.add_argument("--depth-m", type=float, default=5.0)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "scene_witness"))
    args = p.parse_args()
    warnings.simplefilter("ignore")
    from aquastereo.generate.config import SCENE_MARGIN
    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.render.variant import select_variant

    variant = select_variant()
    half_x = WALL_Z * math.tan(math.radians(HFOV_DEG / 2))
    half_y = half_x * H / W
    results = {"machine": platform.processor() or platform.machine(), "variant": variant.variant, "spp": args.spp,
               "size": [H, W], "hfov_deg": HFOV_DEG, "wall_z_m": WALL_Z, "waters": {}}
    for water in args.types.split(","):
        optics = dataclasses.replace(resolve_optics(WaterCondition(water_type=water, depth_m=args.depth_m,
                                                                   turbidity=1.0, g=0.9)), spectral=None)
        row = {}
        t0 = time.perf_counter()
        row["witness_frame"] = _probe(_witness(optics, half_x, half_y, args.spp, 1))
        row["witness_extended"] = _probe(_witness(optics, 200.0, 200.0, args.spp, 2))
        row["witness_s"] = round(time.perf_counter() - t0, 1)
        for m in MARGINS:
            row[f"analytic_margin_{m:g}"] = _probe(_analytic(optics, args.depth_m, m))
        for m in (0.0, SCENE_MARGIN):
            row[f"mitsuba_margin_{m:g}"] = _probe(_mitsuba(optics, args.depth_m, m, min(args.spp, 256)))
        results["waters"][water] = row
        # The veil before a black wall, over open water's: frame-sized and extended, witness and model.
        veil_spp = max(args.spp // 2, 64)
        open_w = _centre(_veil_witness(optics, args.depth_m, None, veil_spp, 5))
        veil = {"witness_frame": _centre(_veil_witness(optics, args.depth_m, half_x, veil_spp, 6)) / open_w,
                "witness_extended": _centre(_veil_witness(optics, args.depth_m, 200.0, veil_spp, 7)) / open_w}
        for m in (0.0, SCENE_MARGIN):
            near, far = _analytic_veil(optics, args.depth_m, m)
            veil[f"light_model_margin_{m:g}"] = _centre(near) / _centre(far)
        results["veil"] = results.get("veil", {})
        results["veil"][water] = {k: v.round(4).tolist() for k, v in veil.items()}
    lines = [f"# The scene past the frame: a self-lit wall at {WALL_Z:g} m filling {HFOV_DEG:g} deg, "
             f"{W} x {H} px, depth {args.depth_m:g} m (Mitsuba {variant.variant}, {args.spp} spp)", "",
             "Direct light (unscattered + forward-scattered) over the wall's radiance, R / G / B.", "",
             "| water | scene | centre | edge | edge / centre | centre / extended witness |", "|---|---|---|---|---|---|"]
    fmt = lambda v: " / ".join(f"{x:.3f}" for x in v)  # noqa: E731
    for water, row in results["waters"].items():
        ext = np.array(row["witness_extended"]["centre"])
        for name, probe in row.items():
            if not isinstance(probe, dict):
                continue
            rel = np.array(probe["centre"]) / ext
            lines.append(f"| {water} | {name.replace('_', ' ')} | {fmt(probe['centre'])} | {fmt(probe['edge'])} | "
                         f"{fmt(probe['edge_over_centre'])} | {fmt(rel)} |")
    lines += ["", "The veil before a black wall at the same place (lit by the sun through a flat sea surface, 30 deg "
              "in water, from behind the camera), over the open water's, at the centre (7 x 7 mean):", "",
              "| water | scene | veil / B_inf | / extended witness |", "|---|---|---|---|"]
    for water, v in results["veil"].items():
        ext = np.array(v["witness_extended"])
        for name, val in v.items():
            lines.append(f"| {water} | {name.replace('_', ' ')} | {fmt(val)} | {fmt(np.array(val) / ext)} |")
    lines += ["", f"Machine: {results['machine']}; witness time per water (two renders): "
              + ", ".join(f"{w} {r['witness_s']} s" for w, r in results["waters"].items())]
    write_results(args.out, results, "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
