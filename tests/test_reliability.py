"""Fault injection for `generate`: many writers, interrupts, dead parents, damage, bad input late in a run, Ray."""

import errno
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aquastereo.cli import main
from aquastereo.check import check_dataset
from aquastereo.io.store import DatasetStore, read_manifest
from clirun import run_in_process

CLI = [sys.executable, "-m", "aquastereo.cli"]
# one fixed water: the light model is built once per process, so a sample takes well under a second
FAST = ["--renderer", "analytic", "--source", "procedural:48x64", "--water", "IB", "--depth-m", "5"]


def run_cli(*args, **kw):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(CLI + list(args), capture_output=True, text=True, env=env, **kw)


def popen(args, **kw):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.Popen(CLI + list(args), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env, **kw)


def sample_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / "samples").rglob("*")) if p.is_file()}


def children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_for(predicate, timeout: float) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One plain run of the command the fault tests use, to compare bytes against."""
    out = tmp_path_factory.mktemp("ref") / "ds"
    assert main(["generate", "--out", str(out), "--num", "6", *FAST]) == 0
    return out


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_two_writers_on_one_folder_cooperate(tmp_path, reference):
    out = tmp_path / "ds"
    args = ["generate", "--out", str(out), "--num", "6", *FAST]
    procs = [popen(args), popen(args)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    assert "Traceback" not in "".join(errs)
    rendered = [int(re.search(r"(\d+) rendered by this run", e).group(1)) for e in errs]
    assert sum(rendered) == 6, errs  # every sample rendered once, by one of them
    ids = [line["id"] for line in read_manifest(out)]
    assert sorted(ids) == [f"{i:06d}" for i in range(6)]  # each exactly once
    report = check_dataset(out)
    assert report.ok, report.problems
    assert sample_bytes(out) == sample_bytes(reference)
    assert not any((out / ".claims").iterdir()) and not any((out / ".partial").iterdir())


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_growing_the_plan_keeps_check_passing(tmp_path, reference):
    out = tmp_path / "ds"
    for n in ("1", "2"):
        r = run_cli("generate", "--out", str(out), "--num", n, *FAST)
        assert r.returncode == 0, r.stderr
    assert run_cli("check", str(out)).returncode == 0
    assert json.loads((out / "dataset.json").read_text())["num_samples"] == 2
    assert sample_bytes(out) == {k: v for k, v in sample_bytes(reference).items() if k.split("/")[1] in ("000000", "000001")}


def test_ctrl_c_stops_workers_quickly_and_keeps_what_finished(tmp_path):
    out = tmp_path / "ds"
    args = ["generate", "--out", str(out), "--num", "40", "--workers", "2", *FAST]
    # Its own process group with Ctrl-C's default disposition, as a terminal's foreground job has:
    # a child inherits an ignored SIGINT, and Python then never raises KeyboardInterrupt.
    inherited = signal.getsignal(signal.SIGINT)
    proc = popen(args, start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert wait_for(lambda: len(read_manifest(out)) >= 1, 180), proc.stderr.read()
    workers = children(proc.pid)
    t0 = time.time()
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends: the driver and its workers
    _, err = proc.communicate(timeout=60)
    took = time.time() - t0
    assert proc.returncode == 130 and took < 10, (proc.returncode, took, inherited, err)
    assert "\naquastereo generate: interrupted" in err and "Traceback" not in err, err
    assert wait_for(lambda: not any(alive(p) for p in workers), 10), "workers outlived the driver"
    done = len(read_manifest(out))
    assert done < 40 and len(list((out / "samples").iterdir())) == done  # nothing queued was rendered on
    report = check_dataset(out, recompute_lr=False)
    assert all("planned samples complete" in p for p in report.problems), report.problems


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_workers_exit_when_the_driver_is_killed(tmp_path):
    out = tmp_path / "ds"
    proc = popen(["generate", "--out", str(out), "--num", "40", "--workers", "2", *FAST])
    assert wait_for(lambda: len(read_manifest(out)) >= 1, 180)
    workers = children(proc.pid)
    assert workers
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert wait_for(lambda: not any(alive(p) for p in workers), 15), "workers outlived a killed driver"
    r = run_cli("generate", "--out", str(out), "--num", "4", *FAST)  # the claims of the dead are free again
    assert r.returncode == 0, r.stderr


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_corrupt_manifest_line_never_costs_a_sample(tmp_path):
    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "3", *FAST]) == 0
    (out / "samples" / "000002" / "my-notes.txt").write_text("mine")
    lines = (out / "manifest.jsonl").read_text().splitlines(keepends=True)
    lines[0] = "{broken\n"
    (out / "manifest.jsonl").write_text("".join(lines))
    before = sample_bytes(out)
    r = run_cli("generate", "--out", str(out), "--num", "3", *FAST)
    assert r.returncode == 2 and "manifest.jsonl:1" in r.stderr and "--repair" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and sample_bytes(out) == before
    r = run_cli("check", str(out))
    assert r.returncode == 1 and "manifest line 1" in r.stdout and "000000" in r.stdout
    r = run_cli("check", str(out), "--repair")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "re-derived 1" in r.stdout and sample_bytes(out) == before
    assert run_cli("generate", "--out", str(out), "--num", "3", *FAST).returncode == 0
    assert sample_bytes(out) == before  # nothing was rendered again or removed


def test_file_system_errors_while_resuming_are_one_line(tmp_path, monkeypatch, capsys):
    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "1", *FAST]) == 0

    def read_only(*_a, **_k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(DatasetStore, "_write_plan", read_only)
    capsys.readouterr()
    assert main(["generate", "--out", str(out), "--num", "2", *FAST]) == 2
    err = capsys.readouterr().err
    assert "cannot write" in err and "Read-only" in err
    monkeypatch.undo()
    monkeypatch.setattr(DatasetStore, "commit", lambda *a, **k: read_only())
    assert main(["generate", "--out", str(out), "--num", "2", *FAST]) == 2
    err = capsys.readouterr().err
    assert "cannot write sample 000001" in err
    assert len(read_manifest(out)) == 1


def _folder_source(root: Path, pairs: int, bad: str | None = None):
    from aquastereo.io import write_pfm, write_png

    rng = np.random.default_rng(0)
    for sub in ("left", "right", "disparity"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for k in range(pairs):
        img = rng.random((30, 40, 3)).astype(np.float32)
        disp = np.full((30, 40), 4.0, np.float32)
        right = img
        if bad == "size" and k == pairs - 1:
            right = img[:, :38]
        if bad == "far" and k == 0:
            disp = np.full((30, 40), 500.0, np.float32)
        write_png(root / "left" / f"p{k}.png", img)
        write_png(root / "right" / f"p{k}.png", right)
        write_pfm(root / "disparity" / f"p{k}.pfm", disp)
    (root / "calib.txt").write_text("cam0=[100 0 20; 0 100 15; 0 0 1]\nbaseline=100\n")


@pytest.mark.parametrize("bad,word", [("size", "differ in size"), ("far", "no pixel lands inside")])
def test_bad_source_pairs_are_refused_before_anything_is_written(tmp_path, bad, word):
    src = tmp_path / "src"
    _folder_source(src, 3, bad)
    out = tmp_path / "out"
    r = run_in_process("generate", "--out", str(out), "--num", "3", "--renderer", "analytic",
                       "--source", f"folder:{src}")
    assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_record_is_strict_json_with_the_seeds_used(tmp_path):
    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "2", "--sweep", "turbidity=0,1", *FAST]) == 0

    def no_constants(text):
        raise ValueError(f"non-strict JSON constant {text}")

    for line in (out / "manifest.jsonl").read_text().splitlines():
        json.loads(line, parse_constant=no_constants)
    metas = [json.loads((out / "samples" / f"{i:06d}" / "meta.json").read_text(), parse_constant=no_constants)
             for i in range(4)]
    assert [m["seed"]["base_index"] for m in metas] == [0, 0, 1, 1]  # a sweep's values share the base sample
    assert metas[0]["seed"]["render_seed"] == metas[1]["seed"]["render_seed"] != metas[2]["seed"]["render_seed"]
    assert metas[0]["repaired_pixels"] == {"non_finite_set_to_0": {"left": 0, "right": 0}}
    assert set(metas[0]["files"]) == {"left.png", "right.png", "left.exr", "right.exr", "clean_left.png",
                                      "clean_right.png", "disparity.pfm", "valid.png", "observable.png"}


_NO_RAY = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                             reason="Ray is not installed (pip install -e '.[ray]'): its address checks need it")
BAD = [
    (["--executor", "dask"], "--executor"),
    (["--ray-address", "127.0.0.1:6379"], "--executor ray"),
    pytest.param(["--executor", "ray", "--ray-address", "127.0.0.1:1"], "127.0.0.1:1", marks=_NO_RAY),
    pytest.param(["--executor", "ray", "--ray-address", "nonsense"], "HOST:PORT", marks=_NO_RAY),
    (["--scale", "0"], "--scale"),
]


@pytest.mark.parametrize("extra,word", BAD)
def test_bad_run_flags(tmp_path, extra, word):
    out = tmp_path / "never"
    r = run_cli("generate", "--out", str(out), *FAST, *extra)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and word in r.stderr, r.stderr
    assert not out.exists()


def _exit_and_heavy_imports(argv: list[str]) -> str:
    """Run ``main(argv)`` in a fresh interpreter: "EXIT [heavy modules imported]"."""
    code = ("import sys; from aquastereo.cli import main\ntry:\n    rc = main(%r)\nexcept SystemExit as e:\n"
            "    rc = e.code\nprint(rc, [m for m in ('torch', 'mitsuba', 'colour', 'ray') if m in sys.modules])"
            % argv)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr


def test_bad_flags_are_refused_before_the_heavy_imports(tmp_path):
    assert _exit_and_heavy_imports(["generate", "--out", str(tmp_path / "x"), "--scale", "0"]) == "2 []"


def test_check_and_help_start_without_the_heavy_imports(tmp_path):
    """issue 27: check looks at the folder, and --help answers, before torch or colour-science is imported."""
    assert _exit_and_heavy_imports(["check", str(tmp_path / "nothing")]) == "2 []"
    assert _exit_and_heavy_imports(["--help"]) == "0 []"


def test_executor_ray_without_ray_says_how_to_install(tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from aquastereo.cli import main;"
            f"sys.exit(main(['generate', '--out', {str(tmp_path / 'x')!r}, '--renderer', 'analytic',"
            "'--source', 'procedural:32x32', '--executor', 'ray']))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 2 and "pip install -e '.[ray]'" in r.stderr and not (tmp_path / "x").exists(), r.stderr


def test_a_ray_node_that_does_not_start_is_one_line(tmp_path, monkeypatch, capsys):
    """issue 27, T2: Ray's bare start-up Exception becomes one line and exit 2; nothing is rendered."""
    ray = pytest.importorskip("ray")
    from aquastereo.cli import main

    def timed_out(**_):
        raise Exception("The current node timed out during startup. This could happen because some of the Ray "
                        "processes failed to startup.")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", timed_out)
    out = tmp_path / "x"
    assert main(["generate", "--out", str(out), "--executor", "ray", *FAST]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "could not start a local Ray node: The current node timed out" in err[0]
    assert not list((out / "samples").iterdir())


def test_a_null_break_px_and_a_manifest_folder_are_one_line(tmp_path, capsys):
    """issue 27, T5 and T6: check reports a store whose lines hold nulls, and refuses a manifest that is a folder."""
    from aquastereo.cli import main

    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "1", *FAST]) == 0
    manifest = out / "manifest.jsonl"
    line = json.loads(manifest.read_text())
    line["lr_consistency"]["break_px"] = None  # as a repair writes a NaN
    manifest.write_text(json.dumps(line) + "\n")
    capsys.readouterr()
    for _ in range(2):  # and every later check too
        code = main(["check", str(out), "--json"])
        report = json.loads(capsys.readouterr().out)
        assert code in (0, 1) and report["samples"] == 1
    manifest.unlink()
    manifest.mkdir()
    assert main(["check", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "manifest.jsonl is not a file" in err[0]


def test_a_rerun_notices_damage_and_renders_it_again_keeping_the_evidence(tmp_path, capsys):
    """issue 27, D4: truncated or deleted files (sizes), or changed bytes (--verify): moved aside, re-rendered."""
    from aquastereo.cli import main

    out = tmp_path / "ds"
    args = ["generate", "--out", str(out), "--num", "3", *FAST]
    assert main(args) == 0
    samples = out / "samples"
    original = {p.relative_to(samples): p.read_bytes() for p in samples.rglob("*") if p.is_file()}
    png = samples / "000001" / "left.png"
    png.write_bytes(png.read_bytes()[:100])  # truncated
    (samples / "000000" / "valid.png").unlink()  # deleted
    flipped = samples / "000002" / "disparity.pfm"
    data = bytearray(flipped.read_bytes())
    data[-1] ^= 0xFF  # same size, other bytes: only --verify sees it
    flipped.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "2 damaged samples (000000: valid.png is missing, ...) moved to" in err
    assert main(args + ["--verify"]) == 0
    assert "1 damaged sample (000002: disparity.pfm does not match its sha256) moved to" in capsys.readouterr().err
    now = {p.relative_to(samples): p.read_bytes() for p in samples.rglob("*") if p.is_file()}
    assert now == original  # rendered again, the same bytes
    aside = sorted(p.name.split(".")[0] for p in (out / ".damaged").iterdir())
    assert aside == ["000000", "000001", "000002"]
    for folder in (out / ".damaged").iterdir():
        assert json.loads((folder / "manifest-line.json").read_text())["id"] == folder.name.split(".")[0]
    assert len(list(out.glob("manifest.jsonl.bak-*"))) == 2
    assert main(["check", str(out)]) == 0


def test_a_lost_dataset_json_is_rebuilt_from_the_samples(tmp_path, capsys):
    """issue 27, D5: check --repair writes dataset.json from the samples' records; the set resumes and grows."""
    from aquastereo.cli import main

    out = tmp_path / "ds"
    args = ["generate", "--out", str(out), "--num", "2", *FAST]
    assert main(args) == 0
    identity = json.loads((out / "dataset.json").read_text())["identity"]
    (out / "dataset.json").unlink()
    assert main(["check", str(out)]) == 2
    capsys.readouterr()
    assert main(["check", str(out), "--repair"]) == 0
    assert "rebuilt dataset.json from the records of 2 samples" in capsys.readouterr().out
    rebuilt = json.loads((out / "dataset.json").read_text())
    assert rebuilt["identity"] == identity and rebuilt["num_samples"] == 2
    assert main(args) == 0
    assert "0 rendered by this run" in capsys.readouterr().err
    assert main(["generate", "--out", str(out), "--num", "3", *FAST]) == 0
    assert len((out / "manifest.jsonl").read_text().splitlines()) == 3


def test_more_workers_than_cpus_is_a_warning(tmp_path):
    many = str((os.cpu_count() or 1) + 1)
    r = run_cli("generate", "--out", str(tmp_path / "ds"), "--num", "1", "--workers", many, *FAST)
    assert r.returncode == 0 and f"--workers {many} is more than" in r.stderr, r.stderr


def _ray_task_pids() -> list[int]:
    pids = []
    for cmd in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            text = cmd.read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text.startswith("ray::_work"):
            pids.append(int(cmd.parent.name))
    return pids


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_ray_survives_a_killed_worker_and_writes_the_same_bytes(tmp_path, reference):
    pytest.importorskip("ray")
    out = tmp_path / "ds"
    proc = popen(["generate", "--out", str(out), "--num", "6", "--executor", "ray", "--workers", "2", *FAST])
    assert wait_for(lambda: bool(_ray_task_pids()) or proc.poll() is not None, 180), proc.stderr.read()
    killed = _ray_task_pids()[:1]
    for pid in killed:
        os.kill(pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert killed, "no Ray task was seen running"
    assert sorted(line["id"] for line in read_manifest(out)) == [f"{i:06d}" for i in range(6)]
    report = check_dataset(out)
    assert report.ok, report.problems
    assert sample_bytes(out) == sample_bytes(reference)


def test_check_reports_a_line_without_its_disparity_and_the_loader_a_missing_mask(tmp_path):
    from aquastereo.stereo.datasets import open_dataset
    from aquastereo.errors import InputError

    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "1", *FAST]) == 0
    line = json.loads((out / "manifest.jsonl").read_text())
    (out / "samples" / "000000" / "valid.png").unlink()
    with pytest.raises(InputError, match="missing .*valid.png"):
        open_dataset(f"aquastereo:{out}")[0]  # never read as "all valid"
    del line["files"]["disparity.pfm"]
    (out / "manifest.jsonl").write_text(json.dumps(line) + "\n")
    r = run_cli("check", str(out))
    assert r.returncode == 1 and "lists no disparity.pfm" in r.stdout and "missing valid.png" in r.stdout, r.stdout + r.stderr


@pytest.fixture
def read_only_mount(tmp_path):
    """``(source, view)``: ``view`` shows ``source`` through a read-only bind mount (skipped where mounting
    is not allowed, e.g. without root)."""
    src, view = tmp_path / "src", tmp_path / "view"
    src.mkdir()
    view.mkdir()

    def mount():
        ok = subprocess.run(["mount", "--bind", str(src), str(view)], capture_output=True).returncode == 0
        if ok and subprocess.run(["mount", "-o", "remount,bind,ro", str(view)], capture_output=True).returncode:
            subprocess.run(["umount", str(view)], capture_output=True)
            ok = False
        if not ok:
            pytest.skip("a read-only bind mount needs root and mount(8)")

    yield src, view, mount
    subprocess.run(["umount", str(view)], capture_output=True)


def test_a_complete_dataset_on_a_read_only_mount_is_reused_and_nothing_is_written(read_only_mount, capsys):
    src, view, mount = read_only_mount
    assert main(["generate", "--out", str(src / "ds"), "--num", "2", *FAST]) == 0
    before = sample_bytes(src / "ds")
    mount()
    capsys.readouterr()
    assert main(["generate", "--out", str(view / "ds"), "--num", "2", *FAST]) == 0
    assert "2 samples complete in" in capsys.readouterr().err
    assert sample_bytes(src / "ds") == before
    # more samples than it holds: one line, exit 2, nothing written
    assert main(["generate", "--out", str(view / "ds"), "--num", "3", *FAST]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "read-only file system and lacks 1 of the 3 planned samples" in err[0]
    report = check_dataset(view / "ds")
    assert report.ok and report.samples == 2, report.problems
    assert sample_bytes(src / "ds") == before


def test_booleans_have_one_form_and_the_older_on_off_spelling_still_reads(capsys):
    """--x / --no-x everywhere; --lr-module on|off (the older spelling) gives the same with a one-line note."""
    from aquastereo.cli import build_parser

    parse = build_parser().parse_args
    base = ["generate", "--out", "x"]
    assert parse(base).denoise is True and parse(base + ["--no-denoise"]).denoise is False
    assert parse(base).progress is True and parse(base + ["--no-progress"]).progress is False
    assert parse(base + ["--no-lr-module"]).lr_module is False and parse(base + ["--lr-module"]).lr_module is True
    assert parse(base).lr_module is None  # not given: the refiner's default
    assert capsys.readouterr().err == ""
    assert parse(base + ["--lr-module", "off"]).lr_module is False
    assert parse(base + ["--lr-module", "on"]).lr_module is True
    notes = capsys.readouterr().err.strip().splitlines()
    assert notes == ["note: '--lr-module off' is the older spelling of --no-lr-module",
                     "note: '--lr-module on' is the older spelling of --lr-module"]
    with pytest.raises(SystemExit) as exc:
        parse(base + ["--lr-module", "maybe"])
    assert exc.value.code == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1
    with pytest.raises(SystemExit):
        parse(base + ["--executor", "cluster"])  # a choice, not free text
    assert parse(["predict", "l.png", "r.png", "--checkpoint", "c", "--out", "o", "--no-ply"]).ply is False


def test_the_cli_reference_in_docs_is_what_the_parser_says():
    """docs/cli.md is generated from the parser (see aquastereo.cli.reference_markdown): regenerate it
    when a flag changes."""
    from aquastereo.cli import reference_markdown

    doc = Path(__file__).resolve().parents[1] / "docs" / "cli.md"
    assert doc.read_text() == reference_markdown(), "docs/cli.md is stale: regenerate it (see reference_markdown)"
