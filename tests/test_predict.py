"""Checkpoints, inference, the predict verb and the evaluation hook."""

import json

import numpy as np
import pytest
import torch
from PIL import Image

from aquastereo.cli import main
from aquastereo.errors import InputError
from aquastereo.io import read_pfm, write_png
from aquastereo.sources.procedural import ProceduralSource
from aquastereo.stereo.checkpoint import load_checkpoint, save_checkpoint
from aquastereo.stereo.models import ModelConfig, build_model, load_for_inference

TINY = dict(preset="small", hidden_dim=32, train_iters=2, test_iters=3, context_channels=[16, 24, 32])


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(0)
    model = build_model(ModelConfig.from_dict(TINY), pretrained=False)
    path, cfg = save_checkpoint(tmp_path_factory.mktemp("ck") / "tiny", model, meta={"step": 7})
    return path, model


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    s = ProceduralSource(64, 96, 0).get(0)
    write_png(d / "left.png", s.left)
    write_png(d / "right.png", s.right)
    return d, s


def test_checkpoint_round_trip_gives_identical_disparities(ckpt, pair):
    path, model = ckpt
    assert path.suffix == ".safetensors" and path.with_suffix(".yaml").is_file()
    reloaded, doc = load_checkpoint(path)
    assert doc["meta"]["step"] == 7 and doc["model"]["hidden_dim"] == 32
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        assert torch.equal(model.eval()(x, x), reloaded(x, x))
    f = load_for_inference(path, device="cpu")
    _, s = pair
    a, b = f(s.left, s.right), f(s.left, s.right)
    assert a.shape == (64, 96) and a.dtype == np.float32 and np.array_equal(a, b)
    batch = f.batch([s.left, s.right], [s.right, s.left])
    assert np.allclose(batch[0], a, atol=1e-4)


def test_evaluate_hook_opens_checkpoints(ckpt):
    from aquastereo.stereo.methods import open_method

    method = open_method(str(ckpt[0]))
    s = ProceduralSource(64, 96, 1).get(0)
    pred = method.predict(s)
    assert pred.disparity.shape == (64, 96)
    assert method.to_dict()["variant"] == "igev"


def test_predict_verb_writes_pfm_png_ply(ckpt, pair, tmp_path, capsys):
    import trimesh

    d, s = pair
    calib = tmp_path / "calibration.json"
    calib.write_text(json.dumps({"calibration": s.calibration.to_dict()}))
    rc = main(["predict", "--checkpoint", str(ckpt[0]), str(d / "left.png"), str(d / "right.png"),
               "--out", str(tmp_path / "out"), "--calib", str(calib), "--device", "cpu"])
    assert rc == 0
    disp = read_pfm(tmp_path / "out" / "disparity.pfm")
    assert disp.shape == (64, 96)
    assert np.asarray(Image.open(tmp_path / "out" / "disparity.png")).shape == (64, 96, 3)
    cloud = trimesh.load(tmp_path / "out" / "cloud.ply")
    assert len(cloud.vertices) > 0 and cloud.colors.shape[1] == 4
    assert "nominal" not in capsys.readouterr().out
    rc = main(["predict", "--checkpoint", str(ckpt[0]), str(d / "left.png"), str(d / "right.png"),
               "--out", str(tmp_path / "out2")])
    assert rc == 0 and "nominal calibration" in capsys.readouterr().out


def test_predict_converts_grayscale_and_says_so(ckpt, pair, tmp_path, capsys):
    d, s = pair
    Image.fromarray(np.round(s.left[..., 1] * 255).astype(np.uint8)).save(tmp_path / "gray.png")
    Image.fromarray(np.round(s.right * 255).astype(np.uint8)).convert("RGBA").save(tmp_path / "rgba.png")
    rc = main(["predict", "--checkpoint", str(ckpt[0]), str(tmp_path / "gray.png"), str(tmp_path / "rgba.png"),
               "--out", str(tmp_path / "o"), "--no-ply"])
    out = capsys.readouterr().out
    assert rc == 0 and "grayscale" in out and "alpha dropped" in out


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_predict_bad_input_exits_2_with_one_line(ckpt, pair, tmp_path, capsys):
    d, s = pair
    Image.fromarray(np.round(s.left[:32] * 255).astype(np.uint8)).save(tmp_path / "half.png")
    args = ["--out", str(tmp_path / "o")]
    assert main(["predict", "--checkpoint", str(ckpt[0]), str(tmp_path / "half.png"), str(d / "right.png")] + args) == 2
    assert "differ in size" in _err(capsys)
    (tmp_path / "bad.safetensors").write_bytes(b"not a checkpoint")
    (tmp_path / "bad.yaml").write_text(ckpt[0].with_suffix(".yaml").read_text())
    assert main(["predict", "--checkpoint", str(tmp_path / "bad.safetensors"), str(d / "left.png"),
                 str(d / "right.png")] + args) == 2
    assert "cannot read" in _err(capsys)
    # incompatible: the weights of another architecture under this config
    other = build_model(ModelConfig.from_dict({**TINY, "hidden_dim": 48}), pretrained=False)
    p, _ = save_checkpoint(tmp_path / "other", other)
    p.with_suffix(".yaml").write_text(ckpt[0].with_suffix(".yaml").read_text())
    assert main(["predict", "--checkpoint", str(p), str(d / "left.png"), str(d / "right.png")] + args) == 2
    assert "shape mismatch" in _err(capsys)
    assert main(["predict", "--checkpoint", str(tmp_path / "none.safetensors"), str(d / "left.png"),
                 str(d / "right.png")] + args) == 2
    assert "checkpoint not found" in _err(capsys)


def test_info_describes_checkpoints_and_models(ckpt, capsys):
    assert main(["info", "--checkpoint", str(ckpt[0])]) == 0
    out = capsys.readouterr().out
    assert "parameters" in out and "step 7" in out
    assert main(["info", "--model", "igev"]) == 0
    assert "14,528,290" in capsys.readouterr().out
    assert main(["info", "--model", "nope"]) == 2
    assert "unknown model preset" in _err(capsys)


def test_missing_calibration_file_is_an_input_error(tmp_path):
    from aquastereo.io import read_calibration

    with pytest.raises(InputError, match="calibration not found"):
        read_calibration(tmp_path / "calib.txt")


def test_bf16_autocast_stays_near_float32_and_fp16_on_cpu_is_refused(ckpt, pair, tmp_path, capsys):
    path, _ = ckpt
    _, s = pair
    full = load_for_inference(path, device="cpu")(s.left, s.right)
    half = load_for_inference(path, device="cpu", amp="bf16")(s.left, s.right)
    assert half.dtype == np.float32 and half.shape == full.shape
    diff = np.abs(half - full)
    assert 0 < diff.mean() < 0.05 * max(np.abs(full).mean(), 1.0)  # it ran in bf16, and close to float32
    d, _ = pair
    out = tmp_path / "fp16"
    rc = main(["predict", "--checkpoint", str(path), str(d / "left.png"), str(d / "right.png"), "--out", str(out),
               "--device", "cpu", "--amp", "fp16"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "fp16 needs a CUDA device" in err[0] and not out.exists()


@pytest.mark.slow  # Inductor compiles the update block: about 25 s on 2 cores, even for this tiny model
def test_compiled_update_gives_the_eager_disparity(ckpt, pair):
    path, _ = ckpt
    _, s = pair
    eager = load_for_inference(path, device="cpu")(s.left, s.right)
    compiled = load_for_inference(path, device="cpu", compile=True)
    first, again = compiled(s.left, s.right), compiled(s.left, s.right)
    np.testing.assert_allclose(first, eager, atol=1e-3)  # float32 rounding of fused kernels
    np.testing.assert_array_equal(again, first)


def test_compile_refusals_are_one_line(ckpt, pair, tmp_path, capsys, monkeypatch):
    """No C++ compiler on the CPU, or a model without an update block: exit 2, one line, nothing written."""
    import shutil

    from aquastereo.stereo.models.inference import Matcher

    path, _ = ckpt
    d, _ = pair
    out = tmp_path / "never"
    monkeypatch.setattr(shutil, "which", lambda name: None)
    rc = main(["predict", "--checkpoint", str(path), str(d / "left.png"), str(d / "right.png"), "--out", str(out),
               "--device", "cpu", "--compile"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "needs a C++ compiler" in err[0] and not out.exists(), err
    monkeypatch.undo()
    with pytest.raises(InputError, match="no iterative update block"):
        Matcher(torch.nn.Linear(2, 2), "cpu", iters=1, compile=True)
