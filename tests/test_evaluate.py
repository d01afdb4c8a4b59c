"""End to end: methods, evaluation results, tables and the evaluate verb."""

import json

import numpy as np
import pytest
import torch

from aquastereo.cli import main
from aquastereo.errors import InputError
from aquastereo.io import write_kitti_disparity, write_pfm
from aquastereo.stereo.datasets import open_dataset
from aquastereo.stereo.evaluate import EvaluateConfig, evaluate, result_table, run_evaluate
from aquastereo.stereo.methods import open_method
from aquastereo.stereo.protocols import get_protocol
from aquastereo.stereo.tables import latex_table, markdown_table, rows_from_results

from test_datasets import _disp, write_store

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def sgbm_motorcycle():
    ds = open_dataset("middlebury-motorcycle")
    return evaluate(open_method("sgbm"), ds, get_protocol("paper"), progress=False)[0]


def test_sgbm_on_motorcycle_under_paper_protocol(sgbm_motorcycle):
    r = sgbm_motorcycle
    assert r["protocol"]["name"] == "paper-uwstereo" and r["protocol"]["max_disp"] == 192.0
    assert r["total"]["epe"] <= 2.0, r["total"]
    assert r["total"]["bad3.0"] <= 12.0, r["total"]
    assert r["environment"]["opencv"] and r["method"]["opencv"] == r["environment"]["opencv"]
    assert 0.0 < r["holes"]["method_holes_pct_mean"] < 100.0 and "background" in r["holes"]["treatment"]
    assert r["samples"][0]["id"] == "motorcycle" and r["samples"][0]["n_valid"] > 100000


def test_same_evaluation_twice_gives_identical_json(tmp_path):
    cfg = dict(method="sgbm", dataset="middlebury-motorcycle", progress=False)
    _, a = run_evaluate(EvaluateConfig(out=str(tmp_path / "a.json"), **cfg))
    _, b = run_evaluate(EvaluateConfig(out=str(tmp_path / "b.json"), **cfg))
    assert a[0].read_bytes() == b[0].read_bytes()
    assert a[1].exists() and a[2].exists() and a[1].suffix == ".md" and a[2].suffix == ".csv"
    assert "Total EPE" in a[1].read_text() and a[2].read_text().splitlines()[-1].startswith("Total,")


def _store_with_predictions(tmp_path, fmt="pfm", offset=4.0):
    store = write_store(tmp_path / "store")
    pred = tmp_path / "pred"
    pred.mkdir()
    for i, sid in enumerate(("s0", "s1")):
        d = _disp() + i
        d[0, :] += offset  # row 0 off by `offset` px, the rest exact
        if fmt == "pfm":
            write_pfm(pred / f"{sid}.pfm", d)
        else:
            write_kitti_disparity(pred / f"{sid}.png", d)
    return store, pred


def test_predictions_dir_scores_known_errors(tmp_path):
    store, pred = _store_with_predictions(tmp_path)
    r, _ = evaluate(open_method(f"predictions:{pred}"), open_dataset(f"aquastereo:{store}"),
                    get_protocol("all-pixels"), progress=False)
    # valid.png drops column 0: 12 x 19 counted pixels, row 0 (19 px) off by 4 px.
    n = 12 * 19
    assert [s["id"] for s in r["samples"]] == ["s0", "s1"] and r["samples"][0]["n_valid"] == n
    assert r["splits"]["Coral"]["epe"] == pytest.approx(4 * 19 / n, abs=1e-6)
    # Row 0's disparity is 2 px (s0) or 3 px (s1): 4 px off is > 3 px and > 5 %, so D1 = 19 / n.
    assert r["splits"]["Coral"]["d1"] == pytest.approx(100 * 19 / n, abs=1e-4)
    assert r["total"]["n"] == 2 and set(r["splits"]) == {"Coral", "Ship"}
    assert r["samples"][1]["split"] == "Ship"


def test_predictions_png_kitti_encoding_and_pooled_protocol(tmp_path):
    store, pred = _store_with_predictions(tmp_path, fmt="png", offset=0.0)
    r, _ = evaluate(open_method(f"predictions:{pred}"), open_dataset(f"aquastereo:{store}"),
                    get_protocol("kitti"), progress=False)
    assert r["total"]["epe"] < 1 / 256 and r["total"]["d1"] == 0.0
    assert r["protocol"]["averaging"] == "pixel"


def test_predictions_bad_input(tmp_path):
    store, pred = _store_with_predictions(tmp_path)
    ds = open_dataset(f"aquastereo:{store}")
    (pred / "s1.pfm").unlink()
    with pytest.raises(InputError, match="no prediction for sample 's1'"):
        evaluate(open_method(f"predictions:{pred}"), ds, get_protocol("paper"), progress=False)
    write_pfm(pred / "s1.pfm", np.ones((5, 5), np.float32))
    with pytest.raises(InputError, match="is 5x5"):
        evaluate(open_method(f"predictions:{pred}"), ds, get_protocol("paper"), progress=False)
    write_pfm(pred / "s1.pfm", -_disp())
    with pytest.raises(InputError, match="mostly negative"):
        evaluate(open_method(f"predictions:{pred}"), ds, get_protocol("paper"), progress=False)


def test_checkpoint_methods(tmp_path):
    good = tmp_path / "model.pt"
    torch.save({"weights": torch.zeros(2)}, good)
    with pytest.raises(InputError, match="has no config: expected .*model.yaml"):
        open_method(str(good))  # weights without the config YAML the matcher writes beside them
    bad = tmp_path / "broken.pth"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(InputError, match="checkpoint does not load"):
        open_method(str(bad))
    with pytest.raises(InputError, match="unknown method"):
        open_method("raft")


def test_tables_paper_layout():
    res = lambda name, e: {"method": {"name": name}, "protocol": {"outlier_name": "D1"},
                           "splits": {s: {"epe": e + i, "d1": 10 * (e + i)} for i, s in
                                      enumerate(["Coral", "Default", "Industry", "Ship"])},
                           "total": {"epe": e + 1.5, "d1": 10 * e + 15}}
    rows, cols, outlier, key = rows_from_results([res("PSMNet", 2.68), res("Ours", 1.528)])
    assert cols == ["Coral", "Default", "Industry", "Ship", "Total"] and (outlier, key) == ("D1", "d1")
    md = markdown_table(rows, cols, outlier)
    assert md.splitlines()[0] == ("| Method | Coral EPE | Coral D1 | Default EPE | Default D1 | Industry EPE | "
                                  "Industry D1 | Ship EPE | Ship D1 | Total EPE | Total D1 |")
    assert "| Ours | **1.528** | **15.280** |" in md and "| PSMNet | 2.680 | 26.800 |" in md
    tex = latex_table(rows, cols, outlier)
    assert r"\multicolumn{2}{c}{Coral}" in tex and r"\cmidrule(lr){10-11}" in tex
    assert r"\textbf{3.028}" in tex and tex.strip().endswith(r"\end{tabular}")


def test_a_bad_n_protocol_keys_its_rate_by_its_own_name(tmp_path):
    """Under middlebury the outlier rate is bad-2.0: stored as ``bad2.0``, headed ``bad-2.0``; no ``d1`` anywhere."""
    from aquastereo.stereo.evaluate import results_csv, write_results

    store, pred = _store_with_predictions(tmp_path)
    r, timing = evaluate(open_method(f"predictions:{pred}"), open_dataset(f"aquastereo:{store}"),
                         get_protocol("middlebury"), progress=False)
    assert r["protocol"]["outlier_key"] == "bad2.0"
    for cell in [r["total"], *r["splits"].values(), *r["samples"]]:
        assert "d1" not in cell and cell["bad2.0"] == pytest.approx(cell["bad"]["2"])  # 2.0 is a bad tau too
    # row 0 (19 px of each image's counted pixels) is 4 px off: > 2 px
    s0 = r["samples"][0]
    assert s0["bad2.0"] == pytest.approx(100 * 19 / s0["n_valid"], abs=1e-4)
    paths = write_results(r, timing, tmp_path / "out" / "mb.json")
    md, csv_text = paths[1].read_text(), paths[2].read_text()
    assert "| Method | Coral EPE | Coral bad-2.0 | Ship EPE | Ship bad-2.0 | Total EPE | Total bad-2.0 |" in md
    table = [line for line in md.splitlines() if line.startswith("|") or line.startswith("EPE in px")]
    assert len(table) == 4 and "bad-2.0 in %" in table[-1] and not any("D1" in t or "d1" in t for t in table)
    assert csv_text.splitlines()[0] == "split,epe,bad2.0,n,pixels" and results_csv(r) == csv_text
    assert "D1" not in result_table(r, "latex") and "bad-2.0" in result_table(r, "latex")

    # a result written before the key existed: the rate under d1, the protocol without outlier_key
    old = json.loads(json.dumps(r))
    del old["protocol"]["outlier_key"]
    for cell in [old["total"], *old["splits"].values()]:
        cell["d1"] = cell.pop("bad2.0")
    assert result_table(old) == result_table(r)
    rows, _, outlier, key = rows_from_results([old, r])  # old and new read into one table
    assert (outlier, key) == ("bad-2.0", "bad2.0") and rows[0][1]["Total"]["bad2.0"] == r["total"]["bad2.0"]
    kitti = json.loads(json.dumps(r))
    kitti["protocol"] = get_protocol("kitti").to_dict()
    with pytest.raises(ValueError, match="one table, one outlier rate"):
        rows_from_results([r, kitti])


def test_cli_evaluate_and_bad_input(tmp_path, capsys):
    store, pred = _store_with_predictions(tmp_path)
    out = tmp_path / "res" / "results.json"
    rc = main(["evaluate", "--method", f"predictions:{pred}", "--dataset", f"aquastereo:{store}",
               "--protocol", "uwstereo", "--out", str(out), "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| Method | Coral EPE | Coral bad-3.0 | Ship EPE | Ship bad-3.0 | Total EPE | Total bad-3.0 |" in printed
    assert "dataset aquastereo:" in printed and "2 pairs evaluated of 2" in printed
    assert "protocol paper-uwstereo: counts finite ground truth" in printed and "err > 3 px" in printed
    data = json.loads(out.read_text())
    assert {"method", "dataset", "protocol", "splits", "total", "samples"} <= set(data)
    assert (tmp_path / "res" / "results.md").exists() and (tmp_path / "res" / "results.csv").exists()

    for argv, message in [
        (["--dataset", "nowhere:/x"], "unknown dataset"),
        (["--dataset", f"aquastereo:{store}", "--protocol", "bogus"], "unknown protocol"),
        (["--dataset", f"kitti15:{tmp_path}"], "expected ROOT/training/image_2"),
    ]:
        rc = main(["evaluate", "--method", "sgbm", "--no-progress", "--out", str(tmp_path / "x.json")] + argv)
        err = capsys.readouterr().err
        assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    bad = tmp_path / "broken.ckpt"
    bad.write_bytes(b"\x00garbage")
    rc = main(["evaluate", "--method", str(bad), "--dataset", "middlebury-motorcycle", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "checkpoint does not load" in err and len(err.strip().splitlines()) == 1


def test_a_models_wrong_sign_output_is_scored_not_refused():
    """Validation during training scores whatever the model predicts; only user files are refused."""
    from aquastereo.stereo.methods import Method, Prediction
    from aquastereo.stereo.protocols import get_protocol

    class Backwards(Method):
        name = "backwards"

        def predict(self, sample):
            return Prediction(-np.nan_to_num(sample.disparity, nan=1.0))

    result, _ = evaluate(Backwards(), open_dataset("middlebury-motorcycle"), get_protocol("all-pixels"),
                         progress=False)
    assert result["total"]["d1"] == pytest.approx(100.0)
    assert result["total"]["epe"] > 10


def test_all_nan_predictions_are_scored_with_a_warning(capsys):
    from aquastereo.stereo.methods import Method, Prediction

    class Nothing(Method):
        name = "nothing"

        def predict(self, sample):
            return Prediction(np.full_like(sample.disparity, np.nan))

    result, _ = evaluate(Nothing(), open_dataset("middlebury-motorcycle"), get_protocol("paper"), progress=False)
    assert result["samples"][0]["pred_holes_pct"] == 100.0
    assert "1 of 1 predictions have no finite" in result["warnings"][0]
