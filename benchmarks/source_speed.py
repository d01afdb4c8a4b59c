"""Speed of the procedural source alone: scenes per second at one size (default 384 x 736).

Each scene is ``open_source("procedural:HxW", seed).get(i)`` for a new ``i`` (the pair,
disparity and calibration, as ``generate`` receives them), timed one by one after two
warm-up scenes (which also compile or load the Dr.Jit kernels). Measured in one process:

- the source as shipped (Dr.Jit kernels where its LLVM backend is available);
- the numpy path alone (``procedural.USE_KERNELS = False``), which gives the same bytes;
- with ``--baseline FILE``, an older ``aquastereo/sources/procedural.py`` (for instance
  ``git show REV:aquastereo/sources/procedural.py > old.py``), loaded beside the current one;
  the runs alternate scene by scene, so both see the same machine load, and every scene's
  left, right and disparity are checked to be equal.

    python benchmarks/source_speed.py [--height 384 --width 736] [--scenes 10] [--seed 0]
        [--baseline old_procedural.py] [--drjit-threads N]

Writes benchmarks/results/source_speed.md; the last line printed is JSON.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
WARMUP = (10**6, 10**6 + 1)  # indices no timed scene uses


def _load_module(path: str):
    """An older procedural.py as the module ``aquastereo.sources._procedural_baseline``."""
    importlib.import_module("aquastereo.sources")  # the package its relative imports resolve in
    name = "aquastereo.sources._procedural_baseline"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _timed(source, index: int):
    t = time.perf_counter()
    sample = source.get(index)
    return time.perf_counter() - t, sample


def _summary(times: list[float]) -> dict:
    return {"scenes_per_s": len(times) / sum(times), "median_s": statistics.median(times),
            "min_s": min(times), "max_s": max(times), "scenes": len(times)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--height", type=int, default=384)
    p.add_argument("--width", type=int, default=736)
    p.add_argument("--scenes", type=int, default=10, help="timed scenes per variant")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline", default=None, help="an older procedural.py to time against (same process)")
    p.add_argument("--numpy-scenes", type=int, default=3, help="timed scenes of the numpy path (0: skip it)")
    p.add_argument("--drjit-threads", type=int, default=None,
                   help="Dr.Jit's worker threads (default: its own choice, one per core)")
    args = p.parse_args(argv)
    if args.drjit_threads is not None:
        import drjit

        drjit.set_thread_count(args.drjit_threads)

    from aquastereo.io.images import to_uint8
    from aquastereo.sources import open_source, procedural

    spec = f"procedural:{args.height}x{args.width}"
    kernels = procedural._Kernels.get(args.height * args.width) is not None
    result = {"size": [args.height, args.width], "cpu_count": os.cpu_count(), "load_avg_start": os.getloadavg()[0],
              "kernels": kernels}
    if kernels:
        import drjit

        result["drjit_threads"] = drjit.thread_count()

    source = open_source(spec, args.seed)
    for i in WARMUP:
        source.get(i)
    baseline = None
    if args.baseline:
        old = _load_module(args.baseline).ProceduralSource.from_spec(spec, args.seed)
        old.get(WARMUP[0])
        baseline, same, same_geometry, codes_apart, values = [], True, True, 0, 0
    times = []
    for i in range(args.scenes):
        dt, s = _timed(source, i)
        times.append(dt)
        if baseline is not None:
            dt_old, s_old = _timed(old, i)
            baseline.append(dt_old)
            same_disparity = np.array_equal(s.disparity, s_old.disparity, equal_nan=True)
            same &= np.array_equal(s.left, s_old.left) and np.array_equal(s.right, s_old.right) and same_disparity
            # A baseline that kept float sRGB: how many 8-bit codes (as its PNGs would hold) differ.
            codes_apart += sum(int(np.count_nonzero(to_uint8(a) != to_uint8(b)))
                               for a, b in ((s.left, s_old.left), (s.right, s_old.right)))
            values += s.left.size + s.right.size
            same_geometry &= same_disparity
        print(f"  scene {i}: {dt * 1e3:.1f} ms" + (f" (baseline {baseline[-1]:.2f} s)" if baseline else ""),
              file=sys.stderr, flush=True)
    result["source"] = _summary(times)
    if baseline is not None:
        result["baseline"] = dict(_summary(baseline), file=args.baseline, identical_outputs=bool(same),
                                  identical_disparity=bool(same_geometry),
                                  eight_bit_codes_differing=codes_apart, eight_bit_values=values)
        result["speedup"] = result["source"]["scenes_per_s"] / result["baseline"]["scenes_per_s"]
    if args.numpy_scenes:
        procedural.USE_KERNELS = False
        try:
            plain = open_source(spec, args.seed)
            plain.get(WARMUP[0])
            result["numpy_only"] = _summary([_timed(plain, i)[0] for i in range(args.numpy_scenes)])
        finally:
            procedural.USE_KERNELS = True
    result["load_avg_end"] = os.getloadavg()[0]

    rows = [("as shipped" + (f" (Dr.Jit kernels, {result['drjit_threads']} threads)" if kernels
                             else " (no Dr.Jit LLVM backend: numpy)"), result["source"])]
    if "numpy_only" in result:
        rows.append(("numpy path only", result["numpy_only"]))
    if "baseline" in result:
        rows.append((f"baseline ({Path(args.baseline).name})", result["baseline"]))
    lines = [f"# Procedural source at {args.height} x {args.width} (seed {args.seed})", "",
             "`open_source(spec, seed).get(i)` per scene, a new scene each time, after two warm-up scenes, "
             "in one process (`python benchmarks/source_speed.py"
             + (" --baseline ...`" if args.baseline else "`") + ").", "",
             "| variant | scenes / s | median s / scene | min s | max s | scenes |", "|---|---|---|---|---|---|"]
    for name, r in rows:
        lines.append(f"| {name} | {r['scenes_per_s']:.2f} | {r['median_s']:.4f} | {r['min_s']:.4f} | "
                     f"{r['max_s']:.4f} | {r['scenes']} |")
    if "baseline" in result:
        lines += ["", f"speed-up over the baseline: **{result['speedup']:.1f}x** (runs alternating scene by scene); "
                  f"left, right and disparity identical: {result['baseline']['identical_outputs']}; "
                  f"disparity identical: {result['baseline']['identical_disparity']}; as 8-bit codes, "
                  f"{result['baseline']['eight_bit_codes_differing']} of {result['baseline']['eight_bit_values']} "
                  "image values differ"]
    lines += ["", f"load average {result['load_avg_start']:.2f} at start, {result['load_avg_end']:.2f} at end "
              f"({result['cpu_count']} cores)"]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "source_speed.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps({"scenes_per_s": result["source"]["scenes_per_s"], **result}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
