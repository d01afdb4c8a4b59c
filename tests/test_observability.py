"""Observable data: the direct signal against the camera's floor, and the scene put at a range its water shows."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import spearmanr

from aquastereo.generate import GenerateConfig, _resolve_quietly, open_config_source, placed_pair, plan, run_generate
from aquastereo.geometry import seen_by_both
from aquastereo.io import linear_to_srgb8, read_mask, srgb_to_linear
from aquastereo.render.observability import CameraNoise, pair_observable, view_observable
from aquastereo.sample import Calibration, StereoSample
from aquastereo.sources.scale import (
    MAX_ATTENUATION_LENGTHS, ScenePolicy, median_range, placement_draws, rescale_range, scene_scale,
)
from aquastereo.stereo.datasets import open_dataset

from clirun import run_in_process


def _fields(total, direct):
    return np.full((1, 1, 3), total, np.float32), np.full((1, 1, 3), direct, np.float32)


def test_a_direct_signal_is_counted_in_the_codes_it_adds():
    # all of a mid-grey pixel is direct: it adds code(0.2) - code(0) codes, far above any floor
    assert view_observable(*_fields(0.2, 0.2))[0, 0]
    # a direct signal of 1e-4 on a bright veil moves no 8-bit code: nothing to see
    assert not view_observable(*_fields(0.8, 1e-4))[0, 0]
    # exactly at the boundary: the direct part that adds 2 codes at margin 2 (noise below a code there)
    veil = 0.5
    lo_code = int(linear_to_srgb8(np.array([veil], np.float32))[0])
    # the smallest linear step that puts the code two above the veil's
    d = next(d for d in np.linspace(0, 0.05, 5001)
             if int(linear_to_srgb8(np.array([veil + d], np.float32))[0]) >= lo_code + 2)
    quiet = CameraNoise(full_well_e=1e9, read_noise_e=0.0)
    assert view_observable(*_fields(veil + d, d), margin=2.0, noise=quiet)[0, 0]
    assert not view_observable(*_fields(veil + d * 0.5, d * 0.5), margin=2.0, noise=quiet)[0, 0]
    # noise raises the floor: a shot-noise-limited sensor (100 electrons at full scale) hides the same step
    assert not view_observable(*_fields(veil + d, d), margin=2.0, noise=CameraNoise(100.0, 0.0))[0, 0]


def test_the_pair_needs_the_match_observable_in_the_right_view():
    valid = np.ones((1, 6), bool)
    disp = np.full((1, 6), 2.0, np.float32)
    left = np.ones((1, 6), bool)
    right = np.array([[True, False, True, True, True, True]])
    obs = pair_observable(valid, disp, left, right)
    # left x lands on right x - 2: x = 3 lands on the hidden right pixel 1; x < 2 land outside
    assert obs.tolist() == [[False, False, True, False, True, True]]


def _pair(z: float = 2.0) -> StereoSample:
    rng = np.random.default_rng(0)
    img = rng.random((20, 30, 3)).astype(np.float32)
    return StereoSample(img, img, np.full((20, 30), 12.0, np.float32), Calibration(60.0, 60.0, 14.5, 9.5, 0.1))


def test_rescaling_keeps_images_and_disparity_and_scales_range():
    src = _pair()
    r0 = median_range(src)
    out = rescale_range(src, 3.0)
    assert np.array_equal(out.left, src.left) and np.array_equal(out.disparity, src.disparity)
    assert out.calibration.baseline == pytest.approx(0.3)
    assert median_range(out) == pytest.approx(3.0 * r0, rel=1e-6)


def test_visibility_puts_the_median_range_at_the_drawn_attenuation_lengths():
    src = _pair()
    policy = ScenePolicy("visibility", (0.5, 2.0))
    for u in (0.0, 0.37, 0.999):
        s, rec = scene_scale(policy, src, u, c_clearest=0.4)
        target = 0.5 * 4.0 ** u
        assert median_range(rescale_range(src, s)) * 0.4 == pytest.approx(target, rel=1e-6)
        assert rec["attenuation_lengths"] == pytest.approx(target)
    s, _ = scene_scale(ScenePolicy("range", (3.0, 3.0)), src, 0.8, c_clearest=5.0)
    assert median_range(rescale_range(src, s)) == pytest.approx(3.0, rel=1e-6)
    assert scene_scale(ScenePolicy("native"), src, 0.8, 5.0)[0] == 1.0


def test_placement_draws_do_not_depend_on_the_set_size():
    assert placement_draws(3, 17) == placement_draws(3, 17)
    assert placement_draws(3, 17) != placement_draws(4, 17)
    draws = np.array([placement_draws(0, i) for i in range(64)])
    assert (draws >= 0).all() and (draws < 1).all()
    assert abs(np.corrcoef(draws.T)[0, 1]) < 0.1  # a low-discrepancy design: no chance correlation


@pytest.mark.parametrize("hold", ["range", "visibility"])
def test_a_water_sweep_holds_range_or_visibility(tmp_path, hold):
    cfg = GenerateConfig(out=str(tmp_path / "s"), source="procedural:24x32", num=1, renderer="analytic", spp=1,
                         water="IB", sweeps=["water=IB,3C"], hold=hold)
    source = open_config_source(cfg)
    placed = []
    for item in plan(cfg, None):
        src, rec = placed_pair(cfg, item, source.get(item.source_index))
        placed.append((rec["median_range_m"], float(np.min(_resolve_quietly(item.condition).c)) * rec["median_range_m"]))
    (r_ib, l_ib), (r_3c, l_3c) = placed
    if hold == "range":
        assert r_ib == pytest.approx(r_3c)
        assert l_3c > 3 * l_ib
    else:
        assert l_ib == pytest.approx(l_3c)
        assert r_3c < r_ib / 3


def _render(tmp_path, name, water, range_m):
    out = tmp_path / name
    r = run_in_process("generate", "--out", str(out), "--num", "1", "--scale", "0.125", "--renderer", "analytic",
                       "--water", water, "--range-m", range_m)
    assert r.returncode == 0, r.stderr
    return out, r.stderr


def test_an_invisible_sample_is_caught_and_left_out(tmp_path):
    far, said = _render(tmp_path, "far", "3C", "10")
    line = json.loads((far / "manifest.jsonl").read_text().splitlines()[0])
    assert line["scene_scale"]["median_range_m"] == pytest.approx(10.0)
    assert line["observability"]["fraction"] < 0.05
    assert "warning: only" in said and "observable:" in said
    near, said = _render(tmp_path, "near", "IB", "1")
    assert json.loads((near / "manifest.jsonl").read_text().splitlines()[0])["observability"]["fraction"] > 0.9
    assert "warning" not in said
    # the written images agree: the far pair's left view is flat veil, the near one's is textured
    sample = far / "samples" / "000000"
    observable, valid = read_mask(sample / "observable.png"), read_mask(sample / "valid.png")
    assert not (observable & ~valid).any()
    # evaluation and training count valid and observable pixels by default; mask=valid restores valid alone
    default = open_dataset(f"aquastereo:{far}")
    assert default.to_dict()["mask"] == "valid.png and observable.png"
    assert np.array_equal(default[0].valid, observable & valid)
    assert np.array_equal(open_dataset(f"aquastereo:{far}?mask=valid")[0].valid, valid)
    assert np.array_equal(open_dataset(f"aquastereo-clean:{far}")[0].valid, valid)  # the clean pair shows it all
    report = run_in_process("check", str(far))
    assert report.returncode == 0 and "observable   " in report.stdout


@pytest.mark.parametrize("args, says", [
    (["--range-m", "4:2"], "reversed"),
    (["--range-m", "0:3"], "positive"),
    (["--range-m", "-1"], "positive"),
    (["--visibility", f"1:{MAX_ATTENUATION_LENGTHS + 1:.1f}"], "attenuation lengths"),
    (["--visibility", "0:1"], "positive"),
    (["--visibility", "1:2", "--range-m", "1:2"], "give one"),
    (["--observable-margin", "-1"], "observable-margin"),
    (["--scene-margin", "-0.1"], "--scene-margin must lie in"),
    (["--scene-margin", "2.5"], "--scene-margin must lie in"),
    (["--scene-margin", "nan"], "--scene-margin must lie in"),
    (["--range-m", "far"], "two numbers"),
])
def test_bad_scene_scale_flags_are_refused(tmp_path, args, says):
    out = tmp_path / "bad"
    r = run_in_process("generate", "--out", str(out), "--source", "procedural:24x32", "--num", "1",
                       "--renderer", "analytic", *args)
    assert r.returncode == 2
    assert says in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not out.exists()


@pytest.mark.parametrize("out, says", [("x" * 300, "300 bytes long"), ("", "--out is empty")])
def test_an_out_the_file_system_cannot_hold_is_refused(tmp_path, out, says):
    """issue 27, T4 and the empty --out: one line, exit 2, nothing written."""
    target = str(tmp_path / out) if out else ""
    r = run_in_process("generate", "--out", target, "--source", "procedural:24x32", "--num", "1",
                       "--renderer", "analytic")
    assert r.returncode == 2 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_bad_mask_option_is_refused(tmp_path):
    r = run_in_process("evaluate", "--method", "sgbm", "--dataset", f"aquastereo:{tmp_path}?mask=some")
    assert r.returncode == 2 and "mask" in r.stderr


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_a_random_set_shows_its_scenes_and_no_shortcut(tmp_path):
    """The default --prompt random procedural set: its scenes are seen, and veil and range do not give disparity."""
    from aquastereo.render.analytic import render_pair_analytic

    cfg = GenerateConfig(out=str(tmp_path / "random"), source="procedural:64x96", num=32, renderer="analytic",
                         spp=1, prompt="random")
    store = run_generate(cfg, progress=False)
    lines = [json.loads(x) for x in (store.root / "manifest.jsonl").read_text().splitlines()]
    fractions = [line["observability"]["fraction"] for line in lines]
    assert np.median(fractions) >= 0.8
    # veil fraction (veil / total, from the render's own passes) and range against disparity, pooled
    source = open_config_source(cfg)
    veil_fraction, ranges, disparity, per_pair = [], [], [], []
    for item in plan(cfg, None):
        src, _ = placed_pair(cfg, item, source.get(item.source_index))
        cond = item.condition
        r = render_pair_analytic(srgb_to_linear(src.left), srgb_to_linear(src.right), src.disparity,
                                 src.calibration, _resolve_quietly(cond), cond.lights, cond.spot_power,
                                 depth_m=cond.depth_m, sun_zenith_deg=cond.sun_zenith_deg, keep_parts=True)
        veil, direct = r.veil[0].sum(axis=2), r.direct[0].sum(axis=2)
        valid = seen_by_both(src.disparity, r.right_valid) & (veil + direct > 0)  # spots alone leave black pixels
        veil_fraction.append((veil / (veil + direct))[valid])
        ranges.append(r.left_range[valid])
        disparity.append(src.disparity[valid])
        per_pair.append((np.median(r.left_range[valid]), np.median(src.disparity[valid])))
    d = np.concatenate(disparity)
    assert abs(spearmanr(np.concatenate(veil_fraction), d).statistic) <= 0.3
    # Within a pair range and disparity are one function (z = fx b / d): pooled, the pairs' own baselines and
    # ranges loosen it (it would be -1 with one rig and water). At 32 pairs the pooled value still moves with the
    # draw of waters: -0.22, -0.44, -0.11, -0.13 for seeds 0-3 (benchmarks/results/observability.md).
    assert abs(spearmanr(np.concatenate(ranges), d).statistic) < 0.5
    # the one-to-one map is gone: pairs at similar ranges have disparities that differ many times over
    per_pair = np.array(per_pair)
    order = np.argsort(per_pair[:, 0])
    spread = [per_pair[order[i:i + 8], 1].max() / per_pair[order[i:i + 8], 1].min() for i in range(0, 32, 8)]
    assert min(spread) > 3
    # the training data's disparities reach those of real underwater pairs (several to tens of px)
    assert np.percentile(d, 90) > 8


def test_scene_margin_is_recorded_by_both_renderers(tmp_path):
    from aquastereo.generate.config import SCENE_MARGIN

    out = tmp_path / "mitsuba"
    r = run_in_process("generate", "--out", str(out), "--source", "procedural:24x32", "--num", "1",
                       "--renderer", "mitsuba", "--water", "II", "--spp", "4", "--no-progress")
    assert r.returncode == 0, r.stderr
    meta = json.loads(next(out.rglob("meta.json")).read_text())
    assert meta["renderer"]["margin"] == SCENE_MARGIN and meta["renderer"]["margin_faces"] > 0
    for margin, want in ((None, SCENE_MARGIN), ("0", 0.0)):
        out = tmp_path / f"analytic-{margin}"
        extra = [] if margin is None else ["--scene-margin", margin]
        r = run_in_process("generate", "--out", str(out), "--source", "procedural:24x32", "--num", "1",
                           "--renderer", "analytic", "--water", "II", "--no-progress", *extra)
        assert r.returncode == 0, r.stderr
        meta = json.loads(next(out.rglob("meta.json")).read_text())
        assert meta["renderer"]["margin"] == want
