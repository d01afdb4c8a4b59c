"""The analytic renderer against closed forms and the shared light model."""

import dataclasses

import numpy as np
import pytest

from aquastereo.geometry import lr_consistency, ray_directions
from aquastereo.io import linear_to_srgb, srgb_to_linear
from aquastereo.media import WaterCondition, resolve_optics
from aquastereo.media.light import in_water_light
from aquastereo.render.analytic import render_pair_analytic
from aquastereo.sample import Calibration
from aquastereo.sources.motorcycle import load_motorcycle


def test_pure_absorber_is_beer_lambert_exactly():
    """Turbidity 0, one wavelength per band: no veil, and the surface's light falls as exp(-a r) (a = c),
    forward model or not."""
    cal = Calibration(fx=50.0, fy=50.0, cx=15.5, cy=11.5, baseline=0.1)
    d = np.full((24, 32), 2.5, np.float32)  # z = 2 m
    tex = np.full((24, 32, 3), 0.5, np.float32)
    cond = WaterCondition(water_type="II", depth_m=3.0, turbidity=0.0)
    optics = dataclasses.replace(resolve_optics(cond), spectral=None)
    for direct in ("forward", "beam"):
        r = render_pair_analytic(tex, tex, d, cal, optics, depth_m=3.0, direct=direct)
        want = 0.5 * np.asarray(optics.sun_at_depth) * np.exp(-np.asarray(optics.a) * r.left_range[..., None])
        np.testing.assert_allclose(r.left_linear, want, rtol=1e-5)
        assert np.all(r.veil == 0)


@pytest.mark.parametrize("wall_m", [1.0, 4.0, 8.0])
def test_a_pure_absorber_wall_takes_the_spectral_transmission(wall_m):
    """A white wall through a steeply absorbing water (b = 0, a CDOM-like a(λ) given through custom IOPs):
    the analytic direct ÷ J equals the band's spectral transmission ``∫ S E_d e^{-a r} / ∫ S E_d`` (E_d:
    D65 through ``e^{-a z / mu_w}``), computed here from colour-science alone, within 2 % in every channel.
    Measured 1.000-1.001; one coefficient per band gives 0.89 / 0.79 / 0.47 of it at 8 m."""
    import colour

    wl = np.arange(400.0, 701.0, 1.0)
    a = 0.08 + 1.6 * np.exp(-0.014 * (wl - 400.0)) + 0.5 / (1.0 + np.exp(-(wl - 640.0) / 15.0))
    cond = WaterCondition(water_type="custom", depth_m=4.0, sun_zenith_deg=30.0,
                          custom_iops={"wavelength_nm": wl.tolist(), "a": a.tolist(), "b": [0.0] * len(wl)})
    optics = resolve_optics(cond)
    f = 40.0
    cal = Calibration(fx=f, fy=f, cx=0.5, cy=0.5, baseline=0.1)  # a 2 x 2 view around the axis
    d = np.full((2, 2), f * 0.1 / wall_m, np.float32)
    tex = np.ones((2, 2, 3), np.float32)
    r = render_pair_analytic(tex, tex, d, cal, optics, depth_m=4.0, sun_zenith_deg=30.0, shading="flat")
    got = r.left_linear.reshape(-1, 3).mean(0) / np.asarray(optics.sun_at_depth)
    shape = colour.SpectralShape(400, 700, 1)
    sens = colour.MSDS_CAMERA_SENSITIVITIES[cond.camera].copy().align(shape)
    ed = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values * np.exp(-a * 4.0 / np.cos(np.radians(30.0)))
    rng = float(r.left_range.mean())
    for band, label in enumerate(("red", "green", "blue")):
        s_c = sens.values[:, list(sens.labels).index(label)]
        want = np.trapezoid(s_c * ed * np.exp(-a * rng), wl) / np.trapezoid(s_c * ed, wl)
        assert got[band] == pytest.approx(want, rel=0.02), (label, got[band] / want)


def test_render_is_direct_plus_the_light_models_veil():
    """The image is the direct part plus the light model's veil for each pixel's ray and range."""
    cal = Calibration(fx=50.0, fy=50.0, cx=15.5, cy=11.5, baseline=0.1)
    d = np.full((24, 32), 5.0, np.float32)  # z = 1 m
    tex = np.full((24, 32, 3), 0.5, np.float32)
    cond = WaterCondition(water_type="II", depth_m=3.0)
    optics = resolve_optics(cond)
    light = in_water_light(cond, optics)
    r = render_pair_analytic(tex, tex, d, cal, optics, depth_m=3.0, light=light, direct="beam")
    spectral = optics.spectral_factor("direct", r.left_range)
    dirs = ray_directions(24, 32, cal)
    from aquastereo.media.light import blocker_range

    veil = light.veil(dirs, r.left_range, blocker_range(r.left_range))
    direct = 0.5 * np.asarray(optics.sun_at_depth) * np.exp(-np.asarray(optics.c) * r.left_range[..., None])
    np.testing.assert_allclose(r.left_linear, direct * spectral + veil, rtol=1e-5)
    # With forward scattering the surface keeps more of its light than Beer-Lambert says.
    fwd = render_pair_analytic(tex, tex, d, cal, optics, depth_m=3.0, light=light)
    assert np.all(fwd.direct[0] >= r.direct[0] - 1e-7) and fwd.direct[0].mean() > 1.05 * r.direct[0].mean()
    # A uniform fronto-parallel plane: where the right view sees the plane it matches the left.
    assert r.right_valid[:, :27].all() and not r.right_valid[:, 28:].any()
    np.testing.assert_allclose(r.right_linear[:, 4:27], r.left_linear[:, 4:27], rtol=1e-4)


def test_spot_lights_add_their_backscatter():
    cal = Calibration(fx=50.0, fy=50.0, cx=15.5, cy=11.5, baseline=0.1)
    d = np.full((24, 32), 2.5, np.float32)
    black = np.zeros((24, 32, 3), np.float32)
    cond = WaterCondition(water_type="1C", depth_m=3.0, lights="spot")
    r = render_pair_analytic(black, black, d, cal, resolve_optics(cond), lights="spot", depth_m=3.0)
    assert np.all(r.left_linear > 0)  # a black scene glows with the spots' light scattered by the water
    assert r.settings["spot_backscatter"].startswith("single scattering")
    clear = render_pair_analytic(black, black, d, cal, resolve_optics(cond.replace(turbidity=0.0)), lights="spot",
                                 depth_m=3.0)
    assert np.all(clear.left_linear == 0)


def test_motorcycle_pair_stays_lr_consistent():
    s = load_motorcycle()
    optics = resolve_optics(WaterCondition(water_type="IB", depth_m=5.0))
    r = render_pair_analytic(srgb_to_linear(s.left), srgb_to_linear(s.right), s.disparity, s.calibration, optics)
    gain = 0.9 / np.percentile(r.left_linear.max(axis=2), 99.5)
    lr = lr_consistency(linear_to_srgb(r.left_linear * gain), linear_to_srgb(r.right_linear * gain), s.disparity)
    assert lr.break_px <= 1.0
    assert lr.n > 0.8 * s.disparity.size


def _spread_by_direct_sum(signal, range_m, cal, light):
    """The forward-scattered light as an explicit sum over source and receiving pixels (no FFT), full
    resolution: each source pixel's two range layers, each receiving pixel's two ranges, the kernel of
    the pair (a layer behind the receiver's surface gives only what was scattered in front of it)."""
    from aquastereo.media.light import SPREAD_RANGES_M
    from aquastereo.render.analytic import spread_kernels

    h, w = range_m.shape
    kernel = spread_kernels(light, cal.fx, cal.fy, h, w, 1)
    levels = SPREAD_RANGES_M

    def layers(r):
        j = int(np.searchsorted(levels, r, side="right") - 1)
        t = (np.log(r) - np.log(levels[j])) / (np.log(levels[j + 1]) - np.log(levels[j]))
        return ((j, 1.0 - t), (j + 1, t))

    seen = list(zip(*np.nonzero(np.isfinite(range_m))))
    receiving = sorted({k for y, x in seen for k, _ in layers(range_m[y, x])})
    kernels = {}
    got = {k: np.zeros((h, w, 3)) for k in receiving}  # the light received at range k, every pixel
    for y, x in seen:
        for j, wj in layers(range_m[y, x]):
            for k in receiving:
                if (j, k) not in kernels:
                    kernels[j, k] = kernel(j, k).transpose(1, 2, 0)
                got[k] += wj * signal[y, x] * kernels[j, k][h - 1 - y: 2 * h - 1 - y, w - 1 - x: 2 * w - 1 - x]
    out = np.zeros((h, w, 3))
    for y, x in seen:
        for k, wk in layers(range_m[y, x]):
            out[y, x] += wk * got[k][y, x]
    return out


def test_forward_spread_equals_the_direct_sum_and_views_do_not_mix():
    """The FFT convolution (on a 2n-1 grid: no wrap-around) equals summing each pixel's spread kernel,
    including a bright pixel in a corner, and two views batched together stay apart."""
    import torch

    from aquastereo.render.analytic import scattered_light

    cal = Calibration(fx=20.0, fy=20.0, cx=10.5, cy=7.5, baseline=0.1)
    cond = WaterCondition(water_type="1C", depth_m=3.0)
    light = in_water_light(cond)
    rng = np.random.default_rng(3)
    sig = rng.uniform(0.0, 1.0, (2, 16, 22, 3))
    sig[0, 0, 0] = 50.0  # a corner light: any wrap-around would show on the far side
    rng_m = rng.uniform(0.4, 9.0, (2, 16, 22))
    rng_m[1, 3:6, 4:9] = np.inf  # open water: no surface there
    got = scattered_light(torch.tensor(sig), torch.tensor(rng_m), cal, light).numpy()
    for v in range(2):
        want = _spread_by_direct_sum(sig[v], rng_m[v], cal, light)
        np.testing.assert_allclose(got[v], want, rtol=1e-9, atol=1e-12 * want.max())
        alone = scattered_light(torch.tensor(sig[v: v + 1]), torch.tensor(rng_m[v: v + 1]), cal, light).numpy()
        np.testing.assert_allclose(got[v], alone[0], rtol=1e-9, atol=1e-14)
    assert np.all(got[1, 3:6, 4:9] == 0) and got[0].max() > 0


def test_forward_spread_in_bands_equals_one_band(monkeypatch):
    """At reduced resolution (3 x 3 blocks, the last block row cut by the picture's edge), summing the
    layers band by band of block rows gives what one band gives, and every block's pixels share its value."""
    import torch

    import aquastereo.render.analytic as analytic

    cal = Calibration(fx=20.0, fy=20.0, cx=10.5, cy=7.5, baseline=0.1)
    light = in_water_light(WaterCondition(water_type="1C", depth_m=3.0))
    rng = np.random.default_rng(4)
    sig = torch.tensor(rng.uniform(0.0, 1.0, (2, 16, 22, 3)))
    rng_m = rng.uniform(0.4, 9.0, (2, 16, 22))
    rng_m[0, 2:4, 5:7] = np.nan  # no surface: nothing added, nothing received
    rng_m[1, 3:6, 6:9] = 2.5  # one block at one range
    monkeypatch.setattr(analytic, "SPREAD_MAX_SIDE", 8)  # f = 3: blocks of 3 x 3 pixels, 6 x 8 blocks
    one = analytic.scattered_light(sig, torch.tensor(rng_m), cal, light).numpy()
    monkeypatch.setattr(analytic, "SPREAD_BAND_PIXELS", 22 * 3)  # one block row per band
    banded = analytic.scattered_light(sig, torch.tensor(rng_m), cal, light).numpy()
    np.testing.assert_allclose(banded, one, rtol=1e-12, atol=1e-15)
    assert np.all(one[0, 2:4, 5:7] == 0) and one.min() >= 0 and one.max() > 0
    block = one[1, 3:6, 6:9]  # one block, all with a surface at the same range: they receive the same
    np.testing.assert_array_equal(block, np.broadcast_to(block[0, 0], block.shape))
    # a brighter surface in one view changes nothing in the other
    sig2 = sig.clone()
    sig2[0] *= 2.0
    other = analytic.scattered_light(sig2, torch.tensor(rng_m), cal, light).numpy()
    np.testing.assert_allclose(other[1], banded[1], rtol=1e-12)
    np.testing.assert_allclose(other[0], 2.0 * banded[0], rtol=1e-9)


def test_float32_torch_render_equals_the_float64_light_model():
    """The renderer (torch, float32) against the light model evaluated in float64 NumPy, on Motorcycle."""
    from aquastereo.media.light import blocker_range
    from aquastereo.sources.base import resize_sample

    s = resize_sample(load_motorcycle(), 0.25)
    cond = WaterCondition(water_type="II", depth_m=5.0)
    optics = resolve_optics(cond)
    light = in_water_light(cond, optics)
    r = render_pair_analytic(srgb_to_linear(s.left), srgb_to_linear(s.right), s.disparity, s.calibration, optics,
                             light=light, direct="beam")
    dirs = ray_directions(*s.disparity.shape, s.calibration)
    veil = light.veil(dirs, r.left_range, blocker_range(r.left_range))
    assert r.veil.dtype == np.float32
    np.testing.assert_allclose(r.veil[0], veil, rtol=2e-5, atol=1e-6 * veil.max())


def test_margin_is_the_scene_extended_past_the_frame():
    """A uniform scene with a margin is a uniform wall to the horizon: every pixel receives the whole
    spread, all angles (the light model's spread summed over its bins), and without a margin the
    border loses what would have come from outside the frame; a scene that is not uniform differs
    from the uniform one only near its non-uniform part."""
    import torch

    from aquastereo.render.analytic import scattered_light

    cal = Calibration(fx=20.0, fy=20.0, cx=10.5, cy=7.5, baseline=0.1)
    light = in_water_light(WaterCondition(water_type="1C", depth_m=3.0))
    sig = np.full((1, 16, 22, 3), 0.7)
    from aquastereo.media.light import SPREAD_RANGES_M

    j = int(np.argmin(np.abs(SPREAD_RANGES_M - 3.0)))
    rng_m = np.full((1, 16, 22), SPREAD_RANGES_M[j])   # a tabulated range: one layer, all of its spread
    whole = 0.7 * light.spread_before[j, j].sum(axis=0)
    for margin in (0.1, 0.5):
        got = scattered_light(torch.tensor(sig), torch.tensor(rng_m), cal, light, margin=margin).numpy()
        np.testing.assert_allclose(got[0], np.broadcast_to(whole, got[0].shape), rtol=1e-6)
    plain = scattered_light(torch.tensor(sig), torch.tensor(rng_m), cal, light).numpy()
    assert np.all(plain[0, 0, 0] < plain[0, 8, 11]) and np.all(plain[0, 8, 11] < whole)
    bright = sig.copy()
    bright[0, 7:9, 10:12] = 5.0                    # a bright patch in the middle
    got = scattered_light(torch.tensor(bright), torch.tensor(rng_m), cal, light, margin=0.5).numpy()
    assert np.all(got[0, 8, 11] > whole * 1.01) and np.all(got[0] >= whole * (1 - 1e-6))


def test_a_wall_past_the_frame_is_lit_to_its_edges():
    """A uniform wall at 4 m filling a 40 x 30 deg view in 3C: with the scene ending at the picture
    the edge column's direct light is about 0.56 of the centre's (a path-traced witness of that
    convention: 0.56-0.59); with the default margin only the longer slant path darkens it (>= 0.85;
    a wall 400 m wide, path traced: 0.92-0.95)."""
    import math

    from aquastereo.generate.config import SCENE_MARGIN as MARGIN

    w, h = 160, 120
    fx = (w / 2) / math.tan(math.radians(20))
    cal = Calibration(fx, fx, w / 2, h / 2, 0.1, 0.0)
    disp = np.full((h, w), fx * 0.1 / 4.0, np.float32)
    tex = np.full((h, w, 3), 0.8, np.float32)
    optics = resolve_optics(WaterCondition(water_type="3C", depth_m=5.0, turbidity=1.0, g=0.9))
    ratio = {}
    for margin in (0.0, MARGIN):
        d = render_pair_analytic(tex, tex, disp, cal, optics, depth_m=5.0, sun_zenith_deg=30.0, margin=margin).direct[0]
        ratio[margin] = d[h // 2, 0] / d[h // 2, w // 2]
        assert np.all(np.isfinite(d))
    assert np.all(ratio[0.0] < 0.65)
    assert np.all(ratio[MARGIN] >= 0.85)
