"""The diffusion refiner: seconds per pair, and what shared noise and the LR module do to the pair's consistency.

On every machine, with the tiny random models (``aquastereo.diffusion.tiny``; the regression
baseline, not a realism figure): seconds per pair at a small size, and Break px / warp error of the
refined pair for each consistency mechanism switched on and off, on the same pairs and seeds:
independent noise (the paper's baseline, without and with the LR module), shared noise with the old
(bilinear) and the new (integral, i.i.d.) warp, cross-view attention epipolar / global / off, the LR
module on / off. Beside them, the neighbour correlation of each warp's right-view noise on the
pairs' own disparities (white noise: 0). Where a CUDA device exists and ``--sd``/``--controlnet`` name real weights: SD 1.5 +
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
OFF = {"noise": "independent", "cross_view": "off"}
VARIANTS = [
    ("independent noise, no cross-view, LR off (the paper's 'off')", {**OFF, "lr_module": False}),
    ("independent noise, no cross-view, LR on (the paper's 'on')", OFF),
    ("shared noise (bilinear warp), epipolar, LR on", {"noise_warp": "bilinear"}),
    ("shared noise (integral warp), epipolar, LR on (default)", {}),
    ("shared noise (integral warp), global attention, LR on", {"cross_view": "global"}),
    ("shared noise (integral warp), no cross-view, LR on", {"cross_view": "off"}),
    ("shared noise (integral warp), epipolar, LR off", {"lr_module": False}),
    ("independent noise, epipolar, LR on", {"noise": "independent"}),
]
DEFAULT = 3  # the row of the default settings


def noise_correlation(samples, factor: int, shape: tuple[int, int], trials: int = 20) -> dict[str, float]:
    """Mean product of horizontally neighbouring right-view noise values, both warped, per warp."""
    import torch

    from aquastereo.diffusion.noise import warp_noise

    h, w = shape
    out = {}
    for warp in ("bilinear", "integral"):
        prods = []
        for k, (_, d_right, _) in enumerate(samples):
            d = np.full((h * factor, w * factor), np.nan, np.float32)
            d[: d_right.shape[0], : d_right.shape[1]] = d_right[: h * factor, : w * factor]
            for t in range(trials):
                gen = torch.Generator().manual_seed(1000 * k + t)
                r, share = warp_noise(torch.randn((1, 4, h, w), generator=gen), d, factor, gen, warp)
                both = (share[:, :-1] == 1) & (share[:, 1:] == 1)
                prods.append((r[0, :, :, :-1] * r[0, :, :, 1:]).numpy()[:, both].ravel())
        out[warp] = float(np.concatenate(prods).mean())
    return out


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
    factor = comps.vae_factor
    corr = noise_correlation(samples, factor, (size[0] // factor, size[1] // factor))
    return {"device": device, "dtype": dtype, "size": list(size), "pairs": pairs, "steps": steps,
            "strength": strength, "random_weights": comps.record["random_weights"], "rows": rows,
            "clean_pair_break_px": float(np.mean(clean)), "noise_neighbour_correlation": corr}


def table(res: dict) -> str:
    title = "tiny RANDOM weights" if res["random_weights"] else "SD 1.5 + ControlNet-depth"
    lines = [f"### {title}, {res['size'][0]} x {res['size'][1]}, {res['device']} {res['dtype']}, "
             f"{res['steps']} DDIM steps at strength {res['strength']}, {res['pairs']} pairs", "",
             "| variant | s / pair | Break px | warp error |", "|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['variant']} | {r['s_per_pair']:.3f} | {r['break_px']:.2f} | {r['warp_error']:.4f} |")
    lines.append(f"\nThe source pairs themselves: Break px {res['clean_pair_break_px']:.2f}.")
    c = res["noise_neighbour_correlation"]
    lines.append(f"Neighbour correlation of the right view's warped noise on these pairs' disparities: bilinear "
                 f"warp {c['bilinear']:.3f}, integral warp {c['integral']:.3f} (white noise: 0).")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=4)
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
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _machine import cpu_line

    machine = cpu_line()
    for r in results:
        r["machine"] = machine
    text = (f"# Diffusion refiner: speed and pair consistency\n\nMachine: {machine}.\n\n"
            + "\n".join(table(r) for r in results))
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "diffusion_speed.md").write_text(text)
    (RESULTS / "diffusion_speed.json").write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps({"results": [{k: r[k] for k in ("device", "dtype", "random_weights")} | {
        "default_break_px": r["rows"][DEFAULT]["break_px"], "paper_off_break_px": r["rows"][0]["break_px"],
        "s_per_pair": r["rows"][DEFAULT]["s_per_pair"]} for r in results]}))


if __name__ == "__main__":
    main()
