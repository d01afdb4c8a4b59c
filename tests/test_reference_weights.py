"""The AquaStereo authors' released model (aquastereo-reference): every key mapped, their output reproduced.

Fixtures (computed once with the authors' code, qz-wei/AquaStereo at commit
6091725, outside this repository, which ships none of it):

* ``fixtures/aquastereo_reference_{vits,vitb}_keys.json``: the keys and shapes of
  their ``AquaStereo`` module's state dict (evaluation defaults, ``--vit_size``
  vits / vitb, 1778 keys each);
* ``fixtures/aquastereo_reference_out.npy``: their final disparity for the ViT-S
  module loaded with :func:`official_state` of those keys and given
  :func:`pair` (times 255, their input range), ``iters=4``, ``test_mode=True``;
* ``fixtures/dinov2_pos_embed.npz``: DINOv2's own ``interpolate_pos_encoding``
  (their vendored ``dinov2/``) of a seeded 37 x 37 embedding to three grids.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from aquastereo.errors import InputError
from aquastereo.io.images import read_image, write_png
from aquastereo.io.pfm import write_pfm
from aquastereo.stereo.checkpoint import load_checkpoint, save_checkpoint
from aquastereo.stereo.models import build_model, count_parameters
from aquastereo.stereo.models.reference import (convert_reference, dino_input_size, dinov2_pos_embed,
                                                reference_key)
from aquastereo.stereo.models.weights import load_strict

from igev_official_fixture import FIXTURES, ITERS, official_shapes, official_state, pair

CLI = [sys.executable, "-m", "aquastereo.cli"]
ENV = dict(os.environ, PYTHONWARNINGS="ignore")
KEYS = "aquastereo_reference_{}_keys.json"
UNUSED = {"encoder.dvt_vitb14.0.mask_token", "encoder.fc.0.0.weight"} | {
    f"encoder.x3d.blocks.5.{k}" for k in ("pool.pre_conv.weight", "pool.post_conv.weight", "pool.pre_norm.weight",
                                           "pool.pre_norm.bias", "pool.pre_norm.running_mean",
                                           "pool.pre_norm.running_var", "pool.pre_norm.num_batches_tracked",
                                           "proj.weight", "proj.bias")}


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    """The seeded authors' state dict, saved as their training script saves a checkpoint."""
    state = official_state(0, KEYS.format("vits"))
    path = tmp_path_factory.mktemp("release") / "AquaStereo_vits_best.pth"
    torch.save({"model_state": {k[len("module."):]: v for k, v in state.items()}, "optimizer": None,
                "scheduler": None, "step": 200000, "args": {"vit_size": "vits", "image_size": [320, 736]},
                "vit_size": "vits", "contains_dinov2": True}, path)
    return state, path


@pytest.fixture(scope="module")
def expected():
    return np.load(FIXTURES / "aquastereo_reference_out.npy")


@pytest.mark.parametrize("vit, preset, params", [("vits", "aquastereo-reference", 42_926_962),
                                                 ("vitb", "aquastereo-reference-vitb", 107_460_082)])
def test_every_authors_key_maps_once_with_its_shape(vit, preset, params):
    shapes = official_shapes(KEYS.format(vit))
    model = build_model(preset, pretrained=False)
    ours = {k: list(v.shape) for k, v in model.state_dict().items()}
    mapped = {k: reference_key(k) for k in shapes}
    kept = [v for v in mapped.values() if v is not None]
    assert len(shapes) == 1778 and len(kept) == len(set(kept)) == len(ours) == 1747
    assert set(kept) == set(ours)
    assert all(shapes[k] == ours[v] for k, v in mapped.items() if v is not None)
    gone = {k for k, v in mapped.items() if v is None}
    assert gone - UNUSED == {k for k in shapes if ".norm3." in k}
    # their module's parameter count less what is not built (their head, fc of block 0, mask_token)
    unused = sum(int(np.prod(shapes[k])) for k in UNUSED if not k.endswith("num_batches_tracked")
                 and "running" not in k)
    assert count_parameters(model) == params - unused


def test_converted_weights_reproduce_the_authors_disparity(release, expected):
    state, _ = release
    mapped, dropped = convert_reference(state)
    assert set(dropped) == UNUSED
    model = build_model("aquastereo-reference", pretrained=False).eval()
    load_strict(model, mapped, "aquastereo-reference", "fixture")
    left, right = pair()
    with torch.no_grad():
        disp = model(left, right, iters=ITERS)[0, 0].numpy()
    assert disp.shape == expected.shape
    np.testing.assert_allclose(disp, expected, atol=2e-3, rtol=0)


def _uwstereo(root, left, right):
    for split in ("Coral", "Ship"):
        for side in ("left", "right"):
            (root / split / side).mkdir(parents=True)
        write_png(root / split / "left/0001.png", left[0].permute(1, 2, 0).numpy())
        write_png(root / split / "right/0001.png", right[0].permute(1, 2, 0).numpy())
        write_pfm(root / split / "0001.pfm", np.full(left.shape[-2:], 6.0, np.float32))
    (root / "lists").mkdir()
    for split in ("Coral", "Ship"):
        (root / "lists" / f"{split}.txt").write_text(f"{split}/left/0001.png {split}/right/0001.png {split}/0001.pfm\n")


def test_import_weights_then_evaluate_on_uwstereo(tmp_path, release, expected):
    _, src = release
    out = tmp_path / "aquastereo_vits.safetensors"
    r = subprocess.run(CLI + ["import-weights", "aquastereo-reference", str(src), str(out)],
                       capture_output=True, text=True, env=ENV)
    assert r.returncode == 0, r.stderr
    assert "mapped 1747 tensors of 1778 keys; dropped 20 aliases" in r.stdout
    assert all(k in r.stdout for k in UNUSED)
    left, right = pair()
    for path in (out, src):  # the converted checkpoint, and the release file as it is
        model, doc = load_checkpoint(path)
        assert model.config.variant == "aquastereo-reference" and model.config.dino == "vits14"
        with torch.no_grad():
            np.testing.assert_allclose(model(left, right, iters=ITERS)[0, 0].numpy(), expected, atol=2e-3, rtol=0)
    assert load_checkpoint(out)[1]["meta"]["dropped_keys"] == sorted(UNUSED)

    root = tmp_path / "uw"
    _uwstereo(root, left, right)
    result = tmp_path / "eval.json"
    r = subprocess.run(CLI + ["evaluate", "--method", str(out), "--dataset", f"uwstereo:{root}", "--out", str(result),
                              "--no-progress"], capture_output=True, text=True, env=ENV)
    assert r.returncode == 0, r.stderr
    # the harness's EPE (32 test iterations) is the mean error of the model's own prediction against GT 6 px
    model = load_checkpoint(out)[0]
    seen = [torch.from_numpy(read_image(root / f"Coral/{side}/0001.png")).permute(2, 0, 1)[None].float()
            for side in ("left", "right")]  # as the loader reads them (8-bit)
    with torch.no_grad():
        own = float((model(*seen) - 6.0).abs().mean())
    doc = json.loads(result.read_text())
    assert doc["method"]["variant"] == "aquastereo-reference" and doc["total"]["n"] == 2
    assert doc["total"]["epe"] == pytest.approx(own, abs=1e-3)


def test_wrong_files_are_refused_with_what_they_look_like(tmp_path, release):
    _, src = release
    paper = build_model({"variant": "aquastereo", "dino": "tiny", "perception_size": [16, 16]}, pretrained=False)
    save_checkpoint(tmp_path / "paper.safetensors", paper)
    import math

    pickled = tmp_path / "with_scheduler.pth"
    torch.save({"model_state": {"x": torch.zeros(1)}, "scheduler": {"anneal_func": math.cos}}, pickled)
    cases = [
        (["aquastereo-reference", tmp_path / "paper.safetensors"], "paper-faithful 'aquastereo' preset"),
        (["aquastereo-reference-vitb", src], "DINOv2 vits14 but aquastereo-reference-vitb is ViT-B/14: "
                                             "use aquastereo-reference"),
        (["igev++", src], "the AquaStereo authors' release, not official IGEV++"),
        (["aquastereo-reference", pickled], "its pickle names math.cos, which is not allowed here"),
    ]
    for args, words in cases:
        out = tmp_path / "out.safetensors"
        r = subprocess.run(CLI + ["import-weights", str(args[0]), str(args[1]), str(out)],
                           capture_output=True, text=True, env=ENV)
        assert r.returncode == 2 and words in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert not out.exists() and not out.with_suffix(".yaml").exists()
    # the authors' file under the paper preset's config, and the reverse
    with pytest.raises(InputError, match="authors' release .* config is the aquastereo variant"):
        build_model({"preset": "aquastereo", "weights": str(src)}, pretrained=True)
    ref_cfg = tmp_path / "paper.yaml"
    ref_cfg.write_text(ref_cfg.read_text().replace("variant: aquastereo\n", "variant: aquastereo-reference\n")
                       .replace("frame_order: paper", "frame_order: reference"))
    with pytest.raises(InputError, match="paper-faithful 'aquastereo' preset"):
        load_checkpoint(tmp_path / "paper.safetensors")


def test_dinov2_positional_embedding_follows_dinov2_not_timm():
    from aquastereo.compat import import_timm

    pos = torch.from_numpy(np.random.default_rng(3).normal(size=(1, 1370, 8)).astype(np.float32))
    ref = np.load(FIXTURES / "dinov2_pos_embed.npz")
    for name in ref.files:
        h, w = (int(s) // 14 for s in name.split("x"))
        np.testing.assert_allclose(dinov2_pos_embed(pos, h, w).numpy(), ref[name], atol=1e-5, rtol=0)
    assert dinov2_pos_embed(pos, 37, 37) is pos  # the trained grid: unchanged
    import_timm()
    from timm.layers import resample_abs_pos_embed

    timm_way = resample_abs_pos_embed(pos, (5, 10), num_prefix_tokens=1).numpy()
    assert np.abs(timm_way - ref["70x140"]).max() > 0.5  # antialiased, no offset: not what DINOv2 computes


def test_dino_input_size_rounds_up_to_patches_and_caps_the_long_side():
    assert dino_input_size(64, 128) == (70, 140)
    assert dino_input_size(518, 518) == (518, 518)
    assert dino_input_size(2000, 3000) == (826, 1232)  # 3010 -> 1232, 2002 * 1232 / 3010 = 819.4 -> 826
    assert dino_input_size(3000, 700) == (1232, 294)   # 3010 x 700 -> 1232 x 286.5 -> 294


def test_reference_config_refuses_what_the_release_cannot_be():
    for bad, words in (({"dino": "none"}, "built around DINOv2"), ({"dino_registers": 4}, "without register"),
                       ({"frame_order": "paper"}, "frame_order: reference")):
        with pytest.raises(InputError, match=words):
            build_model({"preset": "aquastereo-reference", **bad}, pretrained=False)


def test_training_parts_load_as_the_authors_do(tmp_path):
    """A Meta reg4 DINOv2 file loads into the register-free ViT (its registers set aside, as their
    strict=False load drops them), and the X3D stem keeps X3D_L.pyth's shapes at stride 1."""
    from aquastereo.stereo.models.dinov2 import create_vit
    from aquastereo.stereo.models.x3d import X3D

    torch.manual_seed(4)
    vit = create_vit("tiny")
    meta = {**{k: v.clone() for k, v in vit.state_dict().items()},
            "register_tokens": torch.randn(1, 4, vit.embed_dim), "mask_token": torch.zeros(1, vit.embed_dim)}
    torch.save(meta, tmp_path / "dinov2_tiny_reg4_pretrain.pth")
    x3d = X3D(2.0, 5.0)
    torch.save({"model_state": x3d.state_dict()}, tmp_path / "X3D_L.pyth")
    model = build_model({"preset": "aquastereo-reference", "dino": "tiny", "perception_size": [16, 16],
                         "dino_weights": str(tmp_path / "dinov2_tiny_reg4_pretrain.pth"),
                         "x3d_weights": str(tmp_path / "X3D_L.pyth")})
    enc = model.encoder
    assert model.config.dino_registers == 0 and enc.vit.num_reg_tokens == 0
    assert torch.equal(enc.vit.state_dict()["blocks.1.mlp.fc1.weight"], vit.state_dict()["blocks.1.mlp.fc1.weight"])
    assert torch.equal(enc.x3d.state_dict()["blocks.3.res_blocks.2.branch2.conv_b.weight"],
                       x3d.state_dict()["blocks.3.res_blocks.2.branch2.conv_b.weight"])
    assert not any(p.requires_grad for p in enc.vit.parameters()) and enc.perception_frames.requires_grad
    left = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        stem = enc.x3d.blocks[0](torch.zeros(1, 3, 4, 64, 96))
        fl, fr = enc(left, left.flip(-1))
    assert stem.shape[-2:] == (64, 96)  # REF-STRIDE: the stem keeps full resolution
    assert [tuple(f.shape[1:]) for f in fl] == [(48, 16, 24), (64, 8, 12), (192, 4, 6), (160, 2, 3)]


def test_info_help_names_every_preset():
    from aquastereo.stereo.models.config import PRESETS

    r = subprocess.run(CLI + ["info", "--help"], capture_output=True, text=True, env=ENV)
    text = "".join(r.stdout.split())  # argparse wraps lines, also at hyphens
    assert r.returncode == 0 and all(name in text for name in PRESETS), r.stdout
