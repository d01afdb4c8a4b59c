"""The main job end to end: determinism, resume after SIGKILL, bad input, check."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aquastereo.cli import main
from aquastereo.check import check_dataset
from aquastereo.errors import InputError
from clirun import run_in_process
from aquastereo.io.store import read_manifest

CLI = [sys.executable, "-m", "aquastereo.cli"]
FAST = ["--renderer", "analytic", "--source", "procedural:48x64"]
# one fixed water: the light model is built once per process (random conditions build one per sample)
FIXED = [*FAST, "--water", "IB", "--depth-m", "5"]


def run_cli(*args, **kw):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(CLI + list(args), capture_output=True, text=True, env=env, **kw)


def sample_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / "samples").rglob("*")) if p.is_file()}


def test_same_command_twice_gives_identical_files(tmp_path):
    for name in ("a", "b"):
        assert main(["generate", "--out", str(tmp_path / name), "--num", "3", "--seed", "7", *FAST]) == 0
    a, b = sample_bytes(tmp_path / "a"), sample_bytes(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) == 3 * 10
    assert all(a[k] == b[k] for k in a)
    strip = lambda lines: [{k: v for k, v in line.items() if k != "timings"} for line in lines]  # noqa: E731
    assert strip(read_manifest(tmp_path / "a")) == strip(read_manifest(tmp_path / "b"))
    assert (tmp_path / "a" / "contact_sheet.png").read_bytes() == (tmp_path / "b" / "contact_sheet.png").read_bytes()


def test_different_seed_gives_different_conditions():
    """The plan (what the manifest records of each sample) draws other conditions from another seed, the
    same ones from the same seed (the rendered files of the same plan are compared byte for byte above)."""
    from aquastereo.generate import GenerateConfig, plan

    def conditions(seed):
        cfg = GenerateConfig(out="unused", source="procedural:48x64", num=4, seed=seed, renderer="analytic",
                             prompt="random")
        return [item.condition for item in plan(cfg, None)]

    assert conditions(1) == conditions(1)
    assert all(a != b for a, b in zip(conditions(1), conditions(2)))


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_sigkill_then_rerun_completes_without_partials(tmp_path):
    out = tmp_path / "ds"
    args = ["generate", "--out", str(out), "--num", "8", "--source", "procedural:96x128", "--renderer", "analytic",
            "--water", "IB", "--depth-m", "5"]
    proc = subprocess.Popen(CLI + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(read_manifest(out)) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = len(read_manifest(out))
    assert 2 <= killed_at < 8, "the run should have been killed part-way"
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr
    lines = read_manifest(out)
    assert [line["id"] for line in lines] == [f"{i:06d}" for i in range(8)]
    report = check_dataset(out)
    assert report.ok, report.problems
    assert not (out / ".partial").exists() or not any((out / ".partial").iterdir())


def test_check_finds_corruption_and_orphans(tmp_path):
    out = tmp_path / "ds"
    main(["generate", "--out", str(out), "--num", "2", *FIXED])
    assert check_dataset(out).ok
    target = out / "samples" / "000001" / "left.png"
    target.write_bytes(target.read_bytes()[:-10] + b"0123456789")
    (out / "samples" / "stray").mkdir()
    report = check_dataset(out, recompute_lr=False)
    assert any("checksum mismatch" in p and "000001" in p for p in report.problems)
    assert any("orphan" in p for p in report.problems)
    assert run_in_process("check", str(out)).returncode == 1


def test_sweep_keeps_geometry_and_other_parameters(tmp_path):
    out = tmp_path / "sw"
    assert main(["generate", "--out", str(out), "--num", "1", "--water", "IB", "--depth-m", "4",
                 "--sweep", "turbidity=0,1,3", *FAST]) == 0
    lines = read_manifest(out)
    assert [line["condition"]["turbidity"] for line in lines] == [0.0, 1.0, 3.0]
    others = [{k: v for k, v in line["condition"].items() if k != "turbidity"} for line in lines]
    assert others[0] == others[1] == others[2]
    disp = {line["files"]["disparity.pfm"]["sha256"] for line in lines}
    assert len(disp) == 1  # same geometry
    meta = [json.loads((out / "samples" / line["id"] / "meta.json").read_text()) for line in lines]
    assert meta[0]["optics"]["b"][1] == 0.0 and meta[2]["optics"]["b"][1] > meta[1]["optics"]["b"][1]
    # more turbidity, more veil over less direct light: the far wall's texture contrast falls
    from aquastereo.io import read_exr, read_pfm

    contrast = []
    for line in lines:
        folder = out / "samples" / line["id"]
        radiance = read_exr(folder / "left.exr").mean(axis=2)  # the exposure gain cancels in std / mean
        d = read_pfm(folder / "disparity.pfm")
        far = radiance[np.isfinite(d) & (d < np.nanpercentile(d, 20))]
        contrast.append(far.std() / far.mean())
    assert contrast[0] > contrast[1] > contrast[2], contrast


def test_turbidity_brightens_the_far_veil(tmp_path):
    """More scattering, brighter veil: the far pixels get brighter, and more so than the near ones.

    In Jerlov II at 4 m, c >= 0.45/m at turbidity 1 and the far wall is 9-16 m away, so its own
    light reaches the camera unscattered by exp(-c r) < 2 %: the far pixels are mostly veil and
    forward-scattered light, and tripling b (turbidity 1 -> 3) raises them (seed 0: 1.23x; 1.30x
    before the light at depth came from the same a, b, g, which dims faster with turbidity, and the
    scene went on past the frame). The near pixels (a few metres) are mostly their surface's light,
    which more turbidity dims while it adds veil, so their brightness moves less (1.03x). Radiance is
    read back from left.exr over the exposure gain recorded in meta.json.
    """
    from aquastereo.io import read_exr, read_pfm

    out = tmp_path / "sw"
    assert main(["generate", "--out", str(out), "--num", "1", "--water", "II", "--depth-m", "4",
                 "--sweep", "turbidity=1,3", *FAST]) == 0
    lines = read_manifest(out)
    assert [line["condition"]["turbidity"] for line in lines] == [1.0, 3.0]
    assert len({json.dumps({k: v for k, v in line["condition"].items() if k != "turbidity"}, sort_keys=True)
                for line in lines}) == 1  # everything else equal
    assert len({line["files"]["disparity.pfm"]["sha256"] for line in lines}) == 1  # the same geometry
    means = []
    for line in lines:
        folder = out / "samples" / line["id"]
        gain = json.loads((folder / "meta.json").read_text())["exposure_gain"]
        radiance = read_exr(folder / "left.exr").mean(axis=2) / gain  # undo the automatic exposure
        d = read_pfm(folder / "disparity.pfm")
        far, near = d < np.nanpercentile(d, 20), d > np.nanpercentile(d, 80)  # small disparity: far
        means.append((radiance[far].mean(), radiance[near].mean()))
    (far1, near1), (far3, near3) = means
    assert far3 > 1.15 * far1, means
    assert far3 / far1 > 1.1 * (near3 / near1), means


BAD = [
    (["--num", "0"], "--num"),
    (["--water", "XII"], "water"),
    (["--prompt", "no-such-prompt"], "prompt"),
    (["--sweep", "colour=1,2"], "colour"),
    (["--sweep", "turbidity=1,-1"], "turbidity"),
    (["--sweep", "depth_m=-2"], "depth"),
    (["--depth-m", "-1"], "depth"),
    (["--source", "folder:/nonexistent/x"], "not found"),
    (["--source", "nonsense"], "unknown source"),
    (["--iop-source", "nope"], "iop source"),
    (["--g", "1.5"], "g must"),
    (["--iops", "/nonexistent.json"], "--iops"),
    (["--sweep", "sun_zenith_deg=95"], "sun_zenith_deg"),
    (["--g", "-1"], "g must"),
    (["--veil", "volumetric"], "--renderer mitsuba"),
    (["--device", "tpu"], "--device must be cpu or cuda"),
    (["--renderer", "mitsuba", "--veil", "volumetric", "--water", "IB", "--depth-m", "0.2", "--lights", "sun"],
     "sea surface"),
]


@pytest.mark.parametrize("extra,word", BAD)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, extra, word):
    out = tmp_path / "never"
    r = run_in_process("generate", "--out", str(out), "--renderer", "analytic", *extra)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr and word.lower() in lines[0].lower(), r.stderr
    assert not out.exists()


@pytest.mark.parametrize("extra,word", [BAD[0], BAD[10]])  # an argparse refusal, a refusal of the run
def test_bad_input_through_the_real_command(tmp_path, extra, word):
    """The same, through ``python -m aquastereo.cli`` in its own process (the cases above run in this one)."""
    out = tmp_path / "never"
    r = run_cli("generate", "--out", str(out), "--renderer", "analytic", *extra)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1 and word.lower() in lines[0].lower(), r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


def _write_folder(root: Path, left, right, disp, calib_text="cam0=[100 0 20; 0 100 15; 0 0 1]\nbaseline=100\n"):
    from aquastereo.io import write_pfm, write_png

    for sub in ("left", "right", "disparity"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    write_png(root / "left" / "p.png", left)
    write_png(root / "right" / "p.png", right)
    write_pfm(root / "disparity" / "p.pfm", disp)
    (root / "calib.txt").write_text(calib_text)


@pytest.mark.parametrize("case,word", [
    ("size", "differ in size"), ("shape", "shape"), ("nan", "no valid pixel"),
    ("negative", "negative"), ("baseline", "baseline"), ("focal", "focal"), ("unreadable", "cannot read"),
])
def test_bad_folder_sources(tmp_path, case, word):
    img = np.random.default_rng(0).random((30, 40, 3)).astype(np.float32)
    disp = np.full((30, 40), 4.0, np.float32)
    right, calib = img, "cam0=[100 0 20; 0 100 15; 0 0 1]\nbaseline=100\n"
    if case == "size":
        right = img[:, :38]
    elif case == "shape":
        disp = disp[:20]
    elif case == "nan":
        disp = disp * np.nan
    elif case == "negative":
        disp = -disp
    elif case == "baseline":
        calib = "cam0=[100 0 20; 0 100 15; 0 0 1]\nbaseline=0\n"
    elif case == "focal":
        calib = "cam0=[-100 0 20; 0 100 15; 0 0 1]\nbaseline=100\n"
    src = tmp_path / "src"
    _write_folder(src, img, right, disp, calib)
    if case == "unreadable":
        (src / "left" / "p.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    r = run_in_process("generate", "--out", str(out), "--renderer", "analytic", "--source", f"folder:{src}")
    assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_output_folder_guards(tmp_path):
    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "1", *FIXED]) == 0
    before = sample_bytes(out)
    r = run_in_process("generate", "--out", str(out), "--num", "1", "--seed", "99", *FIXED)
    assert r.returncode == 2 and "different dataset" in r.stderr
    assert sample_bytes(out) == before
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("precious")
    r = run_in_process("generate", "--out", str(other), "--num", "1", *FIXED)
    assert r.returncode == 2 and "not empty" in r.stderr
    assert (other / "notes.txt").read_text() == "precious" and len(list(other.iterdir())) == 1


def test_unwritable_output(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("mine")  # a folder cannot be made below a file, even by root
    r = run_in_process("generate", "--out", str(blocker / "ds"), "--num", "1", *FIXED)
    assert r.returncode == 2 and "cannot write" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert blocker.read_text() == "mine"


def test_workers_write_the_same_bytes(tmp_path):
    args = ["--num", "3", "--seed", "3", *FIXED]
    assert main(["generate", "--out", str(tmp_path / "one"), *args]) == 0
    assert main(["generate", "--out", str(tmp_path / "two"), "--workers", "2", *args]) == 0
    assert sample_bytes(tmp_path / "one") == sample_bytes(tmp_path / "two")


def test_user_iops_and_phase_function(tmp_path):
    iops = tmp_path / "iops.json"
    # constant spectra integrate to exactly those values in every band
    iops.write_text(json.dumps({"wavelength_nm": [400, 550, 700], "a": [0.2] * 3, "b": [0.5] * 3}))
    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "1", "--iops", str(iops), "--g", "0.8", *FAST]) == 0
    line = read_manifest(out)[0]
    assert line["condition"]["water_type"] == "custom" and line["condition"]["g"] == 0.8
    assert line["optics"]["a"] == pytest.approx([0.2] * 3) and line["optics"]["b"] == pytest.approx([0.5] * 3)


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_mitsuba_scalar_renders_are_byte_identical(tmp_path):
    # scalar_rgb is bit-reproducible; the LLVM variants differ in the last bits from run to run.
    env = dict(os.environ, PYTHONWARNINGS="ignore", AQUASTEREO_MITSUBA_VARIANT="scalar_rgb")
    for name in ("a", "b"):
        r = subprocess.run(CLI + ["generate", "--out", str(tmp_path / name), "--num", "1", "--source",
                                  "procedural:32x48", "--spp", "2", "--water", "II"], capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
    assert read_manifest(tmp_path / "a")[0]["renderer"]["variant"] == "scalar_rgb"
    assert sample_bytes(tmp_path / "a") == sample_bytes(tmp_path / "b")


def test_pseudo_ground_truth_generation_and_its_bad_input(tmp_path):
    from test_sources import _motorcycle_folder

    pairs = tmp_path / "pairs"
    _motorcycle_folder(pairs)
    out = tmp_path / "ds"
    common = ["--source", f"folder:{pairs}", "--renderer", "analytic", "--scale", "0.25", "--num", "1",
              "--water", "IB", "--depth-m", "5"]
    r = run_in_process("generate", "--out", str(out), *common)
    assert r.returncode == 2 and "--pseudo-gt" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()
    for extra, word in ((["--pseudo-gt", str(tmp_path / "none.safetensors")], "checkpoint not found"),):
        r = run_in_process("generate", "--out", str(out), *common, *extra)
        assert r.returncode == 2 and word in r.stderr, r.stderr
    r = run_in_process("generate", "--out", str(out), "--pseudo-gt", "sgbm", "--source", "procedural:32x32",
                "--renderer", "analytic")
    assert r.returncode == 2 and "folder:PATH" in r.stderr and not out.exists()
    r = run_in_process("generate", "--out", str(out), *common, "--pseudo-gt", "sgbm")
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "samples/000000/meta.json").read_text())
    assert meta["source"]["pseudo_gt"]["method"] == "sgbm" and 0 < meta["source"]["pseudo_gt"]["masked_share"] < 1
    assert check_dataset(out).ok


def test_one_worker_builds_the_next_samples_light_model_while_it_renders(tmp_path, monkeypatch):
    """With one worker, each sample's render starts the next sample's light model in the background
    (the light model depends only on the condition, so the bytes are those of a build in turn)."""
    from aquastereo.media import light as lm

    asked = []
    real = lm.prefetch_light

    def recording(optics, depth_m, sun_zenith_deg):
        asked.append((round(float(depth_m), 6), round(float(sun_zenith_deg), 6)))
        return real(optics, depth_m, sun_zenith_deg)

    monkeypatch.setattr(lm, "prefetch_light", recording)
    out = tmp_path / "ds"
    r = run_in_process("generate", "--out", str(out), "--source", "procedural:48x64", "--renderer", "analytic",
                       "--num", "1", "--water", "IA", "--depth-m", "2", "--sweep", "sun_zenith_deg=20,40")
    assert r.returncode == 0, r.stderr
    assert asked == [(2.0, 40.0)]  # the second sample's, while the first rendered; nothing after the last
    metas = [json.loads((out / "samples" / f"{i:06d}" / "meta.json").read_text()) for i in range(2)]
    assert [m["condition"]["sun_zenith_deg"] for m in metas] == [20.0, 40.0]


def test_a_sweep_names_what_it_holds_from_a_prompts_draw():
    """``--sweep water=...`` with a random prompt holds the prompt's depth, turbidity, sun and g: it says so."""
    from aquastereo.generate import GenerateConfig, held_by_prompt, plan

    cfg = GenerateConfig(out="x", num=2, prompt="random", sweeps=["water=I,II,1C"])
    items = plan(cfg, None)
    lines = held_by_prompt(cfg, items)
    assert len(lines) == 2 and all(line.startswith("note: the sweep holds what prompt ") for line in lines)
    c = items[0].condition
    assert f"depth {c.depth_m:.2f} m" in lines[0] and f"turbidity {c.turbidity:.2f}" in lines[0]
    assert f"sun at {c.sun_zenith_deg:.1f} deg" in lines[0] and "water " not in lines[0]  # swept: not held
    assert all(it.condition.depth_m == c.depth_m for it in items[:3])  # the three water values share the draw
    fixed = GenerateConfig(out="x", num=1, prompt="random", depth_m=5.0, sweeps=["water=I,II"])
    assert "depth" not in held_by_prompt(fixed, plan(fixed, None))[0]
    assert held_by_prompt(GenerateConfig(out="x", num=1, prompt="random"), plan(cfg, None)) == []
    assert held_by_prompt(GenerateConfig(out="x", num=1, water="II", sweeps=["turbidity=1,2"]), items) == []


def test_version_and_a_quiet_generate(tmp_path, capsys):
    from aquastereo.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("aquastereo 0.")
    out = tmp_path / "quiet"
    assert main(["generate", "--out", str(out), "--source", "procedural:32x48", "--renderer", "analytic", "--num", "1",
                 "--water", "II", "--depth-m", "5", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out == ""  # nothing but the dataset
    assert (out / "manifest.jsonl").read_text().count("\n") == 1


@pytest.mark.parametrize("lights,sweep,why", [("sun", "spot_power=1,2", "the sun alone"),
                                              ("spot", "sun_zenith_deg=10,20", "the rig's spots alone")])
def test_a_sweep_the_render_ignores_exits_2_and_writes_nothing(tmp_path, capsys, lights, sweep, why):
    from aquastereo.cli import main

    out = tmp_path / "idle"
    assert main(["generate", "--out", str(out), "--source", "procedural:32x48", "--renderer", "analytic",
                 "--num", "1", "--water", "II", "--depth-m", "5", "--lights", lights, "--sweep", sweep]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and why in err[0] and "changes nothing" in err[0]
    assert not out.exists()


def test_every_verb_says_what_it_does_with_an_example_and_its_exit_codes(capsys):
    from aquastereo.cli import EXAMPLES, build_parser

    parser = build_parser()
    verbs = parser._subparsers._group_actions[0].choices
    assert set(verbs) == set(EXAMPLES)
    for name, verb in verbs.items():
        text = verb.format_help()
        assert verb.description and "example:" in text and EXAMPLES[name] in text and "exit codes:" in text, name


def test_a_run_from_a_mapping_is_the_run_the_same_flags_give(tmp_path):
    """GenerateConfig.from_dict (what the experiments runner uses) and from_args (the command line) give
    the same run; a mapping takes flag or field names and YAML's typed values."""
    from aquastereo.cli import build_parser
    from aquastereo.generate import GenerateConfig

    flags = ["--out", str(tmp_path / "a"), "--source", "procedural:32x48", "--num", "3", "--water", "II",
             "--depth-m", "7.5", "--renderer", "analytic", "--sweep", "turbidity=1,2", "--no-denoise"]
    by_flags = GenerateConfig.from_args(build_parser().parse_args(["generate", *flags]))
    by_map = GenerateConfig.from_dict({"out": str(tmp_path / "a"), "source": "procedural:32x48", "num": 3,
                                       "water": "II", "depth-m": 7.5, "renderer": "analytic",
                                       "sweep": ["turbidity=1,2"], "no_denoise": True})
    assert by_map == by_flags and by_map.spp == 1 and not by_map.denoise
    assert GenerateConfig.from_dict({"out": str(tmp_path / "b"), "renderer": "analytic"}).prompt == "random"
    for values, words in [({"out": "x", "colour": 1}, "unknown key colour"),
                          ({"out": "x", "num": "many"}, "num must be a whole number"),
                          ({"out": "x", "renderer": "raytracer"}, "--renderer must be one of"),
                          ({"out": "x", "lr-module": "on"}, "--lr-module is for the diffusion refiner"),
                          ({"source": "procedural:8x8"}, "'out' names no dataset folder")]:
        with pytest.raises(InputError, match=words):
            GenerateConfig.from_dict(values)


def test_the_experiments_runner_calls_generate_not_the_command_line():
    import ast

    tree = ast.parse((Path(__file__).resolve().parents[1] / "aquastereo" / "experiments" / "runner.py").read_text())
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    assert "cli" not in {m.lstrip(".") for m in imported} and "generate" in {m.lstrip(".") for m in imported}
