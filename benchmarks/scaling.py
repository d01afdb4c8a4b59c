"""How `generate` scales: pairs per second for the local pool and for Ray, with 1 and 2 workers.

Every configuration runs the same command (analytic renderer, procedural scenes of
384 x 736, one water so the light model is built once per worker process) as a
subprocess on this machine, one after another, so the ratios compare like with like:

- wall: pairs / whole command time (start-up, light model, Ray's cluster start included);
- steady: (n - 1) / (time from the first sample's commit to the last's), read from the
  sample folders' rename times (the store's commit point);
- efficiency: steady rate with N workers / (N x steady rate of the same executor with 1).

Also checks that every configuration wrote byte-identical samples.

    python benchmarks/scaling.py [--num 12] [--height 384 --width 736] [--workers 1,2]

Prints a Markdown table; writes benchmarks/results/scaling.{json,md,png}.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted((root / "samples").rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def run(executor: str, workers: int, num: int, height: int, width: int, tmp: Path) -> dict:
    out = tmp / f"{executor}-{workers}"
    cmd = [sys.executable, "-m", "aquastereo.cli", "generate", "--out", str(out), "--num", str(num),
           "--renderer", "analytic", "--source", f"procedural:{height}x{width}", "--water", "IB", "--depth-m", "5",
           "--workers", str(workers), "--executor", executor]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    t0 = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.time() - t0
    if r.returncode != 0:
        raise SystemExit(f"{executor} x{workers} failed: {r.stderr.strip().splitlines()[-1]}")
    commits = sorted(p.stat().st_mtime for p in (out / "samples").iterdir())
    steady = (len(commits) - 1) / (commits[-1] - commits[0]) if len(commits) > 1 and commits[-1] > commits[0] else float("nan")
    return {"executor": executor, "workers": workers, "num": num, "wall_s": wall, "pairs_per_s_wall": num / wall,
            "pairs_per_s_steady": steady, "first_commit_after_s": commits[0] - t0, "digest": digest(out)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=12)
    ap.add_argument("--height", type=int, default=384)
    ap.add_argument("--width", type=int, default=736)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args()
    workers = [int(w) for w in args.workers.split(",")]
    executors = ["local"] + ([] if args.no_ray else ["ray"])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for ex in executors:
            for w in workers:
                row = run(ex, w, args.num, args.height, args.width, Path(tmp))
                rows.append(row)
                print(f"  {ex} x{w}: {row['pairs_per_s_steady']:.3f} pairs/s steady, {row['wall_s']:.1f} s wall",
                      file=sys.stderr, flush=True)
    base = {r["executor"]: r for r in rows if r["workers"] == 1}
    local1 = base.get("local")
    for r in rows:
        one = base.get(r["executor"])
        r["efficiency"] = r["pairs_per_s_steady"] / (r["workers"] * one["pairs_per_s_steady"]) if one else float("nan")
        r["vs_local_1"] = r["pairs_per_s_steady"] / local1["pairs_per_s_steady"] if local1 else float("nan")
    identical = len({r["digest"] for r in rows}) == 1
    lines = [f"# generate scaling ({args.height} x {args.width}, analytic, {args.num} pairs per run)", "",
             f"Machine: {os.cpu_count()} CPUs, Python {platform.python_version()}. Samples byte-identical across "
             f"all runs: {'yes' if identical else 'NO'}.", "",
             "| executor | workers | pairs/s (steady) | pairs/s (wall) | wall s | first sample after s | efficiency | vs local x1 |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['executor']} | {r['workers']} | {r['pairs_per_s_steady']:.3f} | {r['pairs_per_s_wall']:.3f} | "
                     f"{r['wall_s']:.1f} | {r['first_commit_after_s']:.1f} | {r['efficiency']:.2f} | {r['vs_local_1']:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "scaling.md").write_text(text)
    (RESULTS / "scaling.json").write_text(json.dumps({"rows": rows, "identical": identical,
                                                      "size": [args.height, args.width]}, indent=2) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.2))
        for ex in executors:
            pts = [(r["workers"], r["pairs_per_s_steady"]) for r in rows if r["executor"] == ex]
            ax.plot(*zip(*pts), marker="o", label=ex)
        if local1:
            ax.plot(workers, [w * local1["pairs_per_s_steady"] for w in workers], "k--", lw=0.8, label="ideal (local)")
        ax.set_xlabel("workers")
        ax.set_ylabel("pairs / s (steady)")
        ax.set_xticks(workers)
        ax.legend()
        ax.set_title(f"generate, analytic {args.height}x{args.width}")
        fig.tight_layout()
        fig.savefig(RESULTS / "scaling.png", dpi=120)
    except ImportError:
        pass


if __name__ == "__main__":
    main()
