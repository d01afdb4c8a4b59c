"""How much of a default set shows its scene, and how far veil and range still track disparity.

Writes a default ``--prompt random`` procedural set with the analytic renderer, then renders each
planned pair again with its parts kept (the light models are cached in this process, so that is
quick) and reports, pooled over the valid pixels of all pairs:

- the observable fraction of each pair (from the manifest) and the set's median;
- Spearman's correlation of disparity with the veil fraction (veil / (veil + direct), the render's
  own passes) and with range.

    python benchmarks/observability.py [--num 32] [--size 64x96] [--seeds 0 1 2 3] [--out DIR]

Results go to ``benchmarks/results/observability.json`` (and the Markdown beside it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from aquastereo.generate import GenerateConfig, _resolve_quietly, open_config_source, placed_pair, plan, run_generate
from aquastereo.geometry import seen_by_both
from aquastereo.io import srgb_to_linear
from aquastereo.render.analytic import render_pair_analytic


def measure(num: int, size: str, seed: int, out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    cfg = GenerateConfig(out=str(out), source=f"procedural:{size}", num=num, renderer="analytic", spp=1,
                         prompt="random", seed=seed)
    store = run_generate(cfg, progress=False)
    lines = [json.loads(x) for x in (store.root / "manifest.jsonl").read_text().splitlines()]
    fractions = sorted(line["observability"]["fraction"] for line in lines)
    source = open_config_source(cfg)
    veil_fraction, ranges, disparity = [], [], []
    for item in plan(cfg, None):
        src, _ = placed_pair(cfg, item, source.get(item.source_index))
        cond = item.condition
        r = render_pair_analytic(srgb_to_linear(src.left), srgb_to_linear(src.right), src.disparity,
                                 src.calibration, _resolve_quietly(cond), cond.lights, cond.spot_power,
                                 depth_m=cond.depth_m, sun_zenith_deg=cond.sun_zenith_deg, keep_parts=True)
        veil, direct = r.veil[0].sum(axis=2), r.direct[0].sum(axis=2)
        valid = seen_by_both(src.disparity, r.right_valid) & (veil + direct > 0)
        veil_fraction.append((veil / (veil + direct))[valid])
        ranges.append(r.left_range[valid])
        disparity.append(src.disparity[valid])
    d = np.concatenate(disparity)
    return {"seed": seed, "pairs": num, "size": size, "median_observable": float(np.median(fractions)),
            "lowest_observable": fractions[:3],
            "spearman_veil_fraction_disparity": float(spearmanr(np.concatenate(veil_fraction), d).statistic),
            "spearman_range_disparity": float(spearmanr(np.concatenate(ranges), d).statistic),
            "disparity_px_median_p99": [float(np.median(d)), float(np.percentile(d, 99))]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=32)
    ap.add_argument("--size", default="64x96")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--out", default=None, help="where the sets are written (default: a temporary folder)")
    args = ap.parse_args()
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="observability-"))
    rows = [measure(args.num, args.size, seed, root / f"seed{seed}") for seed in args.seeds]
    results = Path(__file__).parent / "results"
    (results / "observability.json").write_text(json.dumps(rows, indent=2) + "\n")
    md = ["# Observable data and the veil shortcut (default --prompt random procedural set, analytic)", "",
          f"`python benchmarks/observability.py --num {args.num} --size {args.size} --seeds "
          f"{' '.join(map(str, args.seeds))}`", "",
          "| seed | median observable | lowest 3 | Spearman veil fraction / d | Spearman range / d |"
          " disparity median / p99 px |", "|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['seed']} | {r['median_observable']:.2f} | "
                  f"{', '.join(f'{v:.2f}' for v in r['lowest_observable'])} | "
                  f"{r['spearman_veil_fraction_disparity']:.2f} | {r['spearman_range_disparity']:.2f} | "
                  f"{r['disparity_px_median_p99'][0]:.1f} / {r['disparity_px_median_p99'][1]:.1f} |")
    (results / "observability.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
