"""E_d at depth from the same a, b and g (media.downwelling): closed forms, a second estimator, smoothness."""

import math
import warnings

import numpy as np
import pytest

from aquastereo.media import WaterCondition, resolve_optics
from aquastereo.media.downwelling import ed_ratio


def quiet(cond):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return resolve_optics(cond)


@pytest.mark.parametrize("zenith", [0.0, 30.0, 45.0])
def test_pure_absorber_is_the_beam_exactly(zenith):
    a = np.array([0.05, 0.3, 1.2])
    for depth in (0.0, 1.0, 7.5):
        np.testing.assert_allclose(ed_ratio(a, np.zeros(3), 0.9, zenith, depth),
                                   np.exp(-a * depth / math.cos(math.radians(zenith))), rtol=1e-12)


def test_water_without_scattering_gives_the_spectral_pure_absorber():
    """Jerlov II at turbidity 0 (b = 0): the band's E_d is the closed form of its a(λ), from jerlov and
    colour-science directly: ``∫ S D65 exp(-a z / mu_w) / ∫ S D65`` (the Kd table gave 3 % less in red)."""
    import colour
    import jerlov

    cond = WaterCondition(water_type="II", depth_m=5.0, turbidity=0.0)
    o = quiet(cond)
    shape = colour.SpectralShape(400, 700, 1)
    wl = np.arange(400.0, 701.0, 1.0)
    a = np.asarray(jerlov.water("II", source="solonenko2015").a(wl))
    sens = colour.MSDS_CAMERA_SENSITIVITIES[cond.camera].copy().align(shape)
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values
    beam = np.exp(-a * 5.0 / math.cos(math.radians(cond.sun_zenith_deg)))
    for band, label in enumerate(("red", "green", "blue")):
        s = sens.values[:, list(sens.labels).index(label)]
        want = np.trapezoid(s * d65 * beam, wl) / np.trapezoid(s * d65, wl)
        assert o.sun_at_depth[band] == pytest.approx(want, rel=2e-3), label


def test_forward_only_scattering_leaves_the_beam():
    """g -> 1: scattering does not turn the light, so E_d is the pure absorber's (within the walk's noise)."""
    a, b = np.array([0.1, 0.4]), np.array([0.5, 1.5])
    np.testing.assert_allclose(ed_ratio(a, b, 0.9999, 30.0, 5.0), np.exp(-a * 5.0 / math.cos(math.radians(30))),
                               rtol=0.01)


@pytest.mark.parametrize("c,albedo,depth", [(0.5, 0.6, 5.0), (1.0, 0.8, 5.0), (0.3, 0.3, 10.0), (2.0, 0.9, 1.0)])
def test_agrees_with_the_three_dimensional_walk_of_the_open_water_field(c, albedo, depth):
    """A second estimator with its own random numbers: the light model's 3-D photon walk (physical units,
    survival weights, roulette) counts the crossings of the camera depth; within 1.5 %."""
    from aquastereo.media.light.open_water import open_water_field
    from aquastereo.media.light.phase import sun_direction

    ed, _, _ = open_water_field(c, albedo, 0.9, sun_direction(30.0), depth, 20000, np.random.default_rng(7))
    got = ed_ratio(np.array([c * (1 - albedo)]), np.array([c * albedo]), 0.9, 30.0, depth)[0]
    assert got == pytest.approx(ed, rel=0.015)


def test_scattering_lowers_the_light_below_the_beam_and_smoothly_in_turbidity():
    """An 11-step turbidity sweep (II, 5 m): E_d falls strictly in every band, by steps of one sign and
    near-constant size (common random numbers: no Monte Carlo jumps)."""
    values = np.array([quiet(WaterCondition(water_type="II", depth_m=5.0, turbidity=t)).sun_at_depth
                       for t in np.linspace(1.0, 1.2, 11)])
    steps = np.diff(np.log(values), axis=0)
    assert np.all(steps < 0)
    assert np.all(steps.max(axis=0) / steps.min(axis=0) > 0.8)   # each step within 20 % of the others


def test_jerlov_kd_is_kept_as_a_cross_check():
    o = quiet(WaterCondition(water_type="3C", depth_m=5.0))
    assert o.sun_at_depth_jerlov is not None and o.kd_jerlov is not None
    ratio = np.array(o.sun_at_depth) / np.array(o.sun_at_depth_jerlov)
    assert np.all((ratio > 0.7) & (ratio < 1.4))            # the two models of the same water, not equal
    np.testing.assert_allclose(np.exp(-np.array(o.kd) * 5.0), o.sun_at_depth, rtol=1e-12)
    surface = quiet(WaterCondition(water_type="3C", depth_m=0.0))
    assert surface.sun_at_depth == pytest.approx((1.0, 1.0, 1.0))


def test_generate_names_the_light_at_depth_and_the_jerlov_cross_check():
    from aquastereo.generate.plan import PlannedSample, light_at_depth_lines

    lit = WaterCondition(water_type="II", depth_m=5.0)
    dark = WaterCondition(water_type="II", depth_m=5.0, lights="spot")
    items = [PlannedSample(i, i, 0, (), cond) for i, cond in enumerate((lit, lit, dark))]
    lines = light_at_depth_lines(items)
    assert len(lines) == 1                                   # one sunlit condition; the spot-lit one has no sun
    o = quiet(lit)
    assert f"{o.sun_at_depth[0]:.3f}" in lines[0] and f"{o.sun_at_depth_jerlov[0] / o.sun_at_depth[0]:.2f}" in lines[0]
