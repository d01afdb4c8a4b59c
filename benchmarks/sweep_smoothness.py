"""Do neighbouring conditions give neighbouring images? A fine turbidity sweep through the light model.

The Motorcycle pair (scikit-image's) placed as ``generate --scale 0.2`` places it, Jerlov II, camera 5 m
deep, sun at 30 deg, analytic renderer; turbidity 1.00, 1.02, ..., 1.20. Each value's light model is
built fresh (the cache emptied first) and timed. Per channel and value it reports the left view's linear
mean veil and the RMS contrast (standard deviation over mean) of the linear image; a 2 % turbidity step
must raise the veil and lower the contrast in every channel. The light model's own noise is the relative
difference of the veil between two independent random streams (another base seed) at turbidity 1.

    python benchmarks/sweep_smoothness.py [--label NAME]

Results go to ``benchmarks/results/sweep_smoothness.json`` (one entry per label) and the Markdown beside it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from aquastereo.generate import GenerateConfig, _resolve_quietly, open_config_source, placed_pair, plan
from aquastereo.io import srgb_to_linear
from aquastereo.media import light as light_module
from aquastereo.render.analytic import render_pair_analytic

VALUES = [round(1.0 + 0.02 * k, 2) for k in range(11)]


def _render(cfg, item, source, light=None):
    src, _ = placed_pair(cfg, item, source.get(item.source_index))
    cond = item.condition
    optics = _resolve_quietly(cond)
    if light is None:
        light_module._light.cache_clear()
        t0 = time.perf_counter()
        light = light_module.light_for(optics, cond.depth_m, cond.sun_zenith_deg)
        seconds = time.perf_counter() - t0
    else:
        seconds = None
    r = render_pair_analytic(srgb_to_linear(src.left), srgb_to_linear(src.right), src.disparity, src.calibration,
                             optics, cond.lights, cond.spot_power, depth_m=cond.depth_m,
                             sun_zenith_deg=cond.sun_zenith_deg, light=light, keep_parts=True)
    return np.asarray(r.veil[0], np.float64), np.asarray(r.left_linear, np.float64), seconds


def measure(label: str) -> dict:
    cfg = GenerateConfig(out="unused", num=1, scale=0.2, renderer="analytic", water="II", depth_m=5.0,
                         prompt=None, sweeps=["turbidity=" + ",".join(f"{v:g}" for v in VALUES)])
    source = open_config_source(cfg)
    items = plan(cfg, source.size)
    veil, contrast, times = [], [], []
    for item in items:
        v, img, seconds = _render(cfg, item, source)
        veil.append(v.reshape(-1, 3).mean(axis=0))
        flat = img.reshape(-1, 3)
        contrast.append(flat.std(axis=0) / flat.mean(axis=0))
        times.append(seconds)
    veil, contrast = np.array(veil), np.array(contrast)
    dv, dc = np.diff(veil, axis=0), np.diff(contrast, axis=0)
    # noise: the same condition under another base seed (an independent stream)
    first = items[0]
    saved = light_module.common.LIGHT_SEED
    try:
        light_module.common.LIGHT_SEED = saved + 7919
        v2, _, _ = _render(cfg, first, source)
    finally:
        light_module.common.LIGHT_SEED = saved
        light_module._light.cache_clear()
    noise = np.abs(v2.reshape(-1, 3).mean(axis=0) / veil[0] - 1.0)
    return {
        "label": label, "turbidity": VALUES,
        "veil_mean_rgb": veil.round(6).tolist(), "rms_contrast_rgb": contrast.round(6).tolist(),
        "veil_steps_not_rising": int((dv <= 0).sum()), "contrast_steps_not_falling": int((dc >= 0).sum()),
        "steps_per_channel": len(VALUES) - 1,
        "largest_relative_veil_step_pct": float(100 * np.max(np.abs(dv) / veil[:-1])),
        "noise_two_streams_pct_rgb": (100 * noise).round(3).tolist(),
        "light_model_s_median": float(np.median(times)), "light_model_s_max": float(np.max(times)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", default="current")
    args = ap.parse_args()
    row = measure(args.label)
    results = Path(__file__).parent / "results"
    path = results / "sweep_smoothness.json"
    rows = json.loads(path.read_text()) if path.is_file() else []
    rows = [r for r in rows if r["label"] != args.label] + [row]
    path.write_text(json.dumps(rows, indent=2) + "\n")
    md = ["# Neighbouring conditions, neighbouring images: turbidity 1.00-1.20 in steps of 0.02", "",
          "`python benchmarks/sweep_smoothness.py --label NAME` (Motorcycle at scale 0.2, Jerlov II, 5 m, "
          "analytic; 2 cores)", "",
          "| light model | veil steps not rising (of 30) | contrast steps not falling (of 30) | largest veil step % "
          "| noise, two streams % (R/G/B) | light model s (median / max) |", "|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['label']} | {r['veil_steps_not_rising']} | {r['contrast_steps_not_falling']} | "
                  f"{r['largest_relative_veil_step_pct']:.2f} | "
                  f"{' / '.join(f'{x:.2f}' for x in r['noise_two_streams_pct_rgb'])} | "
                  f"{r['light_model_s_median']:.2f} / {r['light_model_s_max']:.2f} |")
    (results / "sweep_smoothness.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
