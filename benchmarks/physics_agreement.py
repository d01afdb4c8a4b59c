"""Do the two renderers agree? The analytic renderer against raw, high-spp, path-traced Mitsuba.

For each Jerlov type (sun only, 5 m, turbidity 1, g 0.9) the Middlebury
Motorcycle pair is rendered, with the default data path's surface light (each
surface lit by its orientation; the scene going on past the picture by the
default margin, each renderer by its own convention), by

- the analytic renderer (the shared light model, :mod:`aquastereo.media.light`), and
- Mitsuba with the veil path traced (``veil="volumetric"``: the sun through
  the sea surface at its true height), unbounded path length, no denoise,

both with one wavelength per band (``spectral=None``: the raw passes' medium
has one coefficient per band; the spectral factors multiply both renderers
alike and ``benchmarks/spectral_witness.py`` checks them against a spectral
path tracer), and compared over the left pixels where both see the same surface (full
pixel coverage, ranges within 1 %): channel means of the direct part, the
veil and the total, and the median per-pixel relative difference of the
total after a 7 x 7 box filter, beside the Mitsuba image's own noise there
(its two independent halves' difference: a witness is only as good as it is
converged). Then:

- the data path (``veil="table"``, 16 spp, denoised): relative RMSE of the
  total against the same path at high spp (its noise), its channel means
  against the same pair with the sun path traced (its bias), and Break px;
- the open water against a scene from plain Mitsuba dicts (no project scene
  code): E_d at the camera and the horizontal pi B_inf / E_d
  (:func:`open_water_witness`);
- a 9C render's veil: how smooth it is (relative std of the veil after
  removing its smooth trend);
- the field check: the far-field horizontal veil looking away from the sun
  over the downwelling irradiance, pi B_inf / E_d, for water of Tyler's
  (1958, Lake Pend Oreille) c and diffuse attenuation, from both renderers,
  against Tyler's measurement.

    python benchmarks/physics_agreement.py [--scale 0.25] [--spp N] [--types I,IB,II,1C,3C]

Prints a Markdown table; writes JSON, Markdown and a PNG plot to benchmarks/results/.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from aquastereo.generate.config import SCENE_MARGIN

warnings.filterwarnings("ignore")
RESULTS = Path(__file__).resolve().parent / "results"


def _box(img: np.ndarray, mask: np.ndarray, size: int = 7) -> np.ndarray:
    from scipy.ndimage import uniform_filter

    m = mask.astype(np.float64)
    num = uniform_filter(img * m[..., None], size=(size, size, 1), mode="nearest")
    den = uniform_filter(m, size=size, mode="nearest")[..., None]
    return np.divide(num, den, out=np.zeros_like(num), where=den > 1e-6)


def _pair(scale: float):
    from aquastereo.io import srgb_to_linear
    from aquastereo.sources import open_source, resize_sample

    src = resize_sample(open_source("middlebury-motorcycle", 0).get(0), scale)
    return src, srgb_to_linear(src.left), srgb_to_linear(src.right)


#: Mitsuba samples per pixel of each water type's witness, as two independent halves (seeds 1 and 2):
#: enough that its own noise (the halves' difference) sits well under the 5 % the 7 x 7 median is
#: held to. At 512 spp in 3C that noise alone was 5-6.5 % (two seeds: 7-9 % apart), the whole of
#: the 6.1-7.5 % "disagreement" measured before; the veil, 53-78 % of 3C's image, is the noisy pass.
SPP = {"I": 512, "IB": 512, "II": 1024, "1C": 1024, "3C": 2048}


def compare(water: str, scale: float, spp: int) -> dict:
    from aquastereo.geometry import fill_disparity_holes
    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.media.light import in_water_light
    from aquastereo.render.analytic import render_pair_analytic
    from aquastereo.render.mitsuba_render import render_pair

    src, left, right = _pair(scale)
    cond = WaterCondition(water_type=water, depth_m=5.0, turbidity=1.0, g=0.9, lights="sun")
    # One wavelength per band on both sides: the raw passes' medium has one coefficient per band, and the
    # spectral factors multiply both renderers alike (benchmarks/spectral_witness.py checks those).
    optics = dataclasses.replace(resolve_optics(cond), spectral=None)
    light = in_water_light(cond, optics)
    t0 = time.perf_counter()
    halves = [render_pair(left, fill_disparity_holes(src.disparity), src.calibration, optics, spp=spp // 2,
                          denoise=False, veil="volumetric", depth_m=cond.depth_m, max_depth=-1, aov_spp=64,
                          keep_passes=True, light=light, seed=seed, shading="orientation", margin=SCENE_MARGIN)
              for seed in (1, 2)]
    t_m = time.perf_counter() - t0
    t0 = time.perf_counter()
    a = render_pair_analytic(left, right, src.disparity, src.calibration, optics, depth_m=cond.depth_m, light=light,
                             shading="orientation", margin=SCENE_MARGIN)
    t_a = time.perf_counter() - t0
    m = halves[0]
    same = ((m.left_coverage > 0.99) & (halves[1].left_coverage > 0.99)
            & (np.abs(m.left_range - a.left_range) < 0.01 * a.left_range))
    passes = [h.settings["passes"]["left"] for h in halves]
    md = sum(p["surface"].astype(np.float64) for p in passes) / 2
    mv = sum(p["veil"].astype(np.float64) for p in passes) / 2
    ad, av = a.direct[0].astype(np.float64), a.veil[0].astype(np.float64)
    mean = lambda x: x[same].mean(axis=0)  # noqa: E731
    mt, at = md + mv, ad + av
    bm, ba = _box(mt, same), _box(at, same)
    rel = np.abs(bm - ba) / np.maximum(ba, 1e-12)
    # the witness's own noise after the box: half its halves' difference (the mean of two has 1/sqrt 2 of
    # one half's error, and the halves differ by sqrt 2 of it)
    b1, b2 = (_box(p["surface"].astype(np.float64) + p["veil"], same) for p in passes)
    noise = np.abs(b1 - b2) / np.maximum(2.0 * bm, 1e-12)
    return {
        "water": water, "size": list(left.shape[:2]), "spp": spp, "pixels_compared": float(same.mean()),
        "direct_ratio": (mean(md) / mean(ad)).tolist(), "veil_ratio": (mean(mv) / mean(av)).tolist(),
        "total_ratio": (mean(mt) / mean(at)).tolist(), "median_rel_diff_7x7": np.median(rel[same], axis=0).tolist(),
        "witness_noise_7x7": np.median(noise[same], axis=0).tolist(),
        "mitsuba_total_mean": mean(mt).tolist(), "analytic_total_mean": mean(at).tolist(),
        "veil_share": (mean(av) / mean(at)).tolist(), "seconds_mitsuba": t_m, "seconds_analytic": t_a,
        "light": light.to_record(),
    }


def data_path(water: str, scale: float, turbidity: float, ref_spp: int) -> dict:
    """The default Mitsuba path (table veil, 16 spp, denoised, spectral factors, default margin): its noise
    against itself at ``ref_spp`` (raw), its bias (channel means) against the same pair with the sun path
    traced through the sea surface (``veil="volumetric"``, raw, ``ref_spp``), and the pair's Break px."""
    from aquastereo.geometry import fill_disparity_holes, lr_consistency, seen_by_both
    from aquastereo.io import linear_to_srgb
    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.media.light import in_water_light
    from aquastereo.render.mitsuba_render import render_pair

    src, left, _ = _pair(scale)
    cond = WaterCondition(water_type=water, depth_m=5.0, turbidity=turbidity)
    optics = resolve_optics(cond)
    light = in_water_light(cond, optics)
    d = fill_disparity_holes(src.disparity)
    t0 = time.perf_counter()
    fast = render_pair(left, d, src.calibration, optics, spp=16, denoise=True, depth_m=5.0, light=light, seed=2,
                       shading="orientation", margin=SCENE_MARGIN)
    t_fast = time.perf_counter() - t0
    ref = render_pair(left, d, src.calibration, optics, spp=ref_spp, denoise=False, depth_m=5.0, light=light, seed=3,
                      shading="orientation", margin=SCENE_MARGIN)
    # the default path against the sun path traced through the sea surface (not against itself)
    traced = render_pair(left, d, src.calibration, optics, spp=ref_spp, denoise=False, depth_m=5.0, light=light,
                         seed=4, shading="orientation", margin=SCENE_MARGIN, veil="volumetric", max_depth=-1)
    ok = np.isfinite(ref.left_linear).all(axis=2) & (ref.left_coverage > 0.99)
    err = float(np.sqrt(np.mean((fast.left_linear[ok] - ref.left_linear[ok]) ** 2)) / np.mean(ref.left_linear[ok]))
    bias = fast.left_linear[ok].mean(axis=0) / traced.left_linear[ok].mean(axis=0)
    gain = 0.9 / np.percentile(fast.left_linear.max(axis=2), 99.5)
    q = lambda x: np.round(linear_to_srgb(np.clip(x * gain, 0, None)) * 255) / 255  # noqa: E731
    valid = seen_by_both(src.disparity, fast.right_valid)
    lr = lr_consistency(q(fast.left_linear), q(fast.right_linear), src.disparity, valid)
    return {"water": water, "turbidity": turbidity, "rel_rmse_vs_ref": err, "ref_spp": ref_spp,
            "break_px": lr.break_px, "seconds_16spp": t_fast, "mean_over_traced": bias.tolist()}


def veil_smoothness(water: str = "9C", scale: float = 0.25) -> dict:
    """Relative deviation of the table veil from its own 15 x 15 local mean (noise, not trend)."""
    from scipy.ndimage import uniform_filter

    from aquastereo.geometry import fill_disparity_holes
    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.render.mitsuba_render import render_pair

    src, left, _ = _pair(scale)
    cond = WaterCondition(water_type=water, depth_m=5.0)
    optics = resolve_optics(cond)
    r = render_pair(left, fill_disparity_holes(src.disparity), src.calibration, optics, spp=16, depth_m=5.0,
                    keep_passes=True)
    veil = r.settings["passes"]["left"]["veil"].astype(np.float64)
    trend = uniform_filter(veil, size=(15, 15, 1), mode="nearest")
    flat = r.left_coverage > 0.99
    dev = np.abs(veil - trend)[flat] / np.maximum(trend[flat], 1e-12)
    return {"water": water, "median_rel_deviation": float(np.median(dev)), "mean_veil": veil[flat].mean(axis=0).tolist()}


def open_water_witness(water: str, spp: int) -> dict:
    """The open water against a scene written here from plain Mitsuba dicts (no project scene code):
    water below a flat sea surface (a null-BSDF rectangle 20 km wide), the refracted sun as a directional
    emitter, volpath with unbounded paths; world y up, the camera 5 m down. Measured there: the
    downwelling irradiance (an irradiance meter facing up gives the scattered part, the beam's is
    exp(-c z / mu) in closed form: a delta light is not hit by the meter's rays) and the horizontal
    radiance looking away from the sun (a 6 deg camera); against the light model's E_d / E_d(0) and
    pi B_inf / E_d. One wavelength per band on both sides (an RGB variant)."""
    import dataclasses

    import mitsuba as mi

    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.media.light import in_water_light

    depth = 5.0
    cond = WaterCondition(water_type=water, depth_m=depth, turbidity=1.0, g=0.9, sun_zenith_deg=30.0, lights="sun")
    optics = dataclasses.replace(resolve_optics(cond), spectral=None)
    light = in_water_light(cond, optics)
    c = np.asarray(optics.c, dtype=np.float64)
    t = math.radians(cond.sun_zenith_deg)
    mu = math.cos(t)
    p = [0.0, -depth, 0.0]

    def scene(sensor: dict) -> dict:
        return {
            "type": "scene", "integrator": {"type": "volpath", "max_depth": -1, "rr_depth": 1000},
            "water": {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": (c / c.max()).tolist()},
                      "scale": float(c.max()), "albedo": {"type": "rgb", "value": [float(v) for v in optics.albedo]},
                      "phase": {"type": "hg", "g": float(optics.g)}},
            "sea": {"type": "rectangle", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "water"},
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 1, 0], up=[0, 0, 1])
                    @ mi.ScalarTransform4f().scale([1e4, 1e4, 1])},
            # unit horizontal irradiance just below the surface
            "sun": {"type": "directional", "direction": [0.0, -mu, math.sin(t)],
                    "irradiance": {"type": "rgb", "value": [1.0 / mu] * 3}},
            **sensor,
        }

    t0 = time.perf_counter()
    film = {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}, "pixel_format": "rgb"}
    meter = {"plate": {"type": "rectangle", "interior": {"type": "ref", "id": "water"},
                       "exterior": {"type": "ref", "id": "water"},
                       "to_world": mi.ScalarTransform4f().look_at(origin=p, target=[0.0, 1.0 - depth, 0.0],
                                                                  up=[0, 0, 1])
                       @ mi.ScalarTransform4f().scale([0.005, 0.005, 1]),
                       "sensor": {"type": "irradiancemeter", "medium": {"type": "ref", "id": "water"}, "film": film,
                                  "sampler": {"type": "independent", "sample_count": spp * 64, "seed": 11}}}}
    diffuse = np.array(mi.render(mi.load_dict(scene(meter)), spp=spp * 64)).reshape(-1)[:3].astype(np.float64)
    ed = diffuse + np.exp(-c * depth / mu)
    camera = {"camera": {"type": "perspective", "fov": 6.0, "medium": {"type": "ref", "id": "water"},
                         "to_world": mi.ScalarTransform4f().look_at(origin=p, target=[0.0, -depth, 1.0], up=[0, 1, 0]),
                         "film": dict(film, width=8, height=8),
                         "sampler": {"type": "independent", "sample_count": spp, "seed": 12}}}
    lh = np.array(mi.render(mi.load_dict(scene(camera)), spp=spp))[..., :3].astype(np.float64).reshape(-1, 3).mean(0)
    seconds = time.perf_counter() - t0
    model_ed = np.asarray(light.ed_ratio)
    model_veil = math.pi * np.asarray(light.b_inf(np.array([0.0, 0.0, 1.0]))) / np.asarray(light.ed_at_camera)
    witness_veil = math.pi * lh / ed
    return {"water": water, "spp": spp, "witness_ed": ed.tolist(), "model_ed": model_ed.tolist(),
            "ed_ratio": (model_ed / ed).tolist(), "witness_pi_binf_over_ed": witness_veil.tolist(),
            "model_pi_binf_over_ed": model_veil.tolist(), "veil_ratio": (model_veil / witness_veil).tolist(),
            "seconds": seconds}


def tyler_check(spp: int = 1024) -> dict:
    """pi B_inf / E_d looking horizontally away from the sun, water of Tyler's c and K, both renderers."""
    from aquastereo.geometry import ray_directions
    from aquastereo.media.light import light_for, tyler1958_field
    from aquastereo.media.optics import WaterOptics
    from aquastereo.render.mitsuba_render import render_pair
    from aquastereo.sample import Calibration

    field = tyler1958_field()
    tyler, c, kd = field["pi_lh_over_ed"], field["c"], field["kd"]
    zenith = math.degrees(math.asin(math.sin(math.radians(90 - field['sun_altitude_deg'])) / 1.333))
    mu = math.cos(math.radians(zenith))
    bb_share = 0.0234  # HG g = 0.9
    b = (c - kd * mu / 1.0395) / (1 - bb_share)
    albedo = min(max(b / c, 0.0), 0.99)
    opt = WaterOptics(a=(c * (1 - albedo),) * 3, b=(c * albedo,) * 3, c=(c,) * 3, albedo=(albedo,) * 3, g=0.9,
                      kd=(kd,) * 3, sun_at_depth=(1.0, 1.0, 1.0), beta_d=(c,) * 3, beta_b=(c,) * 3,
                      b_inf=(0.0,) * 3, camera="tyler")
    light = light_for(opt, 4.24, zenith)
    ours = math.pi * float(light.b_inf(np.array([0.0, 0.0, 1.0]))[1]) / float(light.ed_at_camera[1])
    # Mitsuba: a narrow view along the horizon with the scene (a sliver) far below and out of sight.
    h, w = 24, 24
    cal = Calibration(fx=240.0, fy=240.0, cx=11.5, cy=11.5, baseline=0.1)  # +-2.9 degrees about the horizon
    disp = np.full((h, w), np.nan, np.float32)
    disp[-2:, :2] = cal.fx * cal.baseline / 2000.0
    m = render_pair(np.zeros((h, w, 3), np.float32), disp, cal, opt, spp=spp, denoise=False, veil="volumetric",
                    depth_m=4.24, max_depth=-1, aov_spp=4, keep_passes=True, light=light, seed=5)
    centre = m.settings["passes"]["left"]["veil"][:-3, :, 1].mean()
    analytic_centre = light.veil(ray_directions(h, w, cal)[:-3], np.full((h - 3, w), np.inf))[..., 1].mean()
    mitsuba = math.pi * float(centre) / float(light.ed_at_camera[1])
    return {"tyler": tyler, "c": c, "kd": kd, "albedo": albedo, "sun_zenith_in_water_deg": zenith,
            "analytic": ours, "mitsuba": mitsuba, "analytic_centre": math.pi * float(analytic_centre) / float(light.ed_at_camera[1]),
            "ratio_analytic": ours / tyler, "ratio_mitsuba": mitsuba / tyler}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=float, default=0.25)
    p.add_argument("--spp", type=int, default=None, help="Mitsuba spp of every water type (default: SPP per type)")
    p.add_argument("--types", default="I,IB,II,1C,3C")
    p.add_argument("--ref-spp", type=int, default=1024)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--witness-spp", type=int, default=4096, help="spp of the open-water witness camera")
    args = p.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from aquastereo.render.variant import select_variant

    variant = select_variant().variant
    result = {"variant": variant, "cpu_count": os.cpu_count(), "load_avg_start": os.getloadavg()[0], "rows": []}
    for wt in args.types.split(","):
        row = compare(wt, args.scale, args.spp or SPP.get(wt, 1024))
        result["rows"].append(row)
        print(f"  {wt}: total {np.round(row['total_ratio'], 3)} direct {np.round(row['direct_ratio'], 3)} "
              f"veil {np.round(row['veil_ratio'], 3)} ({row['seconds_mitsuba']:.0f} s)", file=sys.stderr, flush=True)
    small = args.scale / 2
    result["data_path"] = [data_path("II", small, 1.0, args.ref_spp), data_path("3C", small, 1.0, args.ref_spp),
                           data_path("II", small, 1.3, args.ref_spp)]
    print(f"  data path: {result['data_path']}", file=sys.stderr, flush=True)
    result["open_water"] = [open_water_witness(wt, args.witness_spp) for wt in ("II", "3C")]
    print(f"  open water: {result['open_water']}", file=sys.stderr, flush=True)
    result["veil_9c"] = veil_smoothness("9C", args.scale)
    result["tyler"] = tyler_check()
    print(f"  tyler: {result['tyler']}", file=sys.stderr, flush=True)
    result["load_avg_end"] = os.getloadavg()[0]

    f3 = lambda v: " / ".join(f"{x:.3f}" for x in v)  # noqa: E731
    lines = [f"# Analytic vs path-traced Mitsuba (Motorcycle, scale {args.scale}, sun, 5 m, turbidity 1, g 0.9)", "",
             f"Mitsuba {variant}, unbounded paths, raw, spp per row (two independent halves); ratios Mitsuba / "
             "analytic per channel (R / G / B) over the left pixels where both see the same surface. "
             "Witness noise: the Mitsuba image's own 7x7 median error, from its halves.", "",
             "| water | spp | pixels | total | direct | veil | median rel. diff, 7x7 box | witness noise, 7x7 | "
             "veil share of total |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['water']} | {r['spp']} | {r['pixels_compared']:.0%} | {f3(r['total_ratio'])} | "
                     f"{f3(r['direct_ratio'])} | {f3(r['veil_ratio'])} | {f3(r['median_rel_diff_7x7'])} | "
                     f"{f3(r['witness_noise_7x7'])} | {f3(r['veil_share'])} |")
    lines += ["", f"Data path (table veil, 16 spp, denoised) vs itself raw at {args.ref_spp} spp, scale {small}:", "",
              "| water | turbidity | rel. RMSE | mean ÷ sun path traced (R / G / B) | Break px | s / pair |",
              "|---|---|---|---|---|---|"]
    for d in result["data_path"]:
        lines.append(f"| {d['water']} | {d['turbidity']} | {d['rel_rmse_vs_ref']:.4f} | {f3(d['mean_over_traced'])} | "
                     f"{d['break_px']:.2f} | {d['seconds_16spp']:.1f} |")
    lines += ["", "Open water against a scene from plain Mitsuba dicts (sea surface, sun, volpath; no project scene "
              f"code), 5 m, sun 30 deg, turbidity 1, g 0.9, one wavelength per band, {args.witness_spp} spp:", "",
              "| water | E_d / E_d(0), witness | model ÷ witness | pi B_inf / E_d horizontal, witness | model ÷ witness |",
              "|---|---|---|---|---|"]
    for o in result["open_water"]:
        lines.append(f"| {o['water']} | {f3(o['witness_ed'])} | {f3(o['ed_ratio'])} | "
                     f"{f3(o['witness_pi_binf_over_ed'])} | {f3(o['veil_ratio'])} |")
    v = result["veil_9c"]
    lines += ["", f"9C veil (table): median deviation from its 15 x 15 local mean {v['median_rel_deviation']:.2e} (relative)."]
    t = result["tyler"]
    lines += ["", "Field check, pi B_inf / E_d horizontal, away from the sun (Tyler 1958, Lake Pend Oreille, 4.24 m, "
              f"c {t['c']:.3f} /m, Kd {t['kd']:.3f} /m, albedo used {t['albedo']:.2f}, sun {t['sun_zenith_in_water_deg']:.1f} deg):", "",
              "| source | value | ratio to Tyler |", "|---|---|---|",
              f"| Tyler 1958 | {t['tyler']:.4f} | 1 |", f"| analytic (light model) | {t['analytic']:.4f} | {t['ratio_analytic']:.2f} |",
              f"| Mitsuba (path traced) | {t['mitsuba']:.4f} | {t['ratio_mitsuba']:.2f} |",
              "", "Tyler's own E_d is uncertain by roughly +-25 % (about a third of it rests on two sun cells he "
              "flags as possibly 2x low), so his pi L / E_d, and each ratio to it, carries that: ratios within "
              "0.8-1.33 agree with him.",
              "", f"load average {result['load_avg_start']:.2f} at start, {result['load_avg_end']:.2f} at end "
              f"({result['cpu_count']} cores)"]
    table = "\n".join(lines) + "\n"
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "physics_agreement.json").write_text(json.dumps(result, indent=2) + "\n")
    (RESULTS / "physics_agreement.md").write_text(table)
    _plot(result, RESULTS / "physics_agreement.png")
    print(table)


def _plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    names = [r["water"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    for ax, key, title in zip(axes, ("total_ratio", "direct_ratio", "veil_ratio"), ("total", "direct", "veil")):
        x = np.arange(len(rows))
        for k, (col, lab) in enumerate(zip(("tab:red", "tab:green", "tab:blue"), "RGB")):
            ax.bar(x + (k - 1) * 0.25, [r[key][k] for r in rows], 0.25, color=col, label=lab)
        ax.axhline(1.0, color="k", lw=0.8)
        band = 0.05 if key == "total_ratio" else 0.10
        ax.axhspan(1 - band, 1 + band, color="0.9", zorder=0)
        ax.set_xticks(x, names)
        ax.set_title(f"{title}: Mitsuba / analytic")
        ax.set_ylim(0.7, 1.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
