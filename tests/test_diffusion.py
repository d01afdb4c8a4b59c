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
from aquastereo.diffusion.noise import latent_disparity, pair_noise, warp_noise, warp_noise_integral  # noqa: E402
from aquastereo.geometry import lr_consistency, right_view_disparity, seen_by_both  # noqa: E402

CLI = [sys.executable, "-m", "aquastereo.cli"]


# --- the parts, against hand-made truth ----------------------------------------------------------

F = 8  # the VAE's downsampling
H, W = 12, 24  # latent


def _warped_stats(d_img: np.ndarray, warp: str, trials: int = 150):
    """Pooled warped values over many seeds, and the products of horizontal neighbours (both warped)."""
    gen = torch.Generator().manual_seed(0)
    vals, pairs = [], []
    for _ in range(trials):
        right, share = warp_noise(torch.randn((1, 4, H, W), generator=gen), d_img, F, gen, warp)
        m = share == 1.0
        r = right[0].numpy()
        both = m[:, :-1] & m[:, 1:]
        vals.append(r[:, m].ravel())
        pairs.append((r[:, :, :-1] * r[:, :, 1:])[:, both].ravel())
    return np.concatenate(vals), float(np.concatenate(pairs).mean())


@pytest.mark.parametrize("name", ["3.25", "3.5", "slanted"])
def test_the_integral_warp_keeps_the_right_noise_iid_normal(name):
    """Fractional and slanted disparities: every warped value N(0, 1), neighbours uncorrelated (the
    bilinear warp, the witness that the test can see it, correlates them)."""
    from scipy import stats

    d = {"3.25": np.full((H * F, W * F), 3.25 * F), "3.5": np.full((H * F, W * F), 3.5 * F),
         "slanted": np.tile(np.linspace(10.0, 60.0, W * F), (H * F, 1))}[name]
    v, corr = _warped_stats(d, "integral")
    assert abs(v.mean()) < 0.02 and abs(v.var() - 1.0) < 0.03
    assert abs(corr) <= 0.02
    assert stats.normaltest(v[:20000]).pvalue > 0.01 and stats.kstest(v[:20000], "norm").pvalue > 0.01
    _, old = _warped_stats(d, "bilinear", trials=40)
    assert old > 0.1  # 0.30 at 3.25, 0.50 at 3.5: what the issue measured


def test_the_integral_warp_carries_the_left_noise_along_the_disparity(device):
    gen = torch.Generator().manual_seed(1)
    left = torch.randn((1, 4, H, W), generator=gen).to(device)
    d = np.full((H * F, W * F), 3.0 * F)  # an integer latent shift copies the left values unchanged
    d[:F, :F] = np.nan  # no match in the first latent pixel: fresh noise there
    right, share = warp_noise_integral(left, d, F, gen)
    assert right.device == left.device
    torch.testing.assert_close(right[..., 1:, : W - 3], left[..., 1:, 3:], rtol=0, atol=1e-5)
    assert share[0, 0] == 0 and not torch.allclose(right[..., 0, 0], left[..., 0, 3])
    assert (share[:, W - 3:] == 0).all()  # their match is past the left image's edge
    # a quarter-pixel shift: each right value takes 6 columns of one left value and 2 of the next
    gens = [torch.Generator().manual_seed(k) for k in range(300)]
    a, b = [], []
    for g in gens:
        lft = torch.randn((1, 1, 2, 8), generator=g)
        r, _ = warp_noise_integral(lft, np.full((2 * F, 8 * F), 2 * F + 2.0), F, g)
        a.append(float(r[0, 0, 0, 0] * lft[0, 0, 0, 2]))
        b.append(float(r[0, 0, 0, 0] * lft[0, 0, 0, 3]))
    assert np.mean(a) == pytest.approx(0.75, abs=0.1) and np.mean(b) == pytest.approx(0.25, abs=0.1)


def test_occlusion_is_decided_per_pixel_not_per_block():
    """A 5-px disoccluded strip straddling two latent blocks: the old block median left no fresh column;
    now exactly the strip's pixels draw fresh noise (the share that took the left's noise says where)."""
    d = np.full((H * F, W * F), 16.0)
    d[:, 45:50] = np.nan  # columns 45-49: blocks 5 (3 columns) and 6 (2 columns)
    _, share = warp_noise_integral(torch.randn(1, 4, H, W), d, F, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(share[:, 5], 5 / 8)
    np.testing.assert_allclose(share[:, 6], 6 / 8)
    assert (share[:, :5] == 1).all() and (share[:, 7 : W - 2] == 1).all()
    assert np.isfinite(latent_disparity(d, F, (H, W))[:, 5:7]).all()  # the block median saw no gap here


def test_two_right_pixels_never_share_one_left_sub_pixel():
    from aquastereo.diffusion.noise import _sources

    d = np.array([[4.0, 3.4, 2.6, 1.0, np.nan, 9.0]])  # columns 1 and 2 both round to 4
    src, keep = _sources(d, 6)
    assert src[0, :4].tolist() == [4, 4, 5, 4] and keep[0].tolist() == [True, False, True, False, False, False]


def test_pair_noise_keeps_the_left_field_and_independent_noise_is_independent():
    d = np.full((H * F, W * F), 20.0)
    l1, r1, share = pair_noise((1, 4, H, W), d, F, seed=5)
    l2, r2, zero = pair_noise((1, 4, H, W), d, F, seed=5, shared=False)
    assert torch.equal(l1, l2) and 0.8 < share < 1 and zero == 0.0
    assert abs(float((r2 * l1).mean())) < 0.05


def test_latent_disparity_is_the_block_median_over_the_factor():
    d = np.arange(16, dtype=np.float32).reshape(4, 4)
    d[0, 0] = np.nan
    out = latent_disparity(d, 2, (2, 2))
    np.testing.assert_allclose(out, np.array([[4.0, 4.5], [10.5, 12.5]]) / 2)  # nanmedian of each 2x2 block
    d[0, 1] = d[1, 0] = np.nan  # 3 of 4 missing: below half, no match
    assert np.isnan(latent_disparity(d, 2, (2, 2))[0, 0])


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
    d_img = np.full((h * 8, w * 8), shift * 8.0, np.float32)  # image-pixel disparity at a factor-8 level
    d_img[:8, :] = np.nan  # the first latent row has no prior
    (out,), mean = modulate_residuals([r], d_img, d_img, (h * 8, w * 8), LRSettings())
    target = torch.roll(left, -shift, dims=-1)[0, :, 1:, : w - shift]
    before = (right[0, :, 1:, : w - shift] - target).abs().mean()
    after = (out[1, :, 1:, : w - shift] - target).abs().mean()
    assert after < 0.6 * before and 0 < mean <= 1
    assert torch.equal(out[0], left[0]) and torch.equal(out[1, :, 0], right[0, :, 0])  # reference and no-prior rows kept


def test_lr_mask_is_an_absolute_confidence_and_its_ranges_are_in_image_pixels():
    """Features that cannot tell the candidates apart give a mask near 0 everywhere (the old mask was
    divided by its image maximum, so its best location got 1); the search spans the same image pixels
    at every level."""
    from aquastereo.diffusion.consistency import search_offsets

    torch.manual_seed(1)
    h, w = 8, 32
    flat = torch.ones(2, 6, h, w)  # every candidate looks the same and has the same prior
    flat[0] = 2.0  # the left residual differs from the right's: a mask above 0 would pull the right towards 2
    d_img = np.full((h * 2, w * 2), 8.0, np.float32)
    (out,), mean = modulate_residuals([flat], d_img, d_img, (h * 2, w * 2), LRSettings(lam=1.0))
    assert mean == pytest.approx(0.0, abs=1e-6)
    assert torch.equal(out[0], flat[0])  # the left view is never changed
    torch.testing.assert_close(out[1], flat[1], atol=1e-5, rtol=0)
    s = LRSettings()
    assert [search_offsets(s.search_px, f) for f in (8, 16, 32, 64)] == [3, 2, 1, 1]  # +-24 image px, at least 1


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


def test_epipolar_attention_gives_no_weight_off_the_row_band_and_a_full_band_is_global(device):
    from diffusers.models.attention_processor import Attention

    from aquastereo.diffusion.attention import CrossViewAttnProcessor, epipolar_mask, level_grid, set_latent_shape

    torch.manual_seed(0)
    rows, cols = 6, 5
    attn = Attention(16, heads=2, dim_head=8).to(device)
    x = torch.randn(2, rows * cols, 16).to(device)  # one [left, right] pair
    proc = CrossViewAttnProcessor(band=1)
    set_latent_shape([proc], (rows, cols))
    attn.set_processor(proc)
    out = attn(x)
    y = x.clone()
    changed_rows = [0, 4, 5]  # the left's tokens more than one row from row 2
    for r in changed_rows:
        y[0, r * cols:(r + 1) * cols] = torch.randn(cols, 16, device=device)
    again = attn(y)
    # a right token of row 2 sees left rows 1-3 only: changing the others changes nothing at all
    assert torch.equal(again[1, 2 * cols:3 * cols], out[1, 2 * cols:3 * cols])
    assert not torch.allclose(again[1, 5 * cols:], out[1, 5 * cols:])  # row 5 does see row 4 and 5
    m = epipolar_mask(rows, cols, 1)
    assert m.shape == (30, 60) and m[:, :30].all() and int(m[2 * cols, 30:].sum()) == 3 * cols
    glob = CrossViewAttnProcessor(band=None)
    attn.set_processor(glob)
    reference = attn(x)
    for band in (rows - 1, 100):  # a band as tall as the level is the global form
        p = CrossViewAttnProcessor(band=band)
        set_latent_shape([p], (rows, cols))
        attn.set_processor(p)
        torch.testing.assert_close(attn(x), reference)
    # the mask against a hand computation of the masked softmax: the same numbers
    p = CrossViewAttnProcessor(band=0)
    set_latent_shape([p], (rows, cols))
    attn.set_processor(p)
    got = attn(x)
    q, k, v = attn.to_q(x), attn.to_k(x), attn.to_v(x)
    split = lambda t: t.view(2, -1, 2, 8).transpose(1, 2)  # noqa: E731
    q, k, v = split(q), split(k), split(v)
    keys, vals = torch.cat([k[1], k[0]], 1), torch.cat([v[1], v[0]], 1)
    logits = q[1] @ keys.transpose(-1, -2) / 8 ** 0.5
    off = ~epipolar_mask(rows, cols, 0).to(device)
    weights = logits.masked_fill(off, float("-inf")).softmax(-1)
    assert (weights[:, :, 30:][:, off[:, 30:]] == 0).all()
    hand = attn.to_out[0]((weights @ vals).transpose(0, 1).reshape(rows * cols, 16))
    torch.testing.assert_close(got[1], hand, atol=1e-5, rtol=1e-5)
    assert level_grid((12, 23), 6 * 12) == (6, 12) and level_grid((12, 23), 3 * 6) == (3, 6)
    with pytest.raises(ValueError):
        CrossViewAttnProcessor(band=-1)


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


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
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
    other = tmp_path / "cn-other"  # a ControlNet built for another UNet (SDXL-like cross-attention width)
    shutil.copytree(tiny[1], other)
    cfg = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps({**cfg, "cross_attention_dim": 2048}))
    cut = tmp_path / "cn-cut"  # a download that stopped part-way
    shutil.copytree(tiny[1], cut)
    weights = cut / "diffusion_pytorch_model.safetensors"
    weights.write_bytes(weights.read_bytes()[:200])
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
        (["--refine", "diffusion", "--sd", str(tiny[0]), "--controlnet", str(tiny[0] / "unet")],
         "is a UNet2DConditionModel, not ControlNetModel"),
        (["--refine", "diffusion", "--sd", str(tiny[0]), "--controlnet", str(other)], "cross_attention_dim 2048"),
        (["--refine", "diffusion", "--sd", str(tiny[0]), "--controlnet", str(cut)], "not a readable safetensors"),
        (ok + ["--epipolar-band", "-1"], "--epipolar-band"),
        (ok + ["--steps", "5000"], "--steps must be in 1..1000"),
        (ok + ["--guidance", "nan"], "--guidance"),
        # refiner flags without --refine: the run would ignore them, so it refuses them
        (["--mode", "diffusion", "--steps", "2", "--max-break-px", "1"], "--mode, --steps, --max-break-px are for"),
        (["--strength", "0.35"], "--strength is for the diffusion refiner"),  # even at its default value
        (["--cross-view", "off"], "--cross-view is for"),
        (["--no-lr-module"], "--lr-module is for"),
        (["--noise", "independent"], "--noise is for"),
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


def test_the_latent_shape_lives_only_while_a_pair_is_refined():
    from aquastereo.diffusion.attention import CrossViewAttnProcessor, latent_shape

    procs = [CrossViewAttnProcessor(2), CrossViewAttnProcessor(None)]
    with latent_shape(procs, (6, 10)):
        assert all(p.latent_shape == (6, 10) for p in procs)
    assert all(p.latent_shape is None for p in procs)
    with pytest.raises(RuntimeError), latent_shape(procs, (4, 4)):
        raise RuntimeError("a refine that fails")
    assert all(p.latent_shape is None for p in procs)
