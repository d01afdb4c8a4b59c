"""Light along the ray, spectral: the renderers against a spectral path tracer built from plain Mitsuba dicts.

A black, self-lit wall 400 x 400 m (the world goes on past the frame) at
4 m and 8 m fills a 40 x 30 deg view and emits the condition's light at the
camera, ``L(λ)`` (daylight taken to the depth: ``light`` of
``media.resolve.spectral_iops``). What reaches the camera is its light,
unscattered and forward-scattered, and no veil. Three estimates of that
light over the band's own wall radiance ``∫ S_c L dλ``, at the centre
(7 x 7 mean), per band:

- **spectral witness**: Mitsuba's ``volpath`` in a spectral variant, the
  camera inside a homogeneous HG medium whose ``sigma_t`` and ``albedo`` are
  the condition's c(λ) and b(λ)/c(λ) (regular spectra on the project's
  400-700 nm grid), and a ``specfilm`` whose three channels are the camera's
  sensitivities: the wavelength integral is Mitsuba's, not the project's;
- **RGB witness**: the same scene in an RGB variant with the band values a,
  b, c (one wavelength per band, what the renderers did before);
- **analytic**: the project's renderer's direct light over J, with the
  spectral factors (default) and without (``spectral=None``), at the scene
  margin ``generate`` uses.

The scene code is written here by hand (no project scene builder); the
shared inputs are the IOP spectra, the camera and the light at depth.
Prints a Markdown table, writes ``benchmarks/results/spectral_witness.{json,md}``.

    python benchmarks/spectral_witness.py [--spp 1024] [--types II,3C]
"""

from __future__ import annotations

import argparse
import math
import platform
import time
import warnings
from pathlib import Path

import numpy as np
from _machine import write_results

W, H, HFOV_DEG = 48, 36, 40.0
WALLS_M = (4.0, 8.0)


def _regular(values) -> dict:
    from aquastereo.media import spectra

    wl = spectra.WAVELENGTHS_NM
    return {"type": "regular", "wavelength_min": float(wl[0]), "wavelength_max": float(wl[-1]),
            "values": ", ".join(f"{float(v):.8g}" for v in values)}


def _scene(mi, medium: dict, radiance: dict, film: dict, wall_z: float, spp: int, seed: int) -> dict:
    return {
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": -1, "rr_depth": 64},
        "water": {"type": "homogeneous", "phase": {"type": "hg", "g": 0.9}, **medium},
        "camera": {"type": "perspective", "fov": HFOV_DEG, "fov_axis": "x",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
                   "medium": {"type": "ref", "id": "water"}, "film": film,
                   "sampler": {"type": "independent", "sample_count": spp, "seed": seed}},
        "wall": {"type": "rectangle",
                 "to_world": mi.ScalarTransform4f().translate([0, 0, wall_z])
                 @ mi.ScalarTransform4f().rotate([1, 0, 0], 180) @ mi.ScalarTransform4f().scale([200.0, 200.0, 1]),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "spectrum", "value": 0.0}},
                 "emitter": {"type": "area", "radiance": radiance},
                 "exterior": {"type": "ref", "id": "water"}},
    }


def _centre(img: np.ndarray) -> np.ndarray:
    cy, cx = H // 2, W // 2
    return img[cy - 3: cy + 4, cx - 3: cx + 4].reshape(-1, 3).mean(axis=0)  # the mean: path-traced noise is skewed


def _spectral_witness(s: dict, wall_z: float, spp: int, variant: str) -> np.ndarray:
    import mitsuba as mi

    mi.set_variant(variant)
    c = np.asarray(s["c"])
    scale = float(c.max())
    medium = {"sigma_t": _regular(c / scale), "scale": scale,
              "albedo": _regular(np.divide(s["b"], c, out=np.zeros_like(c), where=c > 0))}
    sens = np.asarray(s["sensitivity"])
    film = {"type": "specfilm", "width": W, "height": H, "rfilter": {"type": "box"},
            **{name: _regular(sens[:, k]) for k, name in enumerate(("r", "g", "b"))}}
    img = np.array(mi.render(mi.load_dict(_scene(mi, medium, _regular(s["light"]), film, wall_z, spp, 3))))
    wl = np.asarray(s["wavelength_nm"])
    wall = np.trapezoid(sens * np.asarray(s["light"])[:, None], wl, axis=0)  # what the film sees of the bare wall
    return _centre(img[..., :3].astype(np.float64)) / wall


def _rgb_witness(optics, wall_z: float, spp: int, variant: str) -> np.ndarray:
    import mitsuba as mi

    mi.set_variant(variant)
    c = [float(v) for v in optics.c]
    scale = max(c)
    medium = {"sigma_t": {"type": "rgb", "value": [v / scale for v in c]}, "scale": scale,
              "albedo": {"type": "rgb", "value": [float(v) for v in optics.albedo]}}
    film = {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}, "pixel_format": "rgb"}
    img = np.array(mi.render(mi.load_dict(_scene(mi, medium, {"type": "rgb", "value": [1, 1, 1]}, film, wall_z,
                                                 spp, 4))))
    return _centre(img[..., :3].astype(np.float64))


def _analytic(optics, wall_z: float, depth_m: float, margin: float) -> np.ndarray:
    from aquastereo.render.analytic import render_pair_analytic
    from aquastereo.sample import Calibration

    fx = (W / 2) / math.tan(math.radians(HFOV_DEG / 2))
    cal = Calibration(fx, fx, W / 2 - 0.5, H / 2 - 0.5, 0.1, 0.0)
    disp = np.full((H, W), fx * 0.1 / wall_z, np.float32)
    tex = np.full((H, W, 3), 0.5, np.float32)
    r = render_pair_analytic(tex, tex, disp, cal, optics, depth_m=depth_m, sun_zenith_deg=30.0, margin=margin,
                             shading="flat")
    return _centre(r.direct[0] / (0.5 * np.asarray(optics.sun_at_depth)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spp", type=int, default=1024)
    p.add_argument("--types", default="II,3C")
    p.add_argument("--depth-m", type=float, default=5.0)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "spectral_witness"))
    args = p.parse_args()
    warnings.simplefilter("ignore")
    import dataclasses

    import mitsuba as mi

    from aquastereo.generate.config import SCENE_MARGIN
    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.media.resolve import spectral_iops

    llvm = "llvm_ad_spectral" in mi.variants()
    try:
        mi.set_variant("llvm_ad_spectral" if llvm else "scalar_spectral")
    except Exception:  # noqa: BLE001 - no LLVM on this machine: the scalar variants
        llvm = False
    variants = ("llvm_ad_spectral", "llvm_ad_rgb") if llvm else ("scalar_spectral", "scalar_rgb")
    results = {"machine": platform.processor() or platform.machine(), "variants": variants, "spp": args.spp,
               "size": [H, W], "hfov_deg": HFOV_DEG, "depth_m": args.depth_m, "margin": SCENE_MARGIN, "rows": []}
    for water in args.types.split(","):
        cond = WaterCondition(water_type=water, depth_m=args.depth_m, turbidity=1.0, g=0.9, sun_zenith_deg=30.0)
        optics = resolve_optics(cond)
        s = spectral_iops(cond)
        for wall in WALLS_M:
            t0 = time.perf_counter()
            spec = _spectral_witness(s, wall, args.spp, variants[0])
            t_spec = time.perf_counter() - t0
            rgb = _rgb_witness(optics, wall, args.spp, variants[1])
            ours = _analytic(optics, wall, args.depth_m, SCENE_MARGIN)
            band = _analytic(dataclasses.replace(optics, spectral=None), wall, args.depth_m, SCENE_MARGIN)
            results["rows"].append({
                "water": water, "wall_m": wall, "spectral_witness": spec.round(5).tolist(),
                "rgb_witness": rgb.round(5).tolist(), "analytic": ours.round(5).tolist(),
                "analytic_band": band.round(5).tolist(), "spectral_witness_s": round(t_spec, 1)})
    fmt = lambda v: " / ".join(f"{x:.3f}" for x in v)  # noqa: E731
    lines = [f"# Light along the ray, spectral: a self-lit wall 400 x 400 m, {W} x {H} px over {HFOV_DEG:g} deg, "
             f"depth {args.depth_m:g} m, g 0.9 (Mitsuba {variants[0]} / {variants[1]}, {args.spp} spp)", "",
             "Direct light (unscattered + forward-scattered) at the centre over the band's wall radiance, R / G / B; "
             f"the analytic renderer at the scene margin generate uses ({SCENE_MARGIN:g}).", "",
             "The last two columns isolate the wavelength integral from the scene's extent: the gain of going "
             "spectral, the analytic renderer's (with ÷ without its factors) against the path tracer's "
             "(spectral ÷ RGB witness).", "",
             "| water | wall | spectral witness | analytic ÷ spectral witness | one wavelength per band ÷ spectral "
             "witness | spectral gain, analytic | spectral gain, witness |", "|---|---|---|---|---|---|---|"]
    for row in results["rows"]:
        spec = np.array(row["spectral_witness"])
        lines.append(f"| {row['water']} | {row['wall_m']:g} m | {fmt(spec)} | {fmt(np.array(row['analytic']) / spec)} "
                     f"| {fmt(np.array(row['analytic_band']) / spec)} "
                     f"| {fmt(np.array(row['analytic']) / np.array(row['analytic_band']))} "
                     f"| {fmt(spec / np.array(row['rgb_witness']))} |")
    lines += ["", f"Machine: {results['machine']}; spectral witness time per render: "
              + ", ".join(f"{r['water']} {r['wall_m']:g} m {r['spectral_witness_s']} s" for r in results["rows"])]
    write_results(args.out, results, "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
