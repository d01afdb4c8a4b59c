"""Scattering physics of the Mitsuba renderer, checked against closed-form expectations."""

import dataclasses

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")

from aquastereo.geometry import fill_disparity_holes, lr_consistency, seen_by_both  # noqa: E402
from aquastereo.io import linear_to_srgb, srgb_to_linear  # noqa: E402
from aquastereo.media import WaterCondition, resolve_optics  # noqa: E402
from aquastereo.media.optics import WaterOptics  # noqa: E402
from aquastereo.render.mesh import disparity_to_mesh  # noqa: E402
from aquastereo.render.mitsuba_render import build_view_scenes, render_pair  # noqa: E402
from aquastereo.render.variant import select_variant  # noqa: E402
from aquastereo.sample import Calibration  # noqa: E402
from aquastereo.sources import open_source, resize_sample  # noqa: E402


def water(c, albedo, g=0.9) -> WaterOptics:
    b = tuple(ci * ai for ci, ai in zip(c, albedo))
    a = tuple(ci - bi for ci, bi in zip(c, b))
    return WaterOptics(a=a, b=b, c=c, albedo=albedo, g=g, kd=a, sun_at_depth=(1.0, 1.0, 1.0),
                       beta_d=c, beta_b=c, b_inf=(0.0, 0.0, 0.0), camera="test")


def _render_pass(name, tex, d, cal, optics, spp):
    mesh = disparity_to_mesh(d, cal)
    h, w = d.shape
    scenes = build_view_scenes(mesh, tex, cal, h, w, optics, "left", "sun", 30.0, 1.0, spp,
                               veil="volumetric" if name == "veil" else "table")
    return np.array(mi.render(mi.load_dict(scenes[name]), spp=spp))[..., :3]


def test_backscatter_rises_with_range_and_levels_off():
    """A black plane in sunlit scattering water: the veil grows as 1 - exp(-c r) and saturates.

    The view is narrow (rays stay near the camera's depth): the sunlight in the
    water brightens towards the surface, so rays that climb would see more.
    """
    select_variant()
    cal = Calibration(fx=128.0, fy=128.0, cx=7.5, cy=1.5, baseline=0.1)
    # g = 0.5: a milder phase function keeps the Monte Carlo noise of this check small
    optics = water(c=(1.0, 1.0, 1.0), albedo=(0.8, 0.8, 0.8), g=0.5)
    black = np.zeros((4, 16, 3), np.float32)
    veil = []
    for z in (0.25, 1.0, 3.0, 8.0, 20.0):
        d = np.full((4, 16), cal.fx * cal.baseline / z, np.float32)
        veil.append(_render_pass("veil", black, d, cal, optics, 1024)[1:3, 1:15].mean())
    veil = np.array(veil)
    assert np.all(np.diff(veil[:4]) > 0), veil  # rises with range
    # levels off: from 8 m to 20 m (8 more optical depths) it changes by < 5 % of its value
    assert abs(veil[4] - veil[3]) < 0.05 * veil[3], veil
    # and follows the single-parameter shape: by 3 optical depths it is > 85 % of the far value
    assert veil[2] > 0.85 * veil[4]


def test_forward_scattering_makes_effective_attenuation_close_to_a():
    """With HG g = 0.9, light from a wide emissive plane decays with range nearer a than c."""
    select_variant()
    cal = Calibration(fx=4.0, fy=4.0, cx=7.5, cy=7.5, baseline=0.1)  # wide view: the plane fills it
    c, alb = 0.5, 0.8
    optics = water(c=(c, c, c), albedo=(alb, alb, alb), g=0.9)
    tex = np.full((16, 16, 3), 1.0, np.float32)
    centre = []
    for z in (1.0, 3.0):
        d = np.full((16, 16), cal.fx * cal.baseline / z, np.float32)
        centre.append(_render_pass("surface", tex, d, cal, optics, 256)[6:10, 6:10].mean())
    beta_eff = -np.log(centre[1] / centre[0]) / 2.0
    a = c * (1 - alb)
    assert a < beta_eff < c
    assert abs(beta_eff - a) < abs(beta_eff - c), (beta_eff, a, c)


@pytest.mark.slow  # end to end, over 20 s on 2 cores: make test-slow (CI runs it)
def test_motorcycle_pair_at_demo_spp_is_lr_consistent_after_denoise():
    """The demo's settings (scale 0.5, 16 spp, denoise) in clear water IB at 5 m: Break px <= 2."""
    s = resize_sample(open_source("middlebury-motorcycle").get(0), 0.5)
    optics = resolve_optics(WaterCondition(water_type="IB", depth_m=5.0))
    r = render_pair(srgb_to_linear(s.left), fill_disparity_holes(s.disparity), s.calibration, optics,
                    lights="sun", spp=16, seed=1, denoise=True)
    gain = 0.9 / np.percentile(np.nan_to_num(r.left_linear).max(axis=2), 99.5)
    q = lambda x: np.round(linear_to_srgb(np.nan_to_num(x) * gain) * 255) / 255  # noqa: E731
    # left pixels that the right view sees (coverage and disparity agree there)
    valid = seen_by_both(s.disparity, r.right_valid)
    lr = lr_consistency(q(r.left_linear), q(r.right_linear), s.disparity, valid)
    assert lr.n > 0.6 * s.disparity.size
    assert lr.break_px <= 2.0, lr
    # the rendered pair keeps the source's disparity (doffs honoured by the right camera)
    finite = np.isfinite(s.disparity)
    assert np.allclose(r.disparity[finite], s.disparity[finite], atol=1e-3)


def _llvm_variant():
    from aquastereo.render.variant import LLVM_VARIANTS, find_libllvm

    llvm = next((v for v in LLVM_VARIANTS if v in mi.variants()), None)
    return llvm if (llvm and find_libllvm()[0]) else None


@pytest.mark.skipif(_llvm_variant() is None, reason="no LLVM variant (the surface estimator runs vectorised only)")
def test_surface_estimator_has_volpaths_expectation():
    """The surface pass's own estimator (no NEE, exact unscattered term) against Mitsuba's volpath, same scene."""
    from aquastereo.render.mitsuba_render import _decode_aov, _render, render_surface_pass, view_calibration

    select_variant(_llvm_variant())
    h, w = 24, 32
    cal = Calibration(fx=24.0, fy=24.0, cx=15.5, cy=11.5, baseline=0.1, doffs=1.5)
    ys, xs = np.mgrid[0:h, 0:w]
    checker = ((xs // 4 + ys // 4) % 2).astype(np.float32)
    tex = np.stack([0.2 + 0.6 * checker, 0.8 - 0.6 * checker, np.full_like(checker, 0.5)], axis=2)
    d = (cal.fx * cal.baseline / (2.0 + 2.0 * xs / w) - cal.doffs).astype(np.float32)  # a plane from 2 m to 4 m
    optics = water(c=(0.4, 0.25, 0.2), albedo=(0.5, 0.7, 0.8), g=0.9)
    inner = (slice(2, -2), slice(2, -2))
    blocks = lambda im: im[inner].reshape(5, 4, 7, 4, 3).mean((1, 3))  # noqa: E731 - 4 x 4 pixel blocks
    for view in ("left", "right"):
        scene = lambda: build_view_scenes(disparity_to_mesh(d, cal), tex, cal, h, w, optics, view, "sun",  # noqa: E731
                                          30.0, 1.0, 2048)["surface"]
        out = render_surface_pass(scene(), cal, view, h, w, optics, 2048, 7, 16, first_hits=True)
        ours = out.radiance
        theirs = np.nan_to_num(np.array(mi.render(mi.load_dict(scene()), spp=2048)))[..., :3]
        # its camera rays' first hits: the AOV pass's range, coverage and texture coordinates
        aov = _render(build_view_scenes(disparity_to_mesh(d, cal), tex, cal, h, w, optics, view, "sun", 30.0, 1.0,
                                        16, aov_spp=256)["aov"], 256, shape_index=1)
        range_m, coverage, uv = _decode_aov(aov, view_calibration(cal, view))
        np.testing.assert_allclose(out.range_m[inner], range_m[inner], rtol=4e-3)  # ~0.1 px of the slant
        np.testing.assert_allclose(out.coverage[inner], 1.0, atol=2e-3)  # a ray may slip through an edge (1 in 2048)
        np.testing.assert_allclose(out.uv[inner], uv[inner], atol=0.1 / w)  # 0.1 px; the AOV at 256 spp: ~5 sigma
        np.testing.assert_allclose(ours[inner].mean((0, 1)) / theirs[inner].mean((0, 1)), 1.0, atol=0.015)
        # block by block too: same camera, same texture alignment, same forward-scattered blur
        np.testing.assert_allclose(blocks(ours), blocks(theirs), rtol=0.06)


def _ib_volpath_veil(cal, h, w, spp, wall_z=None):
    """Mitsuba volpath in IB water 5 m down (sun, sea surface; a black wall filling the view at ``wall_z``):
    the mean of the inner pixels, and the light model's veil there."""
    from aquastereo.geometry import ray_directions
    from aquastereo.media.light import light_for
    from aquastereo.render.mitsuba_render import medium_dict, sensor_dict, surface_dict

    select_variant()
    # one wavelength per band, as the path-traced medium has (its spectral factor is apart from this check)
    optics = dataclasses.replace(resolve_optics(WaterCondition(water_type="IB", depth_m=5.0, lights="sun")),
                                 spectral=None)
    light = light_for(optics, 5.0, 30.0)
    dirs = ray_directions(h, w, cal)
    scene = {"type": "scene", "integrator": {"type": "volpath", "max_depth": -1}, "water": medium_dict(optics),
             "sensor": sensor_dict(cal, h, w, "left", spp, 7), "water_surface": surface_dict(-5.0),
             "sun": {"type": "directional", "direction": [float(v) for v in light.sun_direction],
                     "irradiance": {"type": "rgb", "value": [float(v) for v in light.beam_irradiance]}}}
    ranges = np.full((h, w), np.inf)
    if wall_z is not None:
        tx, ty = float(np.abs(dirs[..., 0] / dirs[..., 2]).max()), float(np.abs(dirs[..., 1] / dirs[..., 2]).max())
        scene["wall"] = {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}},
                         "to_world": mi.ScalarTransform4f().translate([0, 0, wall_z])
                         @ mi.ScalarTransform4f().scale([tx * wall_z, ty * wall_z, 1])}
        ranges = wall_z / dirs[..., 2]
    inner = (slice(2, -2), slice(2, -2))
    traced = np.array(mi.render(mi.load_dict(scene), spp=spp))[..., :3].astype(np.float64)[inner].mean(axis=(0, 1))
    return traced, light.veil(dirs, ranges)[inner].mean(axis=(0, 1))


def test_clear_water_veil_looking_down_matches_volpath():
    """IB water, 5 m down, open water, looking 30 degrees down: the light model's veil against volpath.

    In clear water the diffuse light still builds up at the camera's depth. An open-water field that
    fell with one exponential fitted near the camera (clipped to grow as exp(+c d) in IB green and
    blue) made the light coming up from below twice too bright: volpath / model was 0.90 / 0.54 / 0.54.
    With each zenith's tabulated depth profile it is 1.00 / 1.00 / 0.92."""
    import math

    h, w, f = 16, 24, 24 / (2 * 0.36)
    cal = Calibration(fx=f, fy=f, cx=(w - 1) / 2, cy=(h - 1) / 2 - f * math.tan(math.radians(30.0)), baseline=0.1)
    traced, model = _ib_volpath_veil(cal, h, w, 8192)
    assert np.all(np.abs(traced / model - 1.0) < 0.12), traced / model


def test_clear_water_veil_before_a_wall_matches_volpath():
    """IB water, 5 m down, a black wall 3 m away filling the view: the model's veil within 10 % of volpath.

    Measured: 0.98 / 0.97 / 0.92 (four light seeds: blue 0.90-0.94). The model's veil is a few % too
    bright in front of near walls (more so in turbid water); before the depth profile the too-bright
    upwelling light hid this in blue (1.08-1.09)."""
    h, w = 31, 46
    cal = Calibration(fx=w / (2 * 0.36), fy=w / (2 * 0.36), cx=(w - 1) / 2, cy=(h - 1) / 2, baseline=0.1)
    traced, model = _ib_volpath_veil(cal, h, w, 8192, wall_z=3.0)
    assert np.all(np.abs(traced / model - 1.0) < 0.10), traced / model


def test_a_wall_past_the_frame_is_lit_to_its_edges_in_mitsuba_too():
    """A uniform self-lit wall at 4 m filling a 40 x 30 deg view in 3C, one wavelength per band: with the
    default margin Mitsuba's mesh goes on past the frame, and its surface pass agrees with the analytic
    renderer's direct light at the centre within 6 % (measured 0.985-1.03; without the margin the
    analytic is 1.35-1.6x Mitsuba's), and its edge column is >= 0.85 of its centre (measured 0.91-0.93;
    0.53-0.56 without)."""
    import math

    from aquastereo.generate.config import SCENE_MARGIN
    from aquastereo.media.light import light_for
    from aquastereo.render.analytic import render_pair_analytic

    w, h = 64, 48
    fx = (w / 2) / math.tan(math.radians(20))
    cal = Calibration(fx, fx, w / 2 - 0.5, h / 2 - 0.5, 0.1, 0.0)
    disp = np.full((h, w), fx * 0.1 / 4.0, np.float32)
    tex = np.full((h, w, 3), 0.5, np.float32)
    optics = dataclasses.replace(resolve_optics(WaterCondition(water_type="3C", depth_m=5.0, turbidity=1.0, g=0.9)),
                                 spectral=None)
    light = light_for(optics, 5.0, 30.0)
    a = render_pair_analytic(tex, tex, disp, cal, optics, depth_m=5.0, light=light, margin=SCENE_MARGIN,
                             shading="flat").direct[0]
    m = render_pair(tex, disp, cal, optics, spp=128, denoise=False, depth_m=5.0, light=light, keep_passes=True,
                    margin=SCENE_MARGIN, shading="flat", seed=3).settings["passes"]["left"]["surface"]
    centre = (slice(h // 2 - 4, h // 2 + 4), slice(w // 2 - 4, w // 2 + 4))
    ratio = m[centre].reshape(-1, 3).mean(0) / a[centre].reshape(-1, 3).mean(0)
    np.testing.assert_allclose(ratio, 1.0, atol=0.06)
    edge = np.concatenate([m[h // 3: 2 * h // 3, 0], m[h // 3: 2 * h // 3, -1]]).mean(0)
    assert np.all(edge / m[centre].reshape(-1, 3).mean(0) >= 0.85)
