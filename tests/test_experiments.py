"""Experiments as data: spec validation, the cached runner, deterministic reports, the paper's numbers."""

import json
import re
from pathlib import Path

import pytest
import yaml

from aquastereo.cli import main
from aquastereo.errors import InputError
from aquastereo.experiments.spec import load_spec, parse_spec

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT.parent / "shared" / "paper" / "aquastereo-paper.tex"
TINY_MODEL = {"preset": "small", "hidden_dim": 32, "train_iters": 2, "test_iters": 2, "context_channels": [16, 24, 32]}


def tiny_spec(steps_a=1, steps_b=1):
    train = {"model": TINY_MODEL, "train": ["@uw"], "steps": steps_a, "batch_size": 1, "crop": [64, 96],
             "workers": 0, "log_every": 1, "save_every": 1000}
    return {
        "name": "tiny", "title": "tiny", "inputs": {"elsewhere": "a dataset root that may be absent"},
        "scales": {"smoke": {}},
        "datasets": {
            "uw": {"generate": {"source": "procedural:64x96", "num": 1, "seed": 3, "renderer": "analytic",
                                "water": "II", "depth-m": 5}},
            "clean": {"clean_of": "uw"},
            "far": {"spec": "uwstereo:${elsewhere}"},
        },
        "models": {"a": {"train": train}, "b": {"train": {**train, "train": ["@clean"], "steps": steps_b}}},
        "table": {"columns": [{"name": "UW", "dataset": "uw"}, {"name": "Far", "dataset": "far"}],
                  "rows": [{"label": "A", "model": "a", "paper": {"UW": [1.0, 2.0]}}, {"label": "B", "model": "b"},
                           {"label": "SGBM", "method": "sgbm"}]},
        "conclusions": [{"says": "A beats B", "better": "A", "than": "B", "column": "UW"}],
    }


def write(tmp_path, spec, name="spec.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


# --- validation -------------------------------------------------------------------------------


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.update(colour="x"), "unknown keys colour"),
    (lambda s: s.pop("table"), "missing 'table'"),
    (lambda s: s["models"]["a"].update(checkpoint="x.safetensors"), "give exactly one of"),
    (lambda s: s["models"].update(uw={"checkpoint": "x"}), "names both a dataset and a model"),
    (lambda s: s["models"]["a"]["train"].update(train=["@nothing"]), "@nothing names no dataset or model"),
    (lambda s: s["table"]["rows"].append({"label": "A", "model": "a"}), "a label is given twice"),
    (lambda s: s["table"]["rows"][0].update(model="zzz"), "model 'zzz' is not defined"),
    (lambda s: s["table"]["rows"][0]["paper"].update(Nope=[1, 2]), "no column 'Nope'"),
    (lambda s: s["datasets"]["far"].update(spec="uwstereo:${undeclared}"), "is not declared under inputs"),
    (lambda s: s["conclusions"][0].update(better="Q"), "better names no row label"),
    (lambda s: (s["table"].update(protocol="middlebury"), s["conclusions"][0].update(metric="d1")),
     "metric 'd1': the table's protocol reports epe and bad2.0"),
])
def test_bad_specs_are_refused_in_one_line(edit, message):
    spec = tiny_spec()
    edit(spec)
    with pytest.raises(InputError, match=re.escape(message)):
        parse_spec(spec, "spec")


def test_cycles_and_keys_given_twice_are_refused(tmp_path):
    spec = tiny_spec()
    spec["models"]["a"] = {"distill": {"teacher": "@b", "train": ["@uw"]}}
    spec["models"]["b"] = {"distill": {"teacher": "@a", "train": ["@uw"]}}
    with pytest.raises(InputError, match="a cycle: a -> b -> a"):
        parse_spec(spec, "spec")
    text = "name: x\ndatasets:\n  uw: {spec: middlebury-motorcycle}\n  uw: {spec: middlebury-motorcycle}\nmodels: {}\ntable: {rows: []}\n"
    (tmp_path / "dup.yaml").write_text(text)
    with pytest.raises(InputError, match="line 4: 'uw' is given twice"):
        load_spec(tmp_path / "dup.yaml")


def test_bad_spec_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    spec = tiny_spec()
    spec["models"]["a"]["train"]["learning_rate"] = 1.0  # a bad training config is a bad spec
    path = write(tmp_path, spec)
    out = tmp_path / "run"
    assert main(["experiment", "run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown fields: learning_rate" in err[0]
    assert not out.exists()
    assert main(["experiment", "run", str(write(tmp_path, tiny_spec())), "--out", str(out), "--input", "nope=1"]) == 2
    assert "declares no such input" in capsys.readouterr().err
    assert not out.exists()


def test_reports_name_the_protocols_outlier_rate_and_read_old_results():
    """Under a bad-N protocol the cells hold ``bad2.0``; results and cached evaluations with ``d1`` still read."""
    from aquastereo.experiments.report import csv_text, latex, markdown
    from aquastereo.experiments.runner import evaluate_conclusions, upgrade_cells

    raw = tiny_spec()
    raw["table"]["protocol"] = "middlebury"
    raw["conclusions"][0]["metric"] = "bad2.0"
    spec = parse_spec(raw, "spec")
    new = {"A": {"UW": {"epe": 1.5, "bad2.0": 7.25, "n": 1}, "Far": {"not_run": "missing input elsewhere"}},
           "B": {"UW": {"epe": 2.5, "bad2.0": 9.5, "n": 1}}}
    old = {"A": {"UW": {"epe": 1.5, "d1": 7.25, "n": 1}, "Far": {"not_run": "missing input elsewhere"}},
           "B": {"UW": {"epe": 2.5, "d1": 9.5, "n": 1}}}  # as written before the key existed
    assert upgrade_cells(old, "bad2.0") == new and upgrade_cells(old, "d1") == old
    cached = {"splits": {"Coral": {"epe": 1.0, "d1": 3.0, "n": 2}}, "total": {"epe": 1.0, "d1": 3.0, "n": 2}}
    assert upgrade_cells(cached, "bad2.0")["total"] == {"epe": 1.0, "bad2.0": 3.0, "n": 2}
    assert evaluate_conclusions(spec, new)[0]["verdict"] == "holds"
    for cells in (new, old):
        results = {"scale": "smoke", "cells": cells, "extras": {}, "conclusions": []}
        md = markdown(spec, results)
        assert "| Method | UW EPE | UW bad-2.0 | Far EPE | Far bad-2.0 |" in md and "D1" not in md
        assert "| A (ours) | 1.500 | 7.250 |" in md and "| A (paper) | 1.000 | 2.000 |" in md
        assert r"EPE$\downarrow$ & bad-2.0$\downarrow$" in latex(spec, results)
        rows = csv_text(spec, results).splitlines()
        assert rows[0] == "row,source,column,epe,bad2.0,note" and "A,ours,UW,1.5,7.25," in rows


def test_seeds_give_mean_and_spread_and_a_claim_inside_the_spread_is_within_noise():
    """A cell over seeds is the mean with the sample standard deviation; a claim holds only past the spreads."""
    from aquastereo.experiments.report import markdown
    from aquastereo.experiments.runner import evaluate_conclusions, seed_cell

    spec = parse_spec(tiny_spec(), "spec")
    a = seed_cell([{"epe": 1.0, "bad3.0": 10.0, "n": 1}, {"epe": 2.0, "bad3.0": 20.0, "n": 1}, {"epe": 3.0, "bad3.0": 30.0, "n": 1}])
    assert a["epe"] == pytest.approx(2.0) and a["spread"]["epe"] == pytest.approx(1.0)  # sqrt(((1)^2+0+1)/2)
    assert a["bad3.0"] == pytest.approx(20.0) and a["spread"]["bad3.0"] == pytest.approx(10.0) and len(a["seeds"]) == 3
    assert "not_run" in seed_cell([{"epe": 1.0, "n": 1}, {"not_run": "missing input x"}])

    def verdict(b_epe):
        b = seed_cell([{"epe": b_epe - 1, "bad3.0": 0.0, "n": 1}, {"epe": b_epe, "bad3.0": 0.0, "n": 1},
                       {"epe": b_epe + 1, "bad3.0": 0.0, "n": 1}])
        return evaluate_conclusions(spec, {"A": {"UW": a}, "B": {"UW": b}}, {"UW": "real"})[0]

    # spreads 1 and 1 combine to sqrt(2) = 1.414: B worse by 1.5 holds, by 1.0 is within noise, by -1.5 does not
    assert verdict(3.5)["verdict"] == "holds" and verdict(3.5)["noise"] == pytest.approx(2 ** 0.5)
    assert verdict(3.0)["verdict"] == "within noise"
    assert verdict(0.5)["verdict"] == "does not hold"
    assert verdict(3.5)["column_data"] == "real"
    results = {"scale": "smoke", "seeds": 3, "cells": {"A": {"UW": a}, "B": {"UW": a}}, "extras": {},
               "conclusions": [verdict(3.0)]}
    md = markdown(spec, results)
    assert "Mean ± spread over 3 seeds" in md and "| A | 2.000 ± 1.000 / 20.0 ± 10.0 |" in md
    assert "**within noise**" in md


def test_a_real_water_root_its_loader_cannot_read_exits_2(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["experiment", "run", "cpu-training-sets", "--scale", "smoke", "--out", str(out), "--no-progress",
            "--input", f"real=squid:{tmp_path / 'no-such-root'}"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "real" in err[0] and "squid" in err[0]
    assert not out.exists()


# --- running, caching, reports ---------------------------------------------------------------------


def test_run_caches_steps_reruns_only_what_changed_and_reports_deterministically(tmp_path, capsys):
    out = tmp_path / "run"
    path = write(tmp_path, tiny_spec())
    assert main(["experiment", "run", str(path), "--out", str(out), "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["cells"]["A"]["UW"]) == {"epe", "bad3.0", "n"}  # protocol paper: the authors' bad-3.0
    assert "missing input elsewhere" in results["cells"]["A"]["Far"]["not_run"]
    assert results["cells"]["SGBM"]["UW"]["epe"] > 0
    assert results["conclusions"][0]["verdict"] in ("holds", "does not hold")
    report = (out / "report.md").read_text()
    assert "| A (ours) |" in report and "| A (paper) | 1.000 | 2.000 |" in report and "Far: not run: dataset far: missing input elsewhere" in report
    assert "time" not in json.dumps(results)
    steps = sorted(p.name for p in (out / "steps").iterdir())
    model_a = next(out.glob("steps/model-a-*"))
    stamp = (model_a / "final.safetensors").stat().st_mtime_ns
    evals = sorted(out.glob("steps/eval-*.json"))

    # a rerun without --resume is refused; with it, nothing is redone
    assert main(["experiment", "run", str(path), "--out", str(out)]) == 2
    capsys.readouterr()
    assert main(["experiment", "run", str(path), "--out", str(out), "--resume", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "model a: cached" in err and "model b: cached" in err and "data uw: cached" in err
    assert sorted(p.name for p in (out / "steps").iterdir()) == steps

    # change model b: only b trains again and only its row is evaluated again
    path = write(tmp_path, tiny_spec(steps_b=2))
    assert main(["experiment", "run", str(path), "--out", str(out), "--resume", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "model a: cached" in err and "model b: training 2 steps" in err
    assert "evaluating b on uw" in err and "evaluating a on" not in err
    assert (model_a / "final.safetensors").stat().st_mtime_ns == stamp
    assert len(sorted(out.glob("steps/eval-*.json"))) == len(evals) + 1
    assert len(list(out.glob("steps/model-b-*"))) == 2  # the old run is kept, not deleted

    # the report is a pure function of the results
    first = (out / "report.md").read_bytes()
    assert main(["experiment", "report", str(out)]) == 0
    assert (out / "report.md").read_bytes() == first
    csv = (out / "report.csv").read_text().splitlines()
    assert csv[0] == "row,source,column,epe,bad3.0,note" and any(l.startswith("A,paper,UW,1.0,2.0") for l in csv)
    assert "\\begin{tabular}" in (out / "report.tex").read_text()


def test_a_checkpoint_that_is_not_the_named_network_exits_2(tmp_path, capsys):
    from aquastereo.stereo.checkpoint import save_checkpoint
    from aquastereo.stereo.models.build import build_model

    ckpt, _ = save_checkpoint(tmp_path / "small", build_model(TINY_MODEL, pretrained=False))
    spec = tiny_spec()
    spec["models"]["given"] = {"checkpoint": str(ckpt), "model": {"preset": "igev"}}
    spec["table"]["rows"] = [{"label": "Given", "model": "given"}]
    spec["table"]["columns"] = [{"name": "UW", "dataset": "uw"}]
    spec["conclusions"] = []
    out = tmp_path / "run"
    assert main(["experiment", "run", str(write(tmp_path, spec)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not the named network" in err[0] and "backbone" in err[0]
    assert not out.exists()
    spec["models"]["given"]["model"] = TINY_MODEL
    parse_spec(spec, "spec")  # the right network passes


def test_strict_turns_an_absent_dataset_root_into_exit_2(tmp_path, capsys):
    spec = tiny_spec()
    spec["table"]["rows"] = [{"label": "SGBM", "method": "sgbm"}]
    spec["table"]["columns"] = [{"name": "Far", "dataset": "far"}]
    spec["conclusions"] = []
    path = write(tmp_path, spec)
    out = tmp_path / "run"
    args = ["experiment", "run", str(path), "--out", str(out), "--input", f"elsewhere={tmp_path / 'absent'}"]
    assert main(args + ["--no-progress"]) == 0
    cell = json.loads((out / "results.json").read_text())["cells"]["SGBM"]["Far"]
    assert "not_run" in cell and "absent" in cell["not_run"]
    assert main(args + ["--resume", "--strict", "--no-progress"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()[-1:]) == 1


def test_shipped_specs_parse_at_every_scale_and_list(capsys):
    specs = sorted((ROOT / "aquastereo" / "experiments" / "specs").glob("*.yaml"))
    assert {p.stem for p in specs} >= {"table1-methods", "table2-training-sets", "table3-underwater-benchmarks",
                                      "table4-lr-consistency", "table5-distillation", "table6-feature-extractors",
                                      "cpu-training-sets"}
    for p in specs:
        for scale in load_spec(p).scales:
            load_spec(p, scale)
    assert main(["experiment", "list"]) == 0
    assert "table5-distillation" in capsys.readouterr().out


def _paper_row(tex: str, start: str) -> list[float]:
    """The decimals of the LaTeX table row that starts with ``start`` (up to its ``\\\\``), label excluded."""
    m = re.search(r"^[ \t]*" + re.escape(start), tex, re.MULTILINE)  # a row starts a line
    row = tex[m.end():tex.index("\\\\", m.end())]
    return [float(x) for x in re.findall(r"\d+\.\d+", row)]


TABLES = Path(__file__).parent / "fixtures" / "paper_tables.tex"  # the paper's rows the specs transcribe


def test_the_table_rows_kept_in_tests_are_the_papers():
    """tests/fixtures/paper_tables.tex holds the paper's rows verbatim (checked where the paper is at hand)."""
    if not PAPER.is_file():
        pytest.skip(f"the paper's LaTeX is not at {PAPER}: the rows in {TABLES.name} are checked against it there")
    tex = " ".join(PAPER.read_text().split())
    for line in TABLES.read_text().splitlines():
        if line.strip() and not line.startswith("%"):
            assert " ".join(line.split()) in tex, line


@pytest.mark.parametrize("spec_name, label, tex_start, columns", [
    ("table1-methods", "MonSter", r"MonSter~\cite{monster}", ["Coral", "Default", "Industry", "Ship", "Total"]),
    ("table1-methods", "AquaStereo", r"\textbf{AquaStereo (Ours)}", ["Coral", "Default", "Industry", "Ship", "Total"]),
    ("table3-underwater-benchmarks", "StereoAdapter", r"StereoAdapter~\cite{wu2025stereoadapter}",
     ["FL-Canyon", "FL-Rock", "Squid", "TartanAir"]),
    ("table5-distillation", "Self-distill + Share aggregation", "Self-distill + Share aggregation", ["Total"]),
    ("table5-distillation", "Self-distill + supervised", r"\textbf{Self-distill + supervised}", ["Total"]),
    ("table6-feature-extractors", "ResNet + DINOv2", "ResNet + DINOv2", ["Total"]),
])
def test_the_paper_numbers_in_the_specs_match_the_latex(spec_name, label, tex_start, columns):
    tex = TABLES.read_text()
    spec = load_spec(ROOT / "aquastereo" / "experiments" / "specs" / f"{spec_name}.yaml")
    row = next(r for r in spec.rows if r.label == label)
    ours = [v for c in columns for v in row.paper[c]]
    assert _paper_row(tex, tex_start) == pytest.approx(ours)


def test_table2_and_table4_numbers_match_the_latex():
    tex = TABLES.read_text()
    t2 = load_spec(ROOT / "aquastereo" / "experiments" / "specs" / "table2-training-sets.yaml")
    block = tex[tex.index(r"\label{tab:uwstereo-3datasets-total}"):]
    block = block[:block.index(r"\end{tabular}")]
    values = [float(x) for x in re.findall(r"\d+\.\d+", block)]  # the table's only decimals: EPE, D1 per row
    assert values == pytest.approx([v for r in t2.rows for v in r.paper["Total"]])
    t4 = load_spec(ROOT / "aquastereo" / "experiments" / "specs" / "table4-lr-consistency.yaml")
    on = next(r for r in t4.rows if r.label == "LR module on")
    assert "& On  & \\textbf{2.953} & \\textbf{12.14} & \\textbf{8.1} & \\textbf{5}" in tex
    assert on.paper == {"Total": [2.953, 12.14], "gen_s": 8.1, "break_px": 5}
    # the paper's pipeline has the LR module alone: its two rows switch this project's other two
    # consistency mechanisms off and differ in the module only
    gen = {n: t4.raw["datasets"][n]["generate"] for n in ("lr-on", "lr-off", "all-on")}
    for n in ("lr-on", "lr-off"):
        assert gen[n]["noise"] == "independent" and gen[n]["cross-view"] == "off"
    assert {k for k in gen["lr-on"] if gen["lr-on"][k] != gen["lr-off"].get(k)} == {"lr-module"}
    assert gen["all-on"]["noise"] == "shared" and gen["all-on"]["cross-view"] == "epipolar"


def test_cpu_comparison_smoke_scale_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "smoke"
    assert main(["experiment", "run", "cpu-training-sets", "--scale", "smoke", "--out", str(out), "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["seeds"] == 2
    for label in ("Clean", "Analytic underwater", "Mitsuba underwater"):
        for col in ("Test (analytic)", "Test (Mitsuba)"):
            cell = results["cells"][label][col]
            assert cell["n"] == 1 and len(cell["seeds"]) == 2 and cell["spread"]["epe"] >= 0
            assert cell["epe"] == pytest.approx((cell["seeds"][0]["epe"] + cell["seeds"][1]["epe"]) / 2)
        assert "missing input real" in results["cells"][label]["Real water"]["not_run"]
    verdicts = {c["says"]: c for c in results["conclusions"]}
    assert all(c["verdict"] in ("holds", "does not hold", "within noise") for says, c in verdicts.items()
               if "real water" not in says)
    assert all(c["verdict"] == "not run" for says, c in verdicts.items() if "real water" in says)
    assert "not an independent test" in verdicts[
        "analytic-rendered underwater training beats clean training on the Mitsuba-rendered test"]["column_data"]
    assert "missing input" in results["cells"]["Hybrid (refined analytic render)"]["Test (analytic)"]["not_run"]
    assert set(results["dataset_stats"]["clean"]) >= {"uciqe", "uiqm", "L_mean"}
    assert results["dataset_stats"]["clean"]["uciqe"] > results["dataset_stats"]["analytic"]["uciqe"]


def test_an_output_that_is_a_file_or_under_one_exits_2(tmp_path, capsys):
    path = write(tmp_path, tiny_spec())
    afile = tmp_path / "afile"
    afile.write_text("mine")
    for out in (afile, afile / "run"):
        assert main(["experiment", "run", str(path), "--out", str(out)]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert afile.read_text() == "mine"


def test_rows_built_on_random_diffusion_weights_say_so_everywhere(tmp_path):
    """A row whose training data was refined with the tiny random SD/ControlNet weights is marked in the
    Markdown, LaTeX, CSV and the claims; rows not built on them are not."""
    pytest.importorskip("diffusers")
    from aquastereo.diffusion.tiny import write_tiny
    from aquastereo.experiments.report import csv_text, latex, markdown

    sd, cn = write_tiny(tmp_path / "weights")
    spec = tiny_spec()
    spec["inputs"].update(sd15="tiny SD", controlnet_depth="tiny ControlNet")
    spec["datasets"]["uw"]["generate"].update(refine="diffusion", sd="${sd15}", controlnet="${controlnet_depth}",
                                              steps=3, **{"cross-view": "epipolar"})
    out = tmp_path / "run"
    assert main(["experiment", "run", str(write(tmp_path, spec)), "--out", str(out), "--no-progress",
                 "--input", f"sd15={sd}", "--input", f"controlnet_depth={cn}", "--input", "elsewhere=/nope"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["random_weights"] == {"A": ["uw"]}  # B trains on that set's clean views, which no refiner made
    from aquastereo.experiments.report import load_run

    spec_obj, res = load_run(out)
    md, tex, table = markdown(spec_obj, res), latex(spec_obj, res), csv_text(spec_obj, res)
    assert "A (ours, RANDOM weights)" in md and "A (ours, RANDOM weights)" in tex and "SGBM (ours) " in md
    assert "SGBM (ours, RANDOM" not in md and "built on RANDOM weights" in md
    import csv

    rows = list(csv.reader(table.splitlines()))[1:]
    assert all(("RANDOM weights" in r[-1]) == (r[0] == "A" and r[1] == "ours") for r in rows)


def test_the_recorded_generate_command_makes_the_same_run(tmp_path):
    """The runner's recorded command, parsed by the real CLI, gives the run the spec's mapping gives:
    a switch's false is its --no-x form, YAML's ``cross-view: on`` its named value."""
    import dataclasses

    from aquastereo.cli import build_parser
    from aquastereo.experiments.runner import _as_flags
    from aquastereo.generate import GenerateConfig

    values = yaml.safe_load(f"""
out: {tmp_path / 'ds'}
source: procedural:32x48
num: 2
renderer: analytic
water: II
denoise: false
verify: false
sweep:
  - "turbidity=1,2"
""")
    argv = _as_flags(values)
    assert "--no-denoise" in argv and "--verify" not in argv
    from_cli = GenerateConfig.from_args(build_parser().parse_args(["generate", *argv]))
    from_spec = GenerateConfig.from_dict(values)
    assert from_cli.denoise is False and from_cli.sweeps == ["turbidity=1,2"]
    strip = lambda c: {k: v for k, v in dataclasses.asdict(c).items() if k != "command"}  # noqa: E731
    assert strip(from_cli) == strip(from_spec)
    # The refiner's switches (a run with them needs weights; their parse is what is recorded).
    refiner = yaml.safe_load("lr-module: false\ncross-view: on\n")
    assert refiner["cross-view"] is True
    args = build_parser().parse_args(["generate", "--out", str(tmp_path / "x"), *_as_flags(refiner)])
    assert args.lr_module is False and args.cross_view == "epipolar"
    assert _as_flags({"lr-module": "on", "cross_view": False}) == ["--lr-module", "--cross-view", "off"]
