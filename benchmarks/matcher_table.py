"""Run matcher_speed.py for every variant at the issue's sizes, one process each, and tabulate.

    python benchmarks/matcher_table.py [--variants igev,small,...] [--sizes 384x736,544x960] [--threads 2]

Writes benchmarks/results/matcher_speed.{json,md}. Each row is its own process, so peak RSS is per run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", default="igev,small,resnet+dinov2,vgg19+dinov2,aquastereo")
    p.add_argument("--sizes", default="384x736,544x960")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    rows = []
    for size in args.sizes.split(","):
        h, w = size.split("x")
        for variant in args.variants.split(","):
            cmd = [sys.executable, str(HERE / "matcher_speed.py"), "--variant", variant, "--height", h,
                   "--width", w, "--threads", str(args.threads)]
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                rows.append({"variant": variant, "size": size, "error": (r.stderr.strip().splitlines() or ["?"])[-1]})
            else:
                rows.append({"variant": variant, "size": size, **json.loads(r.stdout.strip().splitlines()[-1])})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "matcher_speed.json").write_text(json.dumps(rows, indent=2) + "\n")
    keys = ["iters", "forward_s", "forward_s_all", "peak_rss_mb", "parameters", "trainable_parameters", "error"]
    lines = [f"# Matcher forward on CPU ({args.threads} threads, no grad, median of 3 after one warm-up)", "",
             "| variant | size | " + " | ".join(keys) + " |", "|---" * (2 + len(keys)) + "|"]
    for row in rows:
        lines.append(f"| {row['variant']} | {row['size']} | " + " | ".join(str(row.get(k, "")) for k in keys) + " |")
    lines.append("")
    lines.append(f"load average at the end: {os.getloadavg()[0]:.2f}")
    (out / "matcher_speed.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
