"""The diffusion refiner: seconds per pair, and what shared noise and the LR module do to the pair's consistency.

On every machine, with the tiny random models (``aquastereo.diffusion.tiny``; the regression
baseline, not a realism figure): seconds per pair at a small size, and Break px / warp error of the
refined pair with shared vs independent noise and the LR module on vs off, on the same pairs and
seeds. Where a CUDA device exists and ``--sd``/``--controlnet`` name real weights: SD 1.5 +
ControlNet-depth at 384 x 736, 50 DDIM steps, fp16 (the paper reports 8.1 s per image; the target
is below 4 s per pair on an H100-class GPU), with the same consistency table.

    python benchmarks/diffusion_speed.py [--pairs 3] [--size 64x96] [--sd DIR --controlnet DIR]

Prints a Markdown table and, last, one line of JSON; writes benchmarks/results/diffusion_speed.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("USE_HUB_KERNELS", "0")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
RESULTS = Path(__file__).resolve().parent / "results"
VARIANTS = [("shared noise, LR on", {}), ("shared noise, LR off", {"lr_module": False}),
            ("independent noise, LR on", {"noise": "independent"}),
            ("independent noise, LR off", {"noise": "independent", "lr_module": False})]


def run(sd: str, cn: str, size: tuple[int, int], pairs: int, device: str, steps: int, strength: float,
        dtype: str = "float32") -> dict:
    import torch

    from aquastereo.diffusion.refiner import Refiner, RefineSettings
    from aquastereo.diffusion.weights import load_components
    from aquastereo.geometry import lr_consistency, right_view_disparity, seen_by_both
    from aquastereo.sources import open_source

    torch.set_num_threads(os.cpu_count() or 1)
    comps = load_components(sd, cn, device=device)
    if dtype == "float16":
        for m in (comps.unet, comps.vae, comps.text_encoder, comps.controlnet):
            m.half()
    src = open_source(f"procedural:{size[0]}x{size[1]}")
    samples = []
    for k in range(pairs):
        s = src.get(k)
        d_right, _ = right_view_disparity(s.disparity)
        samples.append((s, d_right, seen_by_both(s.disparity, np.isfinite(d_right))))
    rows = []
    for name, kw in VARIANTS:
        ref = Refiner(comps, RefineSettings(steps=steps, strength=strength, **kw), device)
        ref.refine(samples[0][0].left, samples[0][0].right, samples[0][0].disparity, samples[0][1], "warm-up", 0)
        secs, bp, we = [], [], []
        for k, (s, d_right, valid) in enumerate(samples):
            t = time.perf_counter()
            out = ref.refine(s.left, s.right, s.disparity, d_right, "coral reef under blue-green water", seed=k)
            secs.append(time.perf_counter() - t)
            lr = lr_consistency(out.left, out.right, s.disparity, valid)
            bp.append(lr.break_px)
            we.append(lr.warp_error)
        rows.append({"variant": name, "s_per_pair": float(np.mean(secs)), "break_px": float(np.mean(bp)),
                     "warp_error": float(np.mean(we))})
        print(f"  {name}: {rows[-1]['s_per_pair']:.2f} s/pair, break px {rows[-1]['break_px']:.2f}", file=sys.stderr)
    clean = [lr_consistency(s.left, s.right, s.disparity, v).break_px for s, _, v in samples]
    return {"device": device, "dtype": dtype, "size": list(size), "pairs": pairs, "steps": steps,
            "strength": strength, "random_weights": comps.record["random_weights"], "rows": rows,
            "clean_pair_break_px": float(np.mean(clean))}


def table(res: dict) -> str:
    title = "tiny RANDOM weights" if res["random_weights"] else "SD 1.5 + ControlNet-depth"
    lines = [f"### {title}, {res['size'][0]} x {res['size'][1]}, {res['device']} {res['dtype']}, "
             f"{res['steps']} DDIM steps at strength {res['strength']}, {res['pairs']} pairs", "",
             "| variant | s / pair | Break px | warp error |", "|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['variant']} | {r['s_per_pair']:.3f} | {r['break_px']:.2f} | {r['warp_error']:.4f} |")
    lines.append(f"\nThe source pairs themselves: Break px {res['clean_pair_break_px']:.2f}.")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--size", default="64x96")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--strength", type=float, default=0.5)
    ap.add_argument("--sd", default=None)
    ap.add_argument("--controlnet", default=None)
    args = ap.parse_args()
    h, w = (int(x) for x in args.size.split("x"))
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        from aquastereo.diffusion.tiny import write_tiny

        sd, cn = write_tiny(tmp)
        results.append(run(str(sd), str(cn), (h, w), args.pairs, "cpu", args.steps, args.strength))
    import torch

    if args.sd and args.controlnet and torch.cuda.is_available():
        results.append(run(args.sd, args.controlnet, (384, 736), args.pairs, "cuda", 50, args.strength, "float16"))
    elif args.sd:
        print("  real weights given but no CUDA device: the full-size figure is not measured here", file=sys.stderr)
    text = "# Diffusion refiner: speed and pair consistency\n\n" + "\n".join(table(r) for r in results)
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "diffusion_speed.md").write_text(text)
    (RESULTS / "diffusion_speed.json").write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps({"results": [{k: r[k] for k in ("device", "dtype", "random_weights")} | {
        "shared_lr_on_break_px": r["rows"][0]["break_px"], "independent_lr_off_break_px": r["rows"][3]["break_px"],
        "s_per_pair": r["rows"][0]["s_per_pair"]} for r in results]}))


if __name__ == "__main__":
    main()
