"""benchmarks/gpu_check.py runs on the CPU (--cpu-dry-run), so it is known to work before a GPU is lent."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_gpu_check_dry_run_exercises_every_section(tmp_path):
    pytest.importorskip("diffusers")
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu_check.py"), "--cpu-dry-run", "--out",
                        str(tmp_path)], capture_output=True, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"),
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "gpu_check_cpu_dry_run.json").read_text())
    assert res["dry_run"] and res["device"] == "cpu"
    sections = {row["section"] for row in res["rows"]}
    assert sections == {"analytic", "matcher", "training", "refiner", "mitsuba"}
    assert all(row["ok"] is True for row in res["rows"]), res["rows"]
    whats = " ".join(row["what"] for row in res["rows"])
    for word in ("analytic", "matcher fp32", "matcher bf16", "train", "distill", "refine", "mitsuba"):
        assert word in whats
    analytic = next(row for row in res["rows"] if row["section"] == "analytic")
    assert analytic["max_rel_diff"] == 0.0  # the CPU against itself: the comparison is exact when it should be
    assert (tmp_path / "gpu_check_cpu_dry_run.md").read_text().startswith("# GPU check (CPU dry run)")


def test_gpu_check_without_cuda_says_how_to_dry_run(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu_check.py"), "--out", str(tmp_path)],
                       capture_output=True, text=True, env=dict(os.environ, CUDA_VISIBLE_DEVICES=""), timeout=120)
    assert r.returncode == 2 and "--cpu-dry-run" in r.stderr and not list(tmp_path.iterdir())
