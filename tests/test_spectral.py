"""Light along the ray, spectral: the forward tally by scattering order and the band factors."""

import math

import numpy as np
import pytest

from aquastereo.media import WaterCondition, resolve_optics
from aquastereo.media.forward import scattered_transmission
from aquastereo.media.resolve import spectral_iops


def _quiet(cond):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # provenance notes of the IOP source, tested in test_media
        return resolve_optics(cond)


@pytest.mark.parametrize("c,albedo", [(0.5, 0.8), (1.2, 0.9), (0.2, 0.3)])
def test_the_order_tally_agrees_with_the_light_models_spread_walk(c, albedo):
    """A second estimator with its own random numbers and bookkeeping: the light model's forward-spread
    walk (per albedo, survival weights, roulette, angle bins) summed over its bins; within 6 %
    (measured 0.3-4 %) wherever the scattered share is above 1 %."""
    from aquastereo.media.light.spread import SPREAD_RANGES_M, spread_for

    sp = spread_for(c, albedo, 0.9, 1 << 14)
    j = np.arange(len(SPREAD_RANGES_M))
    walk = sp[j, j].sum(axis=-1)
    ours = scattered_transmission([c * (1 - albedo)], [c * albedo], 0.9, SPREAD_RANGES_M)[:, 0]
    seen = walk > 0.01
    assert seen.sum() > 10
    np.testing.assert_allclose(ours[seen], walk[seen], rtol=0.06)


def test_the_order_tally_has_its_closed_forms():
    """No scattering gives nothing; for a thin layer the first order dominates and tends to ω c r (a photon
    collides in the layer and, at g = 0.9, crosses its far side); the share falls with range at large
    optical depth and never rises there."""
    r = np.array([0.0, 1e-3, 0.5, 5.0, 20.0, 80.0])
    assert np.all(scattered_transmission([0.3], [0.0], 0.9, r) == 0)
    s = scattered_transmission([0.1], [0.4], 0.9, r)[:, 0]
    assert s[0] == 0
    assert s[1] == pytest.approx(0.8 * 0.5 * 1e-3, rel=0.25)
    assert s[3] > s[4] > s[5] > 0


def test_the_band_factors_are_the_spectral_integral_of_the_direct_light():
    """The direct factor times exp(-c̄ r) is the band's own spectral transmission ∫ w e^{-c r} / ∫ w,
    computed here from the condition's spectra; the factors are 1 at r = 0 and a mixture transmits more
    than its mean (Jensen: the direct factor >= 1)."""
    cond = WaterCondition(water_type="3C", depth_m=5.0)
    o = _quiet(cond)
    s = spectral_iops(cond)
    wl, w = s["wavelength_nm"], s["sensitivity"] * s["light"][:, None]
    for r in (1.0, 4.0, 8.0):
        want = np.trapezoid(w * np.exp(-s["c"] * r)[:, None], wl, axis=0) / np.trapezoid(w, wl, axis=0)
        got = o.spectral_factor("direct", r) * np.exp(-np.asarray(o.c) * r)
        np.testing.assert_allclose(got, want, rtol=0.01)
    for kind in ("direct", "scattered", "veil"):
        np.testing.assert_allclose(o.spectral_factor(kind, 0.0), 1.0, atol=0.006)
    assert np.all(o.spectral_factor("direct", np.array([1.0, 4.0, 8.0])) >= 1.0)
    record = o.to_dict()["spectral"]
    assert record["ranges_m"] == [1.0, 4.0, 8.0, 16.0] and len(record["veil_open_water"]) == 3


def test_a_turbid_wall_against_a_spectral_path_tracer():
    """3C, a black self-lit wall 4 m away and 400 m wide: Mitsuba in a spectral variant (c(λ), ω(λ) as
    regular spectra, a specfilm with the camera's sensitivities; plain dicts) against the analytic
    direct light. The gain of going spectral matches the path tracer's (spectral ÷ RGB witness) within
    4 %, and the whole within 6 % (measured 3-4 %: most of it is the scene's finite margin)."""
    mi = pytest.importorskip("mitsuba")
    import dataclasses

    from aquastereo.render.analytic import render_pair_analytic
    from aquastereo.sample import Calibration

    variant = "llvm_ad_spectral" if "llvm_ad_spectral" in mi.variants() else "scalar_spectral"
    try:
        mi.set_variant(variant)
    except Exception:  # noqa: BLE001 - no LLVM here
        variant = "scalar_spectral"
    cond = WaterCondition(water_type="3C", depth_m=5.0, turbidity=1.0, g=0.9)
    o = _quiet(cond)
    s = spectral_iops(cond)
    h, w, fov, z = 12, 16, 40.0, 4.0

    def regular(v):
        return {"type": "regular", "wavelength_min": 400.0, "wavelength_max": 700.0,
                "values": ", ".join(f"{float(x):.8g}" for x in v)}

    def witness(kind, medium, radiance, film):
        mi.set_variant(kind)
        scene = {"type": "scene", "integrator": {"type": "volpath", "max_depth": -1, "rr_depth": 64},
                 "water": {"type": "homogeneous", "phase": {"type": "hg", "g": 0.9}, **medium},
                 "camera": {"type": "perspective", "fov": fov, "fov_axis": "x",
                            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1],
                                                                       up=[0, 1, 0]),
                            "medium": {"type": "ref", "id": "water"}, "film": film,
                            "sampler": {"type": "independent", "sample_count": 512, "seed": 5}},
                 "wall": {"type": "rectangle",
                          "to_world": mi.ScalarTransform4f().translate([0, 0, z])
                          @ mi.ScalarTransform4f().rotate([1, 0, 0], 180) @ mi.ScalarTransform4f().scale([200, 200, 1]),
                          "bsdf": {"type": "diffuse", "reflectance": {"type": "spectrum", "value": 0.0}},
                          "emitter": {"type": "area", "radiance": radiance}, "exterior": {"type": "ref", "id": "water"}}}
        img = np.array(mi.render(mi.load_dict(scene)))[..., :3].astype(np.float64)
        return img[h // 2 - 3: h // 2 + 3, w // 2 - 3: w // 2 + 3].reshape(-1, 3).mean(axis=0)

    c = np.asarray(s["c"])
    sens = np.asarray(s["sensitivity"])
    spec = witness(variant, {"sigma_t": regular(c / c.max()), "scale": float(c.max()), "albedo": regular(s["b"] / c)},
                   regular(s["light"]), {"type": "specfilm", "width": w, "height": h, "rfilter": {"type": "box"},
                                         **{k: regular(sens[:, i]) for i, k in enumerate("rgb")}})
    spec /= np.trapezoid(sens * np.asarray(s["light"])[:, None], s["wavelength_nm"], axis=0)
    rgb_variant = variant.replace("spectral", "rgb")
    rgb = witness(rgb_variant, {"sigma_t": {"type": "rgb", "value": [v / max(o.c) for v in o.c]}, "scale": max(o.c),
                                "albedo": {"type": "rgb", "value": list(o.albedo)}},
                  {"type": "rgb", "value": [1, 1, 1]},
                  {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}, "pixel_format": "rgb"})
    fx = (w / 2) / math.tan(math.radians(fov / 2))
    cal = Calibration(fx, fx, w / 2 - 0.5, h / 2 - 0.5, 0.1, 0.0)
    disp = np.full((h, w), fx * 0.1 / z, np.float32)
    tex = np.full((h, w, 3), 0.5, np.float32)

    def analytic(optics):
        r = render_pair_analytic(tex, tex, disp, cal, optics, depth_m=5.0, margin=0.25, shading="flat")
        d = r.direct[0] / (0.5 * np.asarray(optics.sun_at_depth))
        return d[h // 2 - 3: h // 2 + 3, w // 2 - 3: w // 2 + 3].reshape(-1, 3).mean(axis=0)

    ours, band = analytic(o), analytic(dataclasses.replace(o, spectral=None))
    np.testing.assert_allclose((ours / band) / (spec / rgb), 1.0, atol=0.04)
    np.testing.assert_allclose(ours / spec, 1.0, atol=0.06)
