"""The shared light model (media.light): closed forms, the field, and the volumetric witness."""

import dataclasses
import math

import numpy as np
import pytest

from aquastereo.errors import InputError
from aquastereo.geometry import ray_directions
from aquastereo.media import WaterCondition, resolve_optics
from aquastereo.media.light import (
    _path_integral, hg_phase, in_water_light, light_for, open_water_field, sample_hg_cos, sun_direction,
)
from aquastereo.media.optics import WaterOptics
from aquastereo.sample import Calibration

mi = pytest.importorskip("mitsuba")


def water(c, albedo, g=0.9, sun=(0.5, 0.5, 0.5)) -> WaterOptics:
    b = tuple(ci * ai for ci, ai in zip(c, albedo))
    a = tuple(ci - bi for ci, bi in zip(c, b))
    return WaterOptics(a=a, b=b, c=c, albedo=albedo, g=g, kd=a, sun_at_depth=sun,
                       beta_d=c, beta_b=c, b_inf=(0.0, 0.0, 0.0), camera="test")


@pytest.mark.parametrize("g", [-0.3, 0.0, 0.5, 0.9])
def test_hg_sampling_matches_the_phase_function(g):
    """A chi-squared test of the sampled cosines against the density ``2 pi p(cos)`` (as Mitsuba tests its
    samplers): 40 bins, equal in probability, each's share integrated from the phase function itself."""
    from scipy.integrate import quad
    from scipy.optimize import brentq
    from scipy.stats import chisquare

    rng = np.random.default_rng(0)
    n, k = 200_000, 40
    cos = sample_hg_cos(g, rng.random(n))
    # 2 pi int p d(cos) over [-1, 1] is 1
    x = np.linspace(-1, 1, 200_001)
    assert abs(2 * math.pi * np.trapezoid(hg_phase(x, g), x) - 1.0) < 1e-4
    cdf = lambda t: quad(lambda m: 2 * math.pi * float(hg_phase(np.array([m]), g)[0]), -1.0, t,  # noqa: E731
                         limit=200, points=[0.99] if g > 0.5 else None)[0]
    edges = [-1.0] + [brentq(lambda t: cdf(t) - q / k, -1.0, 1.0, xtol=1e-12) for q in range(1, k)] + [1.0]
    counts = np.histogram(cos, bins=edges)[0]
    p_value = chisquare(counts, np.full(k, n / k)).pvalue
    assert p_value > 1e-3, (g, p_value)
    assert abs(cos.mean() - g) < 0.005  # the mean cosine of HG is g
    # a sampler that returned g itself, or ignored g, fails the same test
    for wrong in (np.full(n, g), sample_hg_cos(0.0 if g else 0.5, rng.random(n))):
        assert chisquare(np.histogram(wrong, bins=edges)[0], np.full(k, n / k)).pvalue < 1e-6


def test_without_scattering_the_light_is_the_beam_and_there_is_no_veil():
    opt = water(c=(0.3, 0.2, 0.1), albedo=(0.0, 0.0, 0.0))
    light = light_for(opt, 4.0, 30.0)
    mu = math.cos(math.radians(30.0))
    np.testing.assert_allclose(light.ed_ratio, np.exp(-np.array(opt.c) * 4.0 / mu), rtol=1e-12)
    dirs = ray_directions(6, 8, Calibration(10.0, 10.0, 3.5, 2.5, 0.1))
    assert np.all(light.veil(dirs, np.full((6, 8), 3.0)) == 0)
    np.testing.assert_allclose(light.direct_transmission(np.array([2.0])), np.exp(-np.array([opt.c]) * 2.0))


def test_path_integral_and_single_scattering_closed_form():
    k = np.array([0.3, 1e-12, 2.0])
    r = np.array([2.0, 2.0, np.inf])
    np.testing.assert_allclose(_path_integral(k, r), [(1 - math.exp(-0.6)) / 0.3, 2.0, 0.5], rtol=1e-9)
    # The single-scattered sun along a tilted ray against brute-force quadrature.
    opt = water(c=(0.4, 0.4, 0.4), albedo=(0.6, 0.6, 0.6))
    light = light_for(opt, 5.0, 20.0)
    v = np.array([0.1, -0.2, 1.0])
    v /= np.linalg.norm(v)
    t = np.linspace(0.0, 6.0, 200_001)
    depth = 5.0 + v[1] * t
    mu = float(sun_direction(20.0)[1])
    integrand = np.exp(-0.4 * t) * 0.24 * hg_phase(v @ -sun_direction(20.0), 0.9) \
        * light.beam_irradiance[0] * np.exp(-0.4 * depth / mu)
    want = np.trapezoid(integrand, t)
    assert light.single_scattering(v, np.array(6.0))[0] == pytest.approx(want, rel=1e-6)


def test_the_veil_rises_with_range_and_levels_off():
    light = in_water_light(WaterCondition(water_type="3C", depth_m=5.0))
    v = np.array([0.0, 0.0, 1.0])
    veil = np.array([light.veil(v, np.array(r))[1] for r in (0.5, 2.0, 8.0, 32.0)])
    far = light.b_inf(v)[1]
    assert np.all(np.diff(veil) > 0), veil
    assert veil[-1] == pytest.approx(far, rel=0.05)  # 32 m is ~40 attenuation lengths
    assert veil[0] < 0.5 * far


def test_a_wall_hides_part_of_the_veil():
    """In front of a wall filling the view, the water's forward-scattered light from beyond is gone."""
    light = in_water_light(WaterCondition(water_type="II", depth_m=5.0))
    cal = Calibration(fx=30.0, fy=30.0, cx=15.5, cy=11.5, baseline=0.1)
    dirs = ray_directions(24, 32, cal)
    c = light.c[1]
    closed = light.veil_parts(dirs, np.full((24, 32), 3.0))[1][11:13, 15:17, 1].mean()
    # The open water's multiple-scattering source, integrated over the same 3 m.
    source = light.fields[1].ms(-dirs[11:13, 15:17].reshape(-1, 3), np.full(4, 5.0)).mean() * light.surface_irradiance[1]
    open_3m = source * (1 - math.exp(-c * 3.0)) / c
    assert 0.2 * open_3m < closed < 0.95 * open_3m


def test_field_matches_tyler_1958_horizontal_radiance_within_1_5x():
    """Lake Pend Oreille (Tyler 1958): pi L_h / E_d ~ 0.033 looking away from the sun at 4.24 m, c ~ 0.40 /m.

    Water of that c and of the lake's diffuse attenuation (K ~ 0.128 /m from Tyler's own E_d at
    4.24 and 10.4 m, so a ~ 0.1 /m), sun 24.4 deg from the vertical in the water.
    """
    from aquastereo.media.light import tyler1958_field

    field_ = tyler1958_field(4.24)
    tyler, c = field_["pi_lh_over_ed"], field_["c"]
    assert 0.025 < tyler < 0.04 and 0.1 < field_["kd"] < 0.15
    opt = water(c=(c, c, c), albedo=(0.75, 0.75, 0.75), g=0.9, sun=(1.0, 1.0, 1.0))
    light = light_for(opt, 4.24, math.degrees(math.asin(math.sin(math.radians(90 - field_['sun_altitude_deg'])) / 1.333)))
    ours = math.pi * light.b_inf(np.array([0.0, 0.0, 1.0]))[1] / light.ed_at_camera[1]
    assert tyler / 1.5 < ours < tyler * 1.5, (ours, tyler)


def test_bad_light_geometry_is_refused():
    opt = water(c=(0.3, 0.2, 0.1), albedo=(0.5, 0.5, 0.5))
    with pytest.raises(InputError):
        light_for(opt, 5.0, 90.0)
    with pytest.raises(InputError):
        light_for(opt, -1.0, 30.0)
    with pytest.raises(InputError):
        light_for(water(c=(0.3, 0.2, 0.1), albedo=(0.5, 0.5, 0.5), g=1.0), 5.0, 30.0)


def test_open_water_field_is_seeded():
    rng = lambda: np.random.default_rng(7)  # noqa: E731
    a = open_water_field(0.5, 0.8, 0.9, sun_direction(30.0), 3.0, 2000, rng())
    b = open_water_field(0.5, 0.8, 0.9, sun_direction(30.0), 3.0, 2000, rng())
    assert a[0] == b[0] and np.array_equal(a[2].source, b[2].source)


def test_a_light_model_built_in_another_thread_is_the_same():
    """The seed does not depend on the thread's NumPy print options (colour-science sets legacy printing
    in the importing thread only): a model built in a second thread, as the prefetch does, is the same."""
    import threading

    import colour  # noqa: F401 - sets NumPy's legacy printing in this thread, as aquastereo's own imports do

    from aquastereo.media import light as lm

    key = ((np.float64(0.6118933441), np.float64(1.0)), (np.float64(0.0),), np.float64(0.9), 4.3, 30.0, 2048, 64)
    with np.printoptions(legacy="1.13"):
        assert lm._key_text(key) == repr(key)  # the text every light model so far was seeded by
    assert lm._key_text(key) == "((0.61189334409999996, 1.0), (0.0,), 0.90000000000000002, 4.3, 30.0, 2048, 64)"
    opt = water(c=(0.61, 0.57, 0.64), albedo=(0.74, 0.91, 0.96))
    built = {}

    def build(name):
        built[name] = lm._light.__wrapped__(opt, 4.3, 30.0, 2048, 64)

    build("here")
    other = threading.Thread(target=build, args=("there",))
    other.start()
    other.join()
    a, b = built["here"], built["there"]
    assert a.seed == b.seed and np.array_equal(a.ed_ratio, b.ed_ratio)
    assert np.array_equal(a.spread_before, b.spread_before)
    assert all(np.array_equal(f.source, g.source) for f, g in zip(a.fields, b.fields))


def test_a_prefetched_light_model_is_built_once(monkeypatch):
    """light_for while a prefetch of the same condition is under way waits for it and takes its model."""
    import threading
    import time

    from aquastereo.media import light as lm

    calls, made, started = [], [], threading.Event()

    def slow_light(*key):
        calls.append(key)
        started.set()
        time.sleep(0.3)
        made.append(object())
        return made[-1]

    monkeypatch.setattr(lm.model, "_light", slow_light)
    opt = water(c=(0.3, 0.2, 0.1), albedo=(0.5, 0.5, 0.5))
    thread = lm.prefetch_light(opt, 5.0, 30.0)
    assert started.wait(5.0)
    model = lm.light_for(opt, 5.0, 30.0)  # under way: waits
    thread.join()
    assert len(calls) == 1 and not lm._building
    with pytest.raises(InputError):  # a bad condition is refused by the caller's own light_for, not hidden
        lm.light_for(opt, -1.0, 30.0)
    lm.prefetch_light(opt, -1.0, 30.0).join()  # the prefetch itself leaves it to the caller
    assert model is made[0] and len(made) == 1 and not lm._building


# -- the volumetric witness (Mitsuba) --------------------------------------------------------

def _volumetric(tex, d, cal, opt, light, spp, max_depth=-1):
    from aquastereo.render.mitsuba_render import render_pair
    from aquastereo.render.variant import select_variant

    select_variant()
    return render_pair(tex, d, cal, opt, spp=spp, denoise=False, veil="volumetric", depth_m=light.depth_m,
                       max_depth=max_depth, aov_spp=8, keep_passes=True, light=light, seed=3)


def test_single_scattering_equals_mitsuba_with_one_bounce():
    """Mitsuba's veil with max_depth 2 (one scattering) against the exact single-scatter integral: <= 2 %."""
    h, w = 12, 16
    cal = Calibration(fx=20.0, fy=20.0, cx=7.5, cy=5.5, baseline=0.1)
    d = np.full((h, w), cal.fx * cal.baseline / 3.0, np.float32)
    opt = water(c=(0.5, 0.4, 0.3), albedo=(0.8, 0.8, 0.8), g=0.9)
    light = light_for(opt, 5.0, 30.0)
    m = _volumetric(np.zeros((h, w, 3), np.float32), d, cal, opt, light, 1024, max_depth=2)
    ss = light.single_scattering(ray_directions(h, w, cal), m.left_range)
    inner = (slice(2, -2), slice(2, -2))
    ratio = m.settings["passes"]["left"]["veil"][inner].mean((0, 1)) / ss[inner].mean((0, 1))
    np.testing.assert_allclose(ratio, 1.0, atol=0.02)


def _striped_view_in_ii(depth: np.ndarray):
    """A 30-degree view (as the Motorcycle's) of grey stripes at ``depth`` (H x W, m) in Jerlov II, 5 m down:
    ``(calibration, disparity, texture, optics, light)``. One wavelength per band (``spectral=None``):
    the raw path-traced passes it is compared with have a medium of one coefficient per band."""
    h, w = depth.shape
    cal = Calibration(fx=60.0, fy=60.0, cx=(w - 1) / 2, cy=(h - 1) / 2, baseline=0.1)
    tex = np.full((h, w, 3), 0.4, np.float32)
    tex[::4] = 0.2
    cond = WaterCondition(water_type="II", depth_m=5.0)
    opt = dataclasses.replace(resolve_optics(cond), spectral=None)
    return cal, (cal.fx * cal.baseline / depth).astype(np.float32), tex, opt, in_water_light(cond, opt)


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_light_model_agrees_with_volumetric_mitsuba_on_a_plane():
    """Jerlov II at 5 m, a textured wall 3 m away: analytic vs raw path-traced Mitsuba.

    Direct part within 5 %, total within 5 %, veil within 12 % (channel means; the Mitsuba side
    is not bit-reproducible with LLVM). In front of a wall the model's shading of the forward-
    scattered light is an approximation (media.light): its veil is brighter here, most in blue
    (Mitsuba / model 0.96 / 0.89 / 0.91 at Mitsuba seed 3). Both sides are converged further than
    their defaults, so that the test sees the model and not the noise: at 512 spp Mitsuba's own red
    veil varies by +-8 % between seeds, and the default light model's veil by 1-3 % between random
    streams (benchmarks/sweep_smoothness.py); hence 2048 spp and four times the photons.
    """
    from aquastereo.media.light import PHOTONS
    from aquastereo.render.analytic import render_pair_analytic

    cal, d, tex, opt, _ = _striped_view_in_ii(np.full((24, 32), 3.0))
    light = light_for(opt, 5.0, 30.0, photons=4 * PHOTONS)
    m = _volumetric(tex, d, cal, opt, light, 2048)
    a = render_pair_analytic(tex, tex, d, cal, opt, depth_m=5.0, light=light)
    inner = (slice(3, -3), slice(3, -3))
    passes = m.settings["passes"]["left"]
    md, mv = passes["surface"][inner].mean((0, 1)), passes["veil"][inner].mean((0, 1))
    ad, av = a.direct[0][inner].mean((0, 1)), a.veil[0][inner].mean((0, 1))
    np.testing.assert_allclose(md / ad, 1.0, atol=0.05)
    np.testing.assert_allclose(mv / av, 1.0, atol=0.12)
    np.testing.assert_allclose((md + mv) / (ad + av), 1.0, atol=0.05)


def test_denoisers_keep_the_mean_and_lower_the_error():
    from aquastereo.render.denoise import denoise_pass, oidn_available
    from aquastereo.render.mitsuba_render import render_pair
    from aquastereo.render.variant import select_variant
    from aquastereo.sources import open_source
    from aquastereo.io import srgb_to_linear
    from aquastereo.geometry import fill_disparity_holes

    select_variant()
    s = open_source("procedural:48x64", 0).get(0)
    tex, d = srgb_to_linear(s.left), fill_disparity_holes(s.disparity)
    opt = resolve_optics(WaterCondition(water_type="II", depth_m=5.0))
    ref = render_pair(tex, d, s.calibration, opt, spp=512, denoise=False, keep_passes=True, seed=11)
    raw = render_pair(tex, d, s.calibration, opt, spp=16, denoise=False, keep_passes=True, seed=12)
    truth, noisy = ref.settings["passes"]["left"]["surface"], raw.settings["passes"]["left"]["surface"]
    rmse = lambda x: float(np.sqrt(np.mean((x - truth) ** 2)))  # noqa: E731
    for method in ["bilateral"] + (["oidn"] if oidn_available() else []):
        out, used = denoise_pass(noisy, raw.left_range, tex, method)
        assert used == method
        np.testing.assert_allclose(out.mean((0, 1)) / noisy.mean((0, 1)), 1.0, atol=0.01, err_msg=method)
        assert rmse(out) < 0.7 * rmse(noisy), method


def test_forward_spread_split_by_first_collision_matches_single_scattering():
    """The spread split by where each photon was first scattered is the same walk (its sum is the plain
    spread, bit for bit up to summation order), light scored at a plane was first scattered in front of
    it, and in nearly absorbing water (albedo 0.002: single scattering) each slab's share matches the
    single-scattering integral  int_slab c e^{-c z} albedo int_0^1 2 pi p(mu) e^{-c (R - z) / mu} dmu dz."""
    from aquastereo.media.light import forward_spread

    c, albedo, g = 1.0, 0.002, 0.9
    ranges = np.array([0.0, 0.5, 1.0, 2.0])
    _, plain = forward_spread(c, albedo, g, 1 << 17, np.random.default_rng(5), ranges=ranges)
    _, split = forward_spread(c, albedo, g, 1 << 17, np.random.default_rng(5), ranges=ranges, by_first=True)
    np.testing.assert_allclose(split.sum(axis=1), plain, rtol=1e-12, atol=1e-18)
    level, first = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    assert np.all(split[level <= first] == 0) and np.all(split[level > first].sum(-1) > 0)
    mu = np.linspace(1e-4, 1.0, 20000)
    for j in (1, 2, 3):
        r = ranges[j]
        for i in range(j):
            z = np.linspace(ranges[i], ranges[i + 1], 801)
            inner = np.trapezoid(2 * math.pi * hg_phase(mu, g) * np.exp(-c * (r - z[:, None]) / mu), mu, axis=1)
            want = np.trapezoid(c * np.exp(-c * z) * albedo * inner, z)
            np.testing.assert_allclose(split[j, i].sum(), want, rtol=0.03)


def test_light_keeps_what_a_nearer_surface_lets_through():
    """``spread_before[j, k]``: all of layer j's spread where k >= j, less the nearer k is, none at range 0."""
    light = in_water_light(WaterCondition(water_type="II", depth_m=5.0))
    before, spread = light.spread_before.sum(axis=2), light.spread.sum(axis=1)  # over angle bins: (R, R, 3), (R, 3)
    n = len(spread)
    for j in range(n):
        np.testing.assert_allclose(before[j, j:], np.broadcast_to(spread[j], (n - j, 3)), rtol=1e-12)
        assert np.all(np.diff(before[j, : j + 1], axis=0) >= -1e-12)
        assert np.all(before[j, 0] == 0)
    j = 22  # a layer at 4.35 m: a surface at 1.9 m (4 layers nearer) stops a third of it
    assert np.all(before[j, j - 4] < 0.8 * spread[j])


def test_a_near_box_takes_only_the_far_light_scattered_in_front_of_it():
    """Jerlov II, a box 1.5 m away before a wall at 4 m: the analytic direct part against raw path-traced
    Mitsuba (512 spp). The wall's forward-scattered light reaches the box's pixels only if it was
    scattered in front of the box (``spread_before``). Spreading it freely, as over one surface, put
    Mitsuba / analytic at 0.83-0.89 on the box; with the restriction it is 0.89-0.95 (photons scattered
    in front of the box at a small angle still meet it: the model stays a little bright there), held to
    within 11 %, and the wall within 4 %."""
    from aquastereo.render import analytic
    from aquastereo.render.analytic import render_pair_analytic

    h, w = 24, 32
    box = np.zeros((h, w), bool)
    box[6:18, 8:24] = True
    cal, d, tex, opt, light = _striped_view_in_ii(np.where(box, 1.5, 4.0))
    m = _volumetric(tex, d, cal, opt, light, 512)
    a = render_pair_analytic(tex, tex, d, cal, opt, depth_m=5.0, light=light)
    free = dataclasses.replace(light, spread_before=np.broadcast_to(light.spread[:, None], light.spread_before.shape))
    analytic._spread_spectra.cache_clear()
    a_free = render_pair_analytic(tex, tex, d, cal, opt, depth_m=5.0, light=free)
    analytic._spread_spectra.cache_clear()
    md = m.settings["passes"]["left"]["surface"]
    same = (m.left_coverage > 0.99) & (np.abs(m.left_range - a.left_range) < 0.01 * a.left_range)
    on_box = box & same
    inside = np.zeros((h, w), bool)
    inside[3:-3, 3:-3] = True  # 3 px from the picture's edge (light from beyond it is none)
    on_wall = inside & ~box & same
    ratio = lambda img, msk: md[msk].mean(0) / img[0][msk].mean(0)  # noqa: E731
    box_now, box_free = ratio(a.direct, on_box), ratio(a_free.direct, on_box)
    np.testing.assert_allclose(box_now, 1.0, atol=0.11)
    np.testing.assert_allclose(ratio(a.direct, on_wall), 1.0, atol=0.04)
    assert np.all(box_free < box_now - 0.03), (box_free, box_now)


def test_neighbouring_conditions_draw_the_same_random_numbers():
    """Common random numbers: a 2 % turbidity step raises the veil and the diffuse light in every channel,
    even with few photons (with a fresh draw per condition the noise at this count is larger than the step)."""
    from aquastereo.render.analytic import render_pair_analytic

    h, w = 8, 12
    cal = Calibration(fx=12.0, fy=12.0, cx=5.5, cy=3.5, baseline=0.1)
    tex = np.full((h, w, 3), 0.3, np.float32)
    d = np.full((h, w), cal.fx * cal.baseline / 3.0, np.float32)
    veils, diffuse = [], []
    for turbidity in (1.0, 1.02, 1.04):
        opt = resolve_optics(WaterCondition(water_type="II", depth_m=5.0, turbidity=turbidity))
        light = light_for(opt, 5.0, 30.0, photons=1 << 12, paths=1 << 7)
        a = render_pair_analytic(tex, tex, d, cal, opt, depth_m=5.0, light=light)
        veils.append(a.veil[0].mean((0, 1)))
        diffuse.append(light.diffuse_share)
    assert (np.diff(veils, axis=0) > 0).all(), veils
    assert (np.diff(diffuse, axis=0) > 0).all(), diffuse
