"""Water optics: conditions, band coefficients, Sea-thru coefficients, prompts, sweeps."""

import json
import math
import warnings

import numpy as np
import pytest

from aquastereo.errors import InputError
from aquastereo.media import (
    LIGHTS,
    SWEEPABLE,
    WATER_TYPES,
    WaterCondition,
    WaterOptics,
    apply_sweep,
    beta_b_at,
    beta_d_at,
    get_prompt,
    load_pool,
    parse_sweep,
    random_prompt,
    resolve_optics,
    sample_condition,
    spectral_iops,
)

BANDS = ("a", "b", "c", "albedo", "kd", "sun_at_depth", "beta_d", "beta_b", "b_inf")


def quiet(cond):
    """Resolve without letting expected provenance warnings clutter the output."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return resolve_optics(cond)


@pytest.mark.parametrize("water_type", WATER_TYPES)
def test_every_type_resolves_positive_finite(water_type):
    o = quiet(WaterCondition(water_type=water_type))
    assert isinstance(o, WaterOptics)
    for name in BANDS:
        values = getattr(o, name)
        assert len(values) == 3 and all(math.isfinite(v) and v > 0 for v in values), (name, values)
    assert o.c == tuple(a + b for a, b in zip(o.a, o.b))
    assert all(0 <= x < 1 for x in o.albedo)
    assert all(s <= 1 for s in o.sun_at_depth)
    json.dumps(o.to_dict())


def test_clear_ocean_attenuates_less_than_turbid_coast():
    clear, murky = quiet(WaterCondition(water_type="I")), quiet(WaterCondition(water_type="9C"))
    for name in ("c", "kd", "beta_d", "beta_b"):
        assert all(x < y for x, y in zip(getattr(clear, name), getattr(murky, name))), name


def test_water_absorbs_red_more_than_blue_in_type_I():
    o = quiet(WaterCondition(water_type="I"))
    assert o.a[0] > o.a[2] and o.c[0] > o.c[2] and o.kd[0] > o.kd[2] and o.beta_d[0] > o.beta_d[2]


def test_turbidity_zero_is_a_pure_absorber():
    o = quiet(WaterCondition(turbidity=0.0))
    ref = quiet(WaterCondition())
    assert o.b == (0.0, 0.0, 0.0) and o.albedo == (0.0, 0.0, 0.0) and o.b_inf == (0.0, 0.0, 0.0)
    assert o.c == o.a
    assert all(math.isfinite(v) and v > 0 for v in o.beta_b)
    # less scattering -> less diffuse attenuation -> more light at depth
    assert all(x > y for x, y in zip(o.sun_at_depth, ref.sun_at_depth))


def test_turbidity_scales_b():
    one, two = quiet(WaterCondition(turbidity=1.0)), quiet(WaterCondition(turbidity=2.0))
    spec1, spec2 = spectral_iops(WaterCondition(turbidity=1.0)), spectral_iops(WaterCondition(turbidity=2.0))
    np.testing.assert_allclose(spec2["b"], 2 * spec1["b"])
    # at the surface the light is the same, so more scattering means more veil
    top1, top2 = quiet(WaterCondition(turbidity=1.0, depth_m=0)), quiet(WaterCondition(turbidity=2.0, depth_m=0))
    assert all(y > x for x, y in zip(top1.b_inf, top2.b_inf))
    assert all(y > x for x, y in zip(one.c, two.c))


def test_sun_at_depth_one_at_surface_and_decreasing():
    surface = quiet(WaterCondition(depth_m=0.0))
    assert surface.sun_at_depth == pytest.approx((1.0, 1.0, 1.0), abs=1e-12)
    values = [quiet(WaterCondition(depth_m=d)).sun_at_depth for d in (0, 1, 3, 10, 30)]
    for shallower, deeper in zip(values, values[1:]):
        assert all(d < s for s, d in zip(shallower, deeper))
    o = quiet(WaterCondition(depth_m=10.0))
    np.testing.assert_allclose(np.exp(-np.array(o.kd) * 10.0), o.sun_at_depth, rtol=1e-12)


def test_band_coefficient_matches_direct_integration():
    import colour
    import jerlov

    cond = WaterCondition(water_type="II", depth_m=5.0)
    o = quiet(cond)
    wl = np.arange(400.0, 701.0, 5.0)
    water = jerlov.water("II", source="solonenko2015")
    a, b, kd = water.a(wl), water.b(wl), water.kd(wl)
    sens = colour.MSDS_CAMERA_SENSITIVITIES[cond.camera].copy().align(colour.SpectralShape(400, 700, 5))
    s_red = sens.values[:, list(sens.labels).index("red")]
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(colour.SpectralShape(400, 700, 5)).values
    from aquastereo.media.downwelling import ed_ratio

    light = d65 * ed_ratio(a, b, cond.g, cond.sun_zenith_deg, 5.0)   # E_d from the same a, b, g
    # The tabulated Kd (default zenith and turbidity: the table unchanged) is the recorded cross-check.
    table = np.trapezoid(s_red * d65 * np.exp(-kd * 5.0), wl) / np.trapezoid(s_red * d65, wl)
    assert o.sun_at_depth_jerlov[0] == pytest.approx(table, rel=1e-9)
    w = s_red * light
    assert o.a[0] == pytest.approx(np.trapezoid(w * a, wl) / np.trapezoid(w, wl), rel=1e-9)
    assert o.b[0] == pytest.approx(np.trapezoid(w * b, wl) / np.trapezoid(w, wl), rel=1e-9)
    assert o.sun_at_depth[0] == pytest.approx(np.trapezoid(s_red * light, wl) / np.trapezoid(s_red * d65, wl), rel=1e-9)
    t = np.trapezoid(w * np.exp(-(a + b)), wl) / np.trapezoid(w, wl)
    assert o.beta_d[0] == pytest.approx(-np.log(t), rel=1e-9)
    veil = np.trapezoid(w * b / (a + b), wl) / np.trapezoid(s_red * d65, wl)
    assert o.b_inf[0] == pytest.approx(veil, rel=1e-9)


def test_custom_constant_iops_give_the_constants():
    wl = [350.0, 550.0, 750.0]
    cond = WaterCondition(water_type="custom", custom_iops={"wavelength_nm": wl, "a": [0.2] * 3, "b": [0.5] * 3})
    o = resolve_optics(cond)
    for name, value in (("a", 0.2), ("b", 0.5), ("c", 0.7), ("beta_d", 0.7), ("beta_b", 0.7), ("albedo", 0.5 / 0.7)):
        assert getattr(o, name) == pytest.approx((value,) * 3, rel=1e-12), name
    assert o.iop_source == "user" and o.warnings == ()
    np.testing.assert_allclose(beta_d_at(cond, [0.0, 1.0, 10.0]), 0.7, rtol=1e-12)
    assert WaterCondition.from_dict(json.loads(json.dumps(cond.to_dict()))) == cond


def test_beta_coefficients_depend_on_range():
    cond = WaterCondition(water_type="II")
    near, far = beta_d_at(cond, [0.5, 20.0])
    assert np.all(far < near)   # the long-range signal is what survives: the least attenuated light
    assert beta_b_at(cond, [1.0]).shape == (1, 3)


def test_custom_iops_rejected_when_bad():
    for bad in (
        {"wavelength_nm": [400, 700], "a": [0.1], "b": [0.1, 0.1]},
        {"wavelength_nm": [450, 700], "a": [0.1, 0.1], "b": [0.1, 0.1]},
        {"wavelength_nm": [400, 700], "a": [-0.1, 0.1], "b": [0.1, 0.1]},
        {"wavelength_nm": [700, 400], "a": [0.1, 0.1], "b": [0.1, 0.1]},
    ):
        with pytest.raises(InputError):
            WaterCondition(water_type="custom", custom_iops=bad)
    with pytest.raises(InputError):
        WaterCondition(water_type="custom")


@pytest.mark.parametrize("changes", [
    {"water_type": "XII"}, {"depth_m": -1}, {"turbidity": -0.5}, {"g": 1.0}, {"g": -1.0},
    {"lights": "moon"}, {"camera": "Hasselblad"}, {"iop_source": "jerlov1976"},
    {"sun_zenith_deg": 60}, {"spot_power": -1}, {"depth_m": float("nan")},
])
def test_condition_validation(changes):
    with pytest.raises(InputError) as err:
        WaterCondition(**changes)
    assert "\n" not in str(err.value)
    with pytest.raises(InputError):
        WaterCondition().replace(**changes)


def test_condition_round_trip_and_hash():
    cond = WaterCondition(water_type="5C", depth_m=12, turbidity=1.5, lights="sun+spot", prompt_id="x", prompt_text="y")
    again = WaterCondition.from_dict(json.loads(json.dumps(cond.to_dict())))
    assert again == cond and hash(again) == hash(cond)
    with pytest.raises(InputError):
        WaterCondition.from_dict({"depth": 3})


def test_source_lacking_a_type_warns_and_falls_back():
    cond = WaterCondition(water_type="I", iop_source="williamson2022")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        o = resolve_optics(cond)
    assert o.iop_source == "solonenko2015"
    assert any("does not cover Jerlov I" in w for w in o.warnings)
    assert any("does not cover Jerlov I" in str(w.message) for w in caught)


def test_jerlov_provenance_warnings_surface():
    o = quiet(WaterCondition(water_type="5C"))
    assert any("missing" in w for w in o.warnings) and any("filled" in w for w in o.warnings)
    measured = quiet(WaterCondition(water_type="II", iop_source="williamson2022"))
    assert measured.iop_source == "williamson2022" and measured.warnings   # model extrapolation at 400 nm


def test_lights_change_the_light_at_camera():
    sun = quiet(WaterCondition(lights="sun", depth_m=20))
    both = quiet(WaterCondition(lights="sun+spot", depth_m=20))
    spot = quiet(WaterCondition(lights="spot", depth_m=20))
    assert sun.light_at_camera == pytest.approx(sun.sun_at_depth)
    assert all(b > s for s, b in zip(sun.light_at_camera, both.light_at_camera))
    assert both.light_at_camera == pytest.approx(tuple(x + y for x, y in zip(sun.light_at_camera, spot.light_at_camera)))


def test_forward_scattering_attenuation_between_a_and_c():
    o = quiet(WaterCondition(water_type="3C", g=0.9))
    assert all(a < f < c for a, f, c in zip(o.a, o.beta_d_forward, o.c))


def test_resolve_is_cached_and_fast():
    import time

    cond = WaterCondition(water_type="IB", depth_m=7.25)
    quiet(cond)
    start = time.perf_counter()
    for _ in range(100):
        resolve_optics(cond)
    assert (time.perf_counter() - start) / 100 < 1e-3


# -- prompts -----------------------------------------------------------------

def test_prompt_pool_size_and_ids():
    pool = load_pool()
    assert len(pool) >= 48
    ids = [p.id for p in pool]
    assert len(set(ids)) == len(ids)
    assert get_prompt(ids[0]) is pool[0] or get_prompt(ids[0]) == pool[0]
    with pytest.raises(InputError, match="prompts list"):
        get_prompt("no-such-prompt")


def test_every_prompt_yields_valid_conditions():
    rng = np.random.default_rng(0)
    for p in load_pool():
        for _ in range(3):
            cond = sample_condition(p, rng)
            assert cond.prompt_id == p.id and cond.prompt_text == p.text
            assert cond.water_type in p.water_types and cond.lights in p.lights
            assert p.depth_m[0] <= cond.depth_m <= p.depth_m[1] + 1e-3
            assert p.turbidity[0] <= cond.turbidity <= p.turbidity[1] + 1e-3


def test_prompt_entries_cover_the_physics():
    pool = load_pool()
    assert {t for p in pool for t in p.water_types} == set(WATER_TYPES)
    assert {l for p in pool for l in p.lights} == set(LIGHTS)
    tags = {t for p in pool for t in p.tags}
    assert {"coastal", "oceanic", "shallow", "deep", "sunlit", "dusk", "artificial", "turbid"} <= tags


def test_sampling_is_deterministic():
    def draw(seed):
        rng = np.random.default_rng(seed)
        p = random_prompt(rng)
        return sample_condition(p, rng, base=WaterCondition(camera="Sigma SDMerill (NPL)"))

    assert draw(7) == draw(7)
    assert draw(7).camera == "Sigma SDMerill (NPL)"
    assert len({draw(s).key() for s in range(20)}) > 10


# -- sweeps ------------------------------------------------------------------

def test_parse_sweep_values():
    assert parse_sweep("water=I,ii,9c") == ("water_type", ["I", "II", "9C"])
    assert parse_sweep("depth=0, 2.5,10") == ("depth_m", [0.0, 2.5, 10.0])
    assert parse_sweep("lights=sun,spot")[1] == ["sun", "spot"]
    for name in ("water", "water_type", "depth_m", "depth", "turbidity", "lights", "g", "sun_zenith_deg", "spot_power"):
        assert name in SWEEPABLE


@pytest.mark.parametrize("text, word", [
    ("colour=1,2", "colour"), ("turbidity=1,-2", "turbidity"), ("depth=-1", "depth"),
    ("depth_m=1,x", "depth_m"), ("g=0.5,1.2", "g"), ("water=I,XII", "water"), ("turbidity", "PARAM"),
])
def test_parse_sweep_errors(text, word):
    with pytest.raises(InputError, match=word):
        parse_sweep(text)


def test_apply_sweep_changes_one_parameter():
    base = WaterCondition(water_type="3C", depth_m=4.0, prompt_id="p")
    param, values = parse_sweep("turbidity=0.5,2")
    conds = [apply_sweep(base, param, v) for v in values]
    assert [c.turbidity for c in conds] == [0.5, 2.0]
    for c in conds:
        assert c.replace(turbidity=base.turbidity) == base
    assert apply_sweep(base, "water", "9C").water_type == "9C"
    assert apply_sweep(base, "depth", "12").depth_m == 12.0
