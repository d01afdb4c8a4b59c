"""From a :class:`WaterCondition` to the per-band :class:`WaterOptics`.

Band weighting (stated once, used everywhere):

- a, b, c: ``x_c = ∫ S_c E x dλ / ∫ S_c E dλ`` with E the light at the camera
  (daylight attenuated to the depth and/or the rig's lights). Linear, so
  c = a + b holds exactly per band; albedo is b_c / c_c.
- sun_at_depth: ``∫ S_c D65 E_d(λ, depth) / E_d(λ, 0) dλ / ∫ S_c D65 dλ``,
  with E_d from the radiative transfer of the same a(λ), b(λ) and g for the
  refracted sun (:mod:`aquastereo.media.downwelling`), so the light at depth
  and the light along every ray come from one set of optics.
- kd: the effective Kd over [0, depth], ``-ln(sun_at_depth) / depth``, so
  that sun_at_depth = exp(-kd depth) per band; at depth 0 the same over the
  first metre.
- sun_at_depth_jerlov, kd_jerlov: the same two from the tabulated Jerlov Kd(λ)
  (or Gordon's Kd, or the user's ``kd``): a cross-check, recorded, not used.
- beta_d, beta_b: the Akkaynak & Treibitz (2018) secant integrals
  (:mod:`aquastereo.media.seathru`) for a white target at
  :data:`REFERENCE_RANGE_M`; :func:`beta_d_at` and :func:`beta_b_at` give
  them at any range.
- spectral: per range, how much the spectral integral along a ray differs
  from the band coefficients, for the unscattered light, its forward-scattered
  part and the veil (:func:`spectral_tables`); both renderers multiply by it.
- b_inf: ``∫ S_c E b/c dλ / ∫ S_c D65 dλ``, in the units where a white
  Lambertian target lit by the surface daylight is 1: the Sea-thru band
  integral with an isotropic light field, an upper bound that ignores the
  phase function (see :class:`WaterOptics`). The renderers take the veil
  from :mod:`aquastereo.media.light` instead.
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from typing import Any

import numpy as np

from aquastereo.media import downwelling, forward, seathru, spectra
from aquastereo.media.condition import CUSTOM, WaterCondition
from aquastereo.media.optics import SPECTRAL_KINDS, SPECTRAL_RANGES_M, WaterOptics

#: The range (m) at which the reported beta_d and beta_b are taken.
REFERENCE_RANGE_M = 1.0


def _rgb(x) -> tuple[float, float, float]:
    return tuple(float(v) for v in np.asarray(x).reshape(3))  # type: ignore[return-value]


@lru_cache(maxsize=4096)
def _spectra(cond: WaterCondition) -> dict[str, Any]:
    """Every spectrum of the condition on the grid (see :func:`spectral_iops`)."""
    wl = spectra.WAVELENGTHS_NM
    if cond.water_type == CUSTOM:
        a, b_ref, kd_table = spectra.custom_spectra(cond.custom_iops)
        source, notes = "user", ()
    else:
        a, b_ref, kd_table, source, notes = spectra.jerlov_spectra(cond.water_type, cond.iop_source)
    b = b_ref * cond.turbidity
    c = a + b
    kd_jerlov = spectra.kd_spectrum(a, b_ref, cond.turbidity, cond.g, cond.sun_zenith_deg, kd_table)
    ed = downwelling.ed_ratio(a, b, cond.g, cond.sun_zenith_deg, cond.depth_m)
    depth = cond.depth_m if cond.depth_m > 0 else 1.0
    kd = -np.log(ed if cond.depth_m > 0 else downwelling.ed_ratio(a, b, cond.g, cond.sun_zenith_deg, 1.0)) / depth
    day = spectra.daylight()
    sun = day * ed
    light = np.zeros_like(day)
    if "sun" in cond.lights:
        light = light + sun
    if "spot" in cond.lights:
        light = light + spectra.spot_light(cond.spot_power)
    return {
        "wavelength_nm": wl, "a": a, "b": b, "b_ref": b_ref, "c": c, "kd": kd, "kd_jerlov": kd_jerlov,
        "daylight": day, "sun": sun, "light": light,
        "sensitivity": spectra.camera_sensitivity(cond.camera),
        "source": source, "warnings": tuple(notes),
    }


def spectral_iops(cond: WaterCondition) -> dict[str, Any]:
    """The condition's spectra on the 400-700 nm grid, for plots and records.

    Keys: wavelength_nm (nm); a, b (turbidity applied), c, kd (1/m); light
    (relative spectral power at the camera; D65 at the surface has its own
    scale); sensitivity (N, 3); source (the jerlov source used, or "user");
    warnings (provenance notes). Arrays are copies.
    """
    s = _spectra(cond)
    out = {k: (np.array(v) if isinstance(v, np.ndarray) else v) for k, v in s.items() if k != "b_ref"}
    out["warnings"] = list(s["warnings"])
    return out


def _weight(s: dict[str, Any]) -> np.ndarray:
    """S_c E (N, 3); falls back to S_c D65 when no light reaches the camera."""
    w = s["sensitivity"] * s["light"][:, None]
    if not np.all(seathru.integrate(s["wavelength_nm"], w) > 0):
        w = s["sensitivity"] * s["daylight"][:, None]
    return w


def _b_shape(s: dict[str, Any]) -> np.ndarray:
    # beta_B is independent of b's scale; at turbidity 0 keep the source's shape.
    return s["b"] if np.any(s["b"] > 0) else s["b_ref"]


def spectral_tables(cond: WaterCondition) -> tuple[tuple[str, tuple], ...]:
    """The condition's spectral factors (:func:`aquastereo.media.seathru.spectral_factors`) as
    ``WaterOptics.spectral``: the direct and scattered light weighted by the light at the camera, the
    veil by the sun's light at depth (the light that scatters into it; the camera's light without sun)."""
    s = _spectra(cond)
    w = _weight(s)
    veil_w = s["sensitivity"] * s["sun"][:, None] if "sun" in cond.lights else w
    if not np.all(seathru.integrate(s["wavelength_nm"], veil_w) > 0):
        veil_w = w
    def scattered(a, b, ranges):
        return forward.scattered_transmission(a, b, cond.g, ranges)

    f = seathru.spectral_factors(s["wavelength_nm"], w, veil_w, s["a"], s["b"], s["c"], scattered,
                                 np.asarray(SPECTRAL_RANGES_M))
    return tuple((kind, tuple(_rgb(row) for row in f[kind])) for kind in SPECTRAL_KINDS)


def beta_d_at(cond: WaterCondition, range_m) -> np.ndarray:
    """beta_D per band for a white target at each range (m), 1/m, shape (R, 3)."""
    s = _spectra(cond)
    return seathru.beta_d(s["wavelength_nm"], _weight(s), s["c"], range_m)


def beta_b_at(cond: WaterCondition, range_m) -> np.ndarray:
    """beta_B per band at each range (m), 1/m, shape (R, 3)."""
    s = _spectra(cond)
    light = s["light"] if np.any(s["light"] > 0) else s["daylight"]
    return seathru.beta_b(s["wavelength_nm"], s["sensitivity"], light, _b_shape(s), s["c"], range_m)


@lru_cache(maxsize=4096)
def _resolve(cond: WaterCondition) -> WaterOptics:
    s = _spectra(cond)
    wl, sens = s["wavelength_nm"], s["sensitivity"]
    w = _weight(s)
    a, b, c = (seathru.band_mean(wl, w, s[k]) for k in ("a", "b", "c"))
    c = a + b   # identical to the integral of c up to rounding; make it exact
    day_w = sens * s["daylight"][:, None]
    depth = cond.depth_m if cond.depth_m > 0 else 1.0

    def at_depth(kd_spectrum):  # (band light at the depth, the band's effective Kd over it)
        band = seathru.integrate(wl, day_w * np.exp(-kd_spectrum * depth)[:, None]) / seathru.integrate(wl, day_w)
        return (band if cond.depth_m > 0 else np.ones(3)), -np.log(band) / depth

    sun_at_depth, kd = at_depth(s["kd"])
    sun_at_depth_jerlov, kd_jerlov = at_depth(s["kd_jerlov"])
    light_at_camera = seathru.integrate(wl, sens * s["light"][:, None]) / seathru.integrate(wl, day_w)
    forward = s["a"] + (1.0 - max(cond.g, 0.0)) * s["b"]
    return WaterOptics(
        a=_rgb(a), b=_rgb(b), c=_rgb(c),
        albedo=_rgb(np.divide(b, c, out=np.zeros(3), where=c > 0)),
        g=cond.g,
        kd=_rgb(kd),
        sun_at_depth=_rgb(sun_at_depth),
        sun_at_depth_jerlov=_rgb(sun_at_depth_jerlov),
        kd_jerlov=_rgb(kd_jerlov),
        beta_d=_rgb(beta_d_at(cond, REFERENCE_RANGE_M)[0]),
        beta_b=_rgb(beta_b_at(cond, REFERENCE_RANGE_M)[0]),
        b_inf=_rgb(seathru.b_inf(wl, sens, s["light"], s["b"], s["c"], s["daylight"])),
        camera=cond.camera,
        warnings=s["warnings"],
        light_at_camera=_rgb(light_at_camera),
        beta_d_forward=_rgb(seathru.beta_d(wl, w, forward, REFERENCE_RANGE_M)[0]),
        reference_range_m=REFERENCE_RANGE_M,
        iop_source=s["source"],
        spectral=spectral_tables(cond),
    )


def resolve_optics(cond: WaterCondition) -> WaterOptics:
    """The per-band optics of ``cond`` (cached per condition).

    Provenance notes (jerlov's ProvenanceWarning messages and any substitution
    made here) are in ``WaterOptics.warnings`` and are also issued once, as
    ``jerlov.ProvenanceWarning``, when a condition is first resolved.
    """
    hits = _resolve.cache_info().hits
    optics = _resolve(cond)
    if _resolve.cache_info().hits == hits and optics.warnings:
        from jerlov import ProvenanceWarning

        for message in optics.warnings:
            warnings.warn(message, ProvenanceWarning, stacklevel=2)
    return optics
