"""The diffusion refiner with tiny random models: shared noise, the LR module, determinism, bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

pytest.importorskip("diffusers")
pytest.importorskip("transformers")

from aquastereo.diffusion.consistency import LRSettings, modulate_residuals  # noqa: E402
from aquastereo.diffusion.control import control_images  # noqa: E402
from aquastereo.diffusion.noise import latent_disparity, warp_noise_to_right  # noqa: E402
from aquastereo.geometry import lr_consistency, right_view_disparity, seen_by_both  # noqa: E402

CLI = [sys.executable, "-m", "aquastereo.cli"]


# --- the parts, against hand-made truth ----------------------------------------------------------

def test_noise_warp_keeps_unit_normal_statistics_at_fractional_shifts():
    gen = torch.Generator().manual_seed(0)
    d = np.full((8, 16), 2.3, np.float32)
    vals = []
    for _ in range(400):
        left = torch.randn((1, 4, 8, 16), generator=gen)
        right, matched = warp_noise_to_right(left, d, gen)
        vals.append(right[0][:, torch.from_numpy(matched)].flatten())
    v = torch.cat(vals)
    assert abs(float(v.mean())) < 0.02 and abs(float(v.var()) - 1.0) < 0.03  # bilinear alone: var 0.59
    assert matched[:, :13].all() and not matched[:, 14:].any()


def test_noise_warp_copies_the_left_noise_at_an_integer_shift():
    gen = torch.Generator().manual_seed(1)
    left = torch.randn((1, 4, 6, 12), generator=gen)
    d = np.full((6, 12), 3.0, np.float32)
    d[0, 0] = np.nan  # no match: fresh noise
    right, matched = warp_noise_to_right(left, d, gen)
    assert torch.equal(right[..., 1:, :9], left[..., 1:, 3:])
    assert not matched[0, 0] and not torch.equal(right[..., 0, 0], left[..., 0, 3])


def test_latent_disparity_is_the_block_median_over_the_factor():
    d = np.arange(16, dtype=np.float32).reshape(4, 4)
    d[0, 0] = np.nan
    out = latent_disparity(d, 2, (2, 2))
    np.testing.assert_allclose(out, np.array([[4.0, 4.5], [10.5, 12.5]]) / 2)  # nanmedian of each 2x2 block


def test_control_images_near_is_bright_and_both_views_share_the_scale():
    dl = np.array([[1.0, 5.0, np.nan]], np.float32)
    dr = np.array([[5.0, 9.0, 1.0]], np.float32)
    cl, cr, info = control_images(dl, dr)
    assert cl.shape == (1, 3, 3) and cl[0, 2, 0] == 0.0  # no disparity: black
    assert cl[0, 1, 0] > cl[0, 0, 0] and cr[0, 0, 0] == pytest.approx(cl[0, 1, 0])  # same disparity, same grey
    assert info["disparity_lo"] < info["disparity_hi"]


def test_lr_module_pulls_the_right_residual_to_the_left_at_the_match():
    torch.manual_seed(0)
    h, w = 8, 32
    left = torch.randn(1, 6, h, w)
    shift = 4
    right = torch.roll(left, -shift, dims=-1) + 0.3 * torch.randn(1, 6, h, w)  # right(x) ~ left(x + 4)
    r = torch.cat([left, right])
    d_img = np.full((h * 2, w * 2), shift * 2.0, np.float32)  # image-pixel disparity at a factor-2 level
    d_img[:2, :] = np.nan  # the first latent row has no prior
    (out,), mean = modulate_residuals([r], d_img, d_img, (h * 2, w * 2), LRSettings())
    target = torch.roll(left, -shift, dims=-1)[0, :, 1:, : w - shift]
    before = (right[0, :, 1:, : w - shift] - target).abs().mean()
    after = (out[1, :, 1:, : w - shift] - target).abs().mean()
    assert after < 0.6 * before and 0 < mean <= 1
    assert torch.equal(out[0], left[0]) and torch.equal(out[1, :, 0], right[0, :, 0])  # reference and no-prior rows kept


def test_cross_view_attention_leaves_the_left_view_as_it_was():
    from diffusers.models.attention_processor import Attention, AttnProcessor2_0

    from aquastereo.diffusion.attention import CrossViewAttnProcessor

    torch.manual_seed(0)
    attn = Attention(16, heads=2, dim_head=8)
    x = torch.randn(4, 10, 16)  # two [left, right] pairs of 10 tokens
    attn.set_processor(AttnProcessor2_0())
    alone = attn(x)
    attn.set_processor(CrossViewAttnProcessor())
    both = attn(x)
    torch.testing.assert_close(both[0::2], alone[0::2])
    assert not torch.allclose(both[1::2], alone[1::2])
    same = torch.cat([x[:1], x[:1]])  # identical views: attending to both is attending to one, twice
    torch.testing.assert_close(attn(same)[1], alone[0], atol=1e-5, rtol=1e-5)


# --- the refiner with tiny random weights ----------------------------------------------------------

@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    r = subprocess.run([sys.executable, "-m", "aquastereo.diffusion.tiny", str(root)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert r.returncode == 0 and "RANDOM" in r.stdout, r.stderr
    return root / "sd", root / "controlnet"


@pytest.fixture(scope="module")
def pair():
    from aquastereo.sources import open_source

    s = open_source("procedural:64x96").get(0)
    d_right, _ = right_view_disparity(s.disparity)
    return s, d_right, seen_by_both(s.disparity, np.isfinite(d_right))


def _refine(tiny, pair, **kw):
    from aquastereo.diffusion.refiner import Refiner, RefineSettings
    from aquastereo.diffusion.weights import load_components

    s, d_right, valid = pair
    comps = load_components(str(tiny[0]), str(tiny[1]))
    out = Refiner(comps, RefineSettings(**{"steps": 20, "strength": 0.5, **kw})).refine(
        s.left, s.right, s.disparity, d_right, "coral reef under blue water", seed=3)
    return out, lr_consistency(out.left, out.right, s.disparity, valid)


def test_shared_noise_and_the_lr_module_keep_the_pair_consistent(tiny, pair):
    _, shared = _refine(tiny, pair)
    _, independent = _refine(tiny, pair, noise="independent")
    _, no_lr = _refine(tiny, pair, lr_module=False)
    assert shared.warp_error < 0.8 * independent.warp_error and shared.break_px < independent.break_px
    assert shared.warp_error <= no_lr.warp_error and shared.break_px <= no_lr.break_px


def test_the_same_seed_gives_the_same_pair_and_odd_sizes_are_padded_back(tiny, pair):
    a, _ = _refine(tiny, pair, mode="diffusion", steps=4)
    b, _ = _refine(tiny, pair, mode="diffusion", steps=4)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    from aquastereo.diffusion.refiner import Refiner, RefineSettings
    from aquastereo.diffusion.weights import load_components

    s, d_right, _ = pair
    crop = (slice(0, 50), slice(0, 70))
    out = Refiner(load_components(str(tiny[0]), str(tiny[1])), RefineSettings(steps=4, strength=0.5)).refine(
        s.left[crop], s.right[crop], s.disparity[crop], d_right[crop], "reef", seed=1)
    assert out.left.shape == (50, 70, 3) and out.info["padding"] == {"bottom": 2, "right": 2, "multiple": 4}
    assert out.info["weights"]["random_weights"]


def test_generate_hybrid_keeps_the_physical_pair_and_records_the_refiner(tmp_path, tiny):
    out = tmp_path / "ds"
    args = ["generate", "--out", str(out), "--num", "1", "--renderer", "analytic", "--source", "procedural:48x64",
            "--water", "IB", "--depth-m", "5", "--refine", "diffusion", "--sd", str(tiny[0]), "--controlnet",
            str(tiny[1]), "--steps", "6"]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run(CLI + args, capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "RANDOM weights" in r.stderr, r.stderr
    meta = json.loads((out / "samples/000000/meta.json").read_text())
    assert meta["data_mode"] == "hybrid" and meta["refiner"]["settings"]["noise"] == "shared"
    assert meta["refiner"]["weights"]["sd_sha256"] and meta["physical_lr_consistency"]["n"] > 0
    assert {"physical_left.png", "physical_right.png"} <= set(meta["files"])
    r = subprocess.run(CLI + ["check", str(out)], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "physical" in r.stdout and "hybrid: 1" in r.stdout, r.stdout
    from aquastereo.stereo.datasets import open_dataset

    assert open_dataset(f"aquastereo:{out}", split_by="data_mode").splits == ["hybrid"]  # evaluate groups by it
    again = tmp_path / "again"
    subprocess.run(CLI + [a if a != str(out) else str(again) for a in args], capture_output=True, env=env, check=True)
    for name in ("left.png", "right.png", "meta.json"):
        assert (out / "samples/000000" / name).read_bytes() == (again / "samples/000000" / name).read_bytes()


def test_refiner_bad_input(tmp_path, tiny):
    import shutil

    broken = tmp_path / "sd"
    shutil.copytree(tiny[0], broken)
    shutil.rmtree(broken / "unet")
    single = tmp_path / "sd15.safetensors"
    single.write_bytes(b"x")
    base = ["generate", "--out", str(tmp_path / "never"), "--renderer", "analytic", "--source", "procedural:32x32"]
    ok = ["--refine", "diffusion", "--sd", str(tiny[0]), "--controlnet", str(tiny[1])]
    cases = [
        (["--refine", "diffusion", "--sd", str(broken), "--controlnet", str(tiny[1])], "no unet/"),
        (["--refine", "diffusion", "--sd", str(single), "--controlnet", str(tiny[1])], "--sd-config"),
        (["--refine", "diffusion", "--sd", str(tiny[0])], "--controlnet"),
        (ok + ["--strength", "0"], "--strength"),
        (ok + ["--strength", "1.5"], "--strength"),
        (ok + ["--steps", "2", "--strength", "0.3"], "no denoising step"),
        (ok + ["--device", "cuda"], "no CUDA"),
        (["--sd", str(tiny[0])], "--refine diffusion"),
    ]
    env = dict(os.environ, PYTHONWARNINGS="ignore", CUDA_VISIBLE_DEVICES="")
    for extra, word in cases:
        r = subprocess.run(CLI + base + extra, capture_output=True, text=True, env=env)
        assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, (extra, r.stderr)
    assert not (tmp_path / "never").exists()


def test_max_break_px_resamples_and_records_the_attempts(tmp_path, tiny):
    from aquastereo.cli import main

    out = tmp_path / "ds"
    assert main(["generate", "--out", str(out), "--num", "1", "--renderer", "analytic", "--source", "procedural:32x48",
                 "--water", "IB", "--depth-m", "5", "--refine", "diffusion", "--sd", str(tiny[0]), "--controlnet",
                 str(tiny[1]), "--steps", "4", "--max-break-px", "0", "--max-attempts", "2"]) == 0
    meta = json.loads((out / "samples/000000/meta.json").read_text())
    attempts = meta["refiner"]["attempts"]
    assert len(attempts) == 2 and attempts[0]["seed"] != attempts[1]["seed"]
    assert meta["refiner"]["max_break_px_met"] is False  # random weights never reach 0
    assert meta["lr_consistency"]["break_px"] == pytest.approx(min(a["break_px"] for a in attempts))


def test_check_stats_compares_final_physical_and_clean_views(tmp_path):
    from aquastereo.cli import main
    from aquastereo.check import check_dataset

    out = tmp_path / "cg"
    assert main(["generate", "--out", str(out), "--num", "1", "--renderer", "analytic", "--source", "procedural:32x48",
                 "--water", "3C", "--depth-m", "5"]) == 0
    rep = check_dataset(out, recompute_lr=False, stats=True)
    assert set(rep.realism) == {"final", "clean"}  # a CG set has no physical pair besides its final one
    assert rep.realism["final"]["uciqe"] < rep.realism["clean"]["uciqe"]  # coastal water washes colour out


def test_a_single_file_controlnet_loads_with_its_config(tmp_path, tiny, pair):
    from safetensors.torch import load_file, save_file

    from aquastereo.diffusion.weights import load_components

    state = load_file(str(tiny[1] / "diffusion_pytorch_model.safetensors"))
    single = tmp_path / "control_depth.safetensors"
    save_file(state, str(single))
    comps = load_components(str(tiny[0]), str(single), controlnet_config=str(tiny[1]))
    folder = load_components(str(tiny[0]), str(tiny[1]))
    for k, v in folder.controlnet.state_dict().items():
        assert torch.equal(comps.controlnet.state_dict()[k], v)
    assert comps.record["controlnet"] == str(single) and len(comps.record["controlnet_sha256"]) == 64


def test_a_single_file_sd_checkpoint_in_the_original_layout_loads_offline(tmp_path, tiny):
    """The tiny model written as one checkpoint in the original (LDM) layout, as SD 1.5 files are
    distributed, loads through --sd FILE --sd-config DIR to the same tensors as the folder."""
    from ldm_layout import write_ldm_checkpoint

    from aquastereo.diffusion.weights import load_components

    single = write_ldm_checkpoint(tiny[0], tmp_path / "v1-5-tiny.safetensors")
    one = load_components(str(single), str(tiny[1]), sd_config=str(tiny[0]))
    folder = load_components(str(tiny[0]), str(tiny[1]))
    for part in ("unet", "vae", "text_encoder"):
        a, b = getattr(folder, part).state_dict(), getattr(one, part).state_dict()
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), part
    assert one.record["sd"] == str(single)
