"""Rendering speed and noise of the main job, as ratios measured in one run.

Reports, at one image size (default 384 x 736, procedural scenes so the size is exact):

- analytic renderer: pairs per second (whole render_sample: render, encode, write);
- Mitsuba: seconds per pair at each spp, for each variant (one subprocess per variant);
- pipeline overhead: whole `generate` time per pair over the bare `mi.render` time
  of the same two views (every radiance pass plus the range AOV), target <= 1.15;
- the pair against two views of a hand-written single-pass scene (same medium,
  sun and sea surface, a textured rectangle 3 m away, volpath max_depth 16),
  timed in the same process: the ratio, without and with building the
  condition's light model (once per condition);
- noise: relative RMSE against a high-spp reference at equal time, with and
  without the denoise (at a smaller size, since the reference is expensive).

    python benchmarks/render_speed.py [--height 384 --width 736] [--spp 16,64]
        [--variants scalar_rgb,llvm_ad_rgb] [--noise-size 96x184] [--ref-spp 1024]

Prints a Markdown table; writes JSON and a PNG plot to benchmarks/results/. With
``--analytic-only [--device cuda]`` only the analytic path runs: its JSON is the last line
printed and goes to ``results/render_speed_analytic_HxW_DEVICE.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from _machine import cpu_line

warnings.filterwarnings("ignore")
RESULTS = Path(__file__).resolve().parent / "results"
CONDITION = {"water_type": "IB", "depth_m": 5.0, "lights": "sun"}


def _scene(height: int, width: int):
    from aquastereo.geometry import fill_disparity_holes
    from aquastereo.io import srgb_to_linear
    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.sources import open_source

    s = open_source(f"procedural:{height}x{width}", 0).get(0)
    optics = resolve_optics(WaterCondition(**CONDITION))
    return s, srgb_to_linear(s.left), fill_disparity_holes(s.disparity), optics


def _config(out: str, height: int, width: int, renderer: str, spp: int, num: int = 1):
    from aquastereo.generate import GenerateConfig

    cfg = GenerateConfig(out=out, source=f"procedural:{height}x{width}", num=num, water=CONDITION["water_type"],
                         depth_m=CONDITION["depth_m"], lights=CONDITION["lights"], renderer=renderer, spp=spp)
    cfg.validate()
    return cfg


def _render_and_commit(store, cfg, item, pair) -> dict:
    """What `generate` does per sample: render and encode, then claim and commit durably."""
    from aquastereo.generate import render_sample

    files, meta, timings = render_sample(cfg, item, pair)
    _state, claim = store.claim(item.id)
    return store.commit(claim, files, meta, {"timings": timings})


def bench_analytic(height: int, width: int, num: int = 4, device: str = "cpu") -> dict:
    """Pairs per second of the analytic path (source pair already in memory), and where a pair's time goes."""
    from aquastereo.generate import plan, render_sample
    from aquastereo.io.store import DatasetStore
    from aquastereo.sources import open_source

    with tempfile.TemporaryDirectory() as tmp:
        cfg = _config(tmp, height, width, "analytic", 1, num)
        cfg.device = device
        cfg.validate()
        source = open_source(cfg.source, 0)
        items = plan(cfg, None)
        pairs = [source.get(it.source_index) for it in items]
        store = DatasetStore.open(tmp, cfg.identity(), {})
        render_sample(cfg, items[0], pairs[0])  # warm-up
        t = time.perf_counter()
        timings = [_render_and_commit(store, cfg, it, p)["timings"] for it, p in zip(items, pairs)]
        dt = time.perf_counter() - t
    # The renderer alone, on the same pair (disparity to ranges, right view, revised model).
    from aquastereo.io import srgb_to_linear
    from aquastereo.media import resolve_optics
    from aquastereo.render.analytic import render_pair_analytic

    p = pairs[0]
    left, right = srgb_to_linear(p.left), srgb_to_linear(p.right)
    optics = resolve_optics(items[0].condition)
    render_pair_analytic(left, right, p.disparity, p.calibration, optics, device=device)
    t = time.perf_counter()
    for _ in range(num):
        render_pair_analytic(left, right, p.disparity, p.calibration, optics, device=device)
    dr = time.perf_counter() - t
    render_s = float(np.mean([tm["render_s"] for tm in timings]))
    sample_s = float(np.mean([tm["total_s"] for tm in timings]))
    return {"device": device, "pairs_per_s": num / dt, "s_per_pair": dt / num, "render_only_pairs_per_s": num / dr,
            "in_generate_render_s": render_s, "in_generate_rest_s": sample_s - render_s,
            "commit_s": dt / num - sample_s}


def reference_view_seconds(height: int, width: int, spp: int) -> float:
    """One view of a hand-written single-pass scene: the same medium, sun and sea surface, a textured
    diffuse rectangle 3 m away, volpath max_depth 16. Seconds of ``mi.render`` (median of 3)."""
    import math

    import mitsuba as mi

    from aquastereo.render.mitsuba_render import _bitmap_texture, medium_dict, sensor_dict, surface_dict

    s, tex, _, optics = _scene(height, width)
    t = math.radians(30.0)

    def scene():
        return {
            "type": "scene", "integrator": {"type": "volpath", "max_depth": 16}, "water": medium_dict(optics),
            "sensor": sensor_dict(s.calibration, height, width, "left", spp, 1), "water_surface": surface_dict(-5.0),
            "sun": {"type": "directional", "direction": [0.0, math.cos(t), math.sin(t)],
                    "irradiance": {"type": "rgb", "value": [3.0, 3.0, 3.0]}},
            "wall": {"type": "rectangle",
                     "to_world": mi.ScalarTransform4f().translate([0, 0, 3.0]) @ mi.ScalarTransform4f().scale([4, 4, 1])
                     @ mi.ScalarTransform4f().rotate([0, 1, 0], 180),
                     "bsdf": {"type": "diffuse", "reflectance": _bitmap_texture(tex)}},
        }

    times = []
    for _ in range(3):
        sc = mi.load_dict(scene())
        t0 = time.perf_counter()
        np.array(mi.render(sc, spp=spp))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_mitsuba_variant(height: int, width: int, spps: list[int]) -> dict:
    """Run inside a subprocess whose variant is fixed by AQUASTEREO_MITSUBA_VARIANT.

    The bare render time is the sum of the render calls (``mi.render`` of every
    radiance pass and the range AOV of both views, and the surface pass's own
    estimator where it replaces ``mi.render``) inside the same ``render_sample``
    call, so the overhead ratio compares one run with itself.
    """
    import mitsuba as mi

    from aquastereo.generate import plan, render_sample
    from aquastereo.io.store import DatasetStore
    from aquastereo.render.variant import select_variant
    from aquastereo.sources import open_source

    info = select_variant()
    out = {"variant": info.variant, "spp": {}}
    warm = mi.load_dict(mi.cornell_box())
    mi.render(warm, spp=1)  # JIT and thread-pool warm-up
    for spp in spps:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = _config(tmp, height, width, "mitsuba", spp)
            item = plan(cfg, None)[0]
            pair = open_source(cfg.source, 0).get(0)
            store = DatasetStore.open(tmp, cfg.identity(), {})
            t = time.perf_counter()
            line = _render_and_commit(store, cfg, item, pair)
            whole = time.perf_counter() - t
        bare = line["timings"]["render_mi_render"]
        light = line["timings"].get("render_light", 0.0)
        ref = reference_view_seconds(height, width, spp)
        out["spp"][spp] = {"s_per_pair": whole, "bare_render_s": bare, "overhead_ratio": whole / bare,
                           "stages": line["timings"], "break_px": line["lr_consistency"]["break_px"],
                           "light_model_s": light, "reference_view_s": ref,
                           "ratio_to_two_reference_views": (whole - light) / (2 * ref),
                           "ratio_with_light_model": whole / (2 * ref)}
        print(f"  {info.variant} {spp} spp: {whole:.1f} s/pair (bare mi.render {bare:.1f} s)", file=sys.stderr,
              flush=True)
    return out


def bench_noise(height: int, width: int, spp: int, ref_spp: int, waters: tuple[str, ...] = ("II", "3C")) -> list[dict]:
    """Per water type: relative RMSE of the data path (table veil) at ``spp`` against itself at
    ``ref_spp``, raw and denoised, raw at the denoised run's time, and the denoise's effect on the mean."""
    from aquastereo.media import WaterCondition, resolve_optics
    from aquastereo.media.light import in_water_light
    from aquastereo.render.mitsuba_render import render_pair
    from aquastereo.render.variant import select_variant

    info = select_variant()
    s, tex, disp, _ = _scene(height, width)
    out = []
    for water in waters:
        cond = WaterCondition(**{**CONDITION, "water_type": water})
        optics = resolve_optics(cond)
        light = in_water_light(cond, optics)
        kw = dict(lights="sun", seed=0, depth_m=cond.depth_m, light=light)
        ref = render_pair(tex, disp, s.calibration, optics, spp=ref_spp, denoise=False,
                          **{**kw, "seed": 99}).left_linear
        m = np.isfinite(ref).all(axis=2)

        def rel_rmse(img):
            return float(np.sqrt(np.mean((img[m] - ref[m]) ** 2)) / np.sqrt(np.mean(ref[m] ** 2)))

        t = time.perf_counter()
        raw = render_pair(tex, disp, s.calibration, optics, spp=spp, denoise=False, **kw)
        t_raw = time.perf_counter() - t
        t = time.perf_counter()
        den = render_pair(tex, disp, s.calibration, optics, spp=spp, denoise=True, **kw)
        t_den = time.perf_counter() - t
        eq_spp = max(spp, int(round(spp * t_den / t_raw)))
        eq = render_pair(tex, disp, s.calibration, optics, spp=eq_spp, denoise=False, **kw)
        out.append({"variant": info.variant, "water": water, "size": [height, width], "spp": spp, "ref_spp": ref_spp,
                    "denoiser": den.settings.get("denoiser"),
                    "rel_rmse_raw": rel_rmse(raw.left_linear), "rel_rmse_denoised": rel_rmse(den.left_linear),
                    "mean_denoised_over_raw": (den.left_linear[m].mean(axis=0) / raw.left_linear[m].mean(axis=0)).tolist(),
                    "equal_time_spp": eq_spp, "rel_rmse_raw_equal_time": rel_rmse(eq.left_linear),
                    "seconds_raw": t_raw, "seconds_denoised": t_den})
    return out


def _sub(kind: str, variant: str, args: argparse.Namespace) -> dict:
    env = dict(os.environ, AQUASTEREO_MITSUBA_VARIANT=variant, PYTHONWARNINGS="ignore")
    cmd = [sys.executable, __file__, "--child", kind, "--height", str(args.height), "--width", str(args.width),
           "--spp", args.spp, "--noise-size", args.noise_size, "--ref-spp", str(args.ref_spp)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    sys.stderr.write(r.stderr[-2000:])
    if r.returncode != 0:
        return {"variant": variant, "error": r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "failed"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--height", type=int, default=384)
    p.add_argument("--width", type=int, default=736)
    p.add_argument("--spp", default="16,64")
    p.add_argument("--variants", default="scalar_rgb,llvm_ad_rgb")
    p.add_argument("--noise-size", default="96x184")
    p.add_argument("--ref-spp", type=int, default=1024)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--analytic-only", action="store_true", help="only the analytic renderer")
    p.add_argument("--device", default="cpu", help="the analytic renderer's torch device (cpu, cuda)")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    spps = [int(v) for v in args.spp.split(",")]
    if args.child == "mitsuba":
        print(json.dumps(bench_mitsuba_variant(args.height, args.width, spps)))
        return
    if args.child == "noise":
        nh, nw = (int(v) for v in args.noise_size.split("x"))
        print(json.dumps(bench_noise(nh, nw, spps[0], args.ref_spp)))
        return

    result = {"size": [args.height, args.width], "condition": CONDITION, "cpu_count": os.cpu_count(),
              "load_avg_start": os.getloadavg()[0], "cpu": cpu_line()}
    result["analytic"] = bench_analytic(args.height, args.width, device=args.device)
    print(f"  analytic: {result['analytic']}", file=sys.stderr, flush=True)
    if args.analytic_only:
        result["load_avg_end"] = os.getloadavg()[0]
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / f"render_speed_analytic_{args.height}x{args.width}_{args.device}.json").write_text(
            json.dumps(result, indent=2) + "\n")
        print(json.dumps(result["analytic"]))
        return
    variants = args.variants.split(",")
    result["mitsuba"] = [_sub("mitsuba", v, args) for v in variants]
    noise = _sub("noise", variants[-1], args)
    result["noise"] = noise if isinstance(noise, list) else [noise]
    result["load_avg_end"] = os.getloadavg()[0]

    RESULTS.mkdir(exist_ok=True)
    tag = f"render_speed_{args.height}x{args.width}"
    (RESULTS / f"{tag}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Rendering at {args.height} x {args.width} (procedural scene, water {CONDITION})", "",
             f"analytic: **{result['analytic']['pairs_per_s']:.2f} pairs/s** written to the store "
             f"({result['analytic']['s_per_pair']:.3f} s/pair: render, encode PNG/EXR/PFM, LR check, checksums); "
             f"the renderer alone {result['analytic']['render_only_pairs_per_s']:.2f} pairs/s "
             f"(device {result['analytic']['device']}; a sample in generate: render "
             f"{result['analytic']['in_generate_render_s']:.3f} s, sRGB, LR check and encoding "
             f"{result['analytic']['in_generate_rest_s']:.3f} s, commit {result['analytic']['commit_s']:.3f} s)",
             "", "| variant | spp | s / pair (generate) | bare mi.render s | overhead ratio | light model s | "
             "reference view s | pair / 2 reference views | Break px |",
             "|---|---|---|---|---|---|---|---|---|"]
    for m in result["mitsuba"]:
        if "error" in m:
            lines.append(f"| {m['variant']} | - | error: {m['error']} | | | | | | |")
            continue
        for spp, v in m["spp"].items():
            lines.append(f"| {m['variant']} | {spp} | {v['s_per_pair']:.1f} | {v['bare_render_s']:.1f} | "
                         f"{v['overhead_ratio']:.3f} | {v['light_model_s']:.1f} | {v['reference_view_s']:.2f} | "
                         f"{v['ratio_to_two_reference_views']:.2f} (with the light model: "
                         f"{v['ratio_with_light_model']:.2f}) | {v['break_px']:.2f} |")
    for n in result["noise"]:
        if "error" in n:
            continue
        lines += ["", f"noise in {n['water']} at {n['size'][0]} x {n['size'][1]}, {n['variant']}, vs {n['ref_spp']} spp "
                  f"(denoiser {n['denoiser']}; denoised mean / raw mean {', '.join(f'{x:.4f}' for x in n['mean_denoised_over_raw'])}):",
                  "", "| render | relative RMSE |", "|---|---|",
                  f"| {n['spp']} spp raw | {n['rel_rmse_raw']:.4f} |",
                  f"| {n['spp']} spp + denoise | {n['rel_rmse_denoised']:.4f} |",
                  f"| {n['equal_time_spp']} spp raw (same time as denoised) | {n['rel_rmse_raw_equal_time']:.4f} |"]
    lines += ["", f"load average {result['load_avg_start']:.2f} at start, {result['load_avg_end']:.2f} at end "
              f"({result['cpu_count']} cores); CPU: {result.get('cpu', 'not recorded')}"]
    table = "\n".join(lines) + "\n"
    (RESULTS / f"{tag}.md").write_text(table)
    _plot(result, RESULTS / f"{tag}.png")
    print(table)


def _plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    for m in result["mitsuba"]:
        if "error" in m:
            continue
        spps = sorted(int(k) for k in m["spp"])
        ax[0].plot(spps, [m["spp"][str(s) if str(s) in m["spp"] else s]["s_per_pair"] for s in spps], "o-", label=m["variant"])
    ax[0].set_xlabel("spp")
    ax[0].set_ylabel("seconds per pair")
    ax[0].set_title(f"Mitsuba, {result['size'][0]} x {result['size'][1]}")
    ax[0].legend()
    for n in result["noise"]:
        if "error" in n:
            continue
        names = [f"{n['water']} {n['spp']} raw", f"{n['water']} {n['spp']} den.", f"{n['water']} {n['equal_time_spp']} raw"]
        ax[1].bar(names, [n["rel_rmse_raw"], n["rel_rmse_denoised"], n["rel_rmse_raw_equal_time"]])
        ax[1].tick_params(axis="x", labelrotation=30)
        ax[1].set_ylabel("relative RMSE vs reference")
        ax[1].set_title(f"noise ({n['variant']})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
