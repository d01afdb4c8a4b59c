"""Official IGEV++ weights: every key mapped, and the converted model reproduces the official output."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from aquastereo.errors import InputError
from aquastereo.stereo.checkpoint import load_checkpoint
from aquastereo.stereo.models.build import build_model
from aquastereo.stereo.models.config import ModelConfig
from aquastereo.stereo.models.official import convert_official, looks_official, official_key
from aquastereo.stereo.models.weights import load_strict

from igev_official_fixture import FIXTURES, ITERS, official_shapes, official_state, pair

CLI = [sys.executable, "-m", "aquastereo.cli"]


@pytest.fixture(scope="module")
def state():
    return official_state()


@pytest.fixture(scope="module")
def expected():
    return np.load(FIXTURES / "igev_official_out.npy")


def igev():
    return build_model(ModelConfig.from_dict({"variant": "igev"}), pretrained=False)


def test_every_official_key_maps_once_with_its_shape():
    shapes = official_shapes()
    ours = {k: list(v.shape) for k, v in igev().state_dict().items()}
    mapped = {k: official_key(k) for k in shapes}
    kept = [v for v in mapped.values() if v is not None]
    assert len(shapes) == 737 and len(kept) == len(set(kept)) == len(ours) == 717
    assert set(kept) == set(ours)
    assert all(shapes[k] == ours[v] for k, v in mapped.items() if v is not None)
    assert {k for k, v in mapped.items() if v is None} == {k for k in shapes if ".norm3." in k}


def test_converted_weights_reproduce_the_official_disparity(state, expected):
    assert looks_official(state)
    model = igev()
    load_strict(model, convert_official(state), "igev", "fixture")
    left, right = pair()
    with torch.no_grad():
        disp = model.eval()(left, right, iters=ITERS)[0, 0].numpy()
    assert disp.shape == expected.shape
    np.testing.assert_allclose(disp, expected, atol=2e-3, rtol=0)


def test_import_weights_and_direct_loading(tmp_path, state, expected):
    src = tmp_path / "sceneflow.pth"
    torch.save(state, src)
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run(CLI + ["import-weights", "igev++", str(src), str(tmp_path / "igev.safetensors")],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "mapped 717 tensors" in r.stdout, r.stderr
    left, right = pair()
    for path in (tmp_path / "igev.safetensors", src):  # the converted checkpoint, and the release file as it is
        model, doc = load_checkpoint(path)
        with torch.no_grad():
            np.testing.assert_allclose(model(left, right, iters=ITERS)[0, 0].numpy(), expected, atol=2e-3, rtol=0)
        assert doc["meta"]["imported_from"] == str(src)


def test_foreign_and_damaged_files_name_the_first_mismatches(tmp_path, state):
    other = tmp_path / "small.pth"
    torch.save(build_model(ModelConfig.from_dict({"preset": "small"}), pretrained=False).state_dict(), other)
    damaged = tmp_path / "damaged.pth"
    torch.save({k: v for k, v in state.items() if "update_block.gru08" not in k}, damaged)
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    for path, word in ((other, "not an official IGEV++ state dict"), (damaged, "missing keys: update.gru08")):
        r = subprocess.run(CLI + ["import-weights", "igev++", str(path), str(tmp_path / "x.safetensors")],
                           capture_output=True, text=True, env=env)
        assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x.safetensors").exists()


def test_the_matcher_refuses_0_255_images():
    model = build_model(ModelConfig.from_dict({"preset": "small"}), pretrained=False).eval()
    left, right = pair()
    with pytest.raises(InputError, match="0..1.*divide by 255"):
        model(left * 255, right * 255, iters=1)
