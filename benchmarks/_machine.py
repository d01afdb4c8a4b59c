"""The CPU a benchmark ran on, in one line: timings from different machines are not comparable."""

from __future__ import annotations

import os
import platform


def cpu_line() -> str:
    """Model name, the widest vector instruction sets, the cores this process may use."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:
        pass
    isa = [name for name in ("avx512f", "avx512_bf16", "amx_bf16", "avx2", "neon") if name in flags]
    return f"{model}, {'/'.join(isa) or 'no AVX'}, {len(os.sched_getaffinity(0))} cores"


def write_results(out, results: dict, md: str) -> None:
    """Print the Markdown table and write ``out`` .json and .md beside each other (``out``: a path without
    its suffix; its folder is made)."""
    import json
    from pathlib import Path

    print(md)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(results, indent=2) + "\n")
    out.with_suffix(".md").write_text(md)
