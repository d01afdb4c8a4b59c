"""Band integrals of the revised underwater image formation model.

Akkaynak & Treibitz (2018), "A Revised Underwater Image Formation Model"
(CVPR), write a camera band c of a pixel at range z as::

    I_c = J_c exp(-beta_D^c z) + B_inf^c (1 - exp(-beta_B^c z))

with the wideband coefficients defined by integrals over wavelength of the
sensor S_c(λ), the light at the camera E(λ), the target's reflectance ρ(λ)
and the beam attenuation c(λ) (their β(λ)):

    exp(-beta_D^c z)   = ∫ S_c ρ E exp(-c z) dλ / ∫ S_c ρ E dλ
    1 - exp(-beta_B^c z) = ∫ S_c B(λ) (1 - exp(-c z)) dλ / ∫ S_c B(λ) dλ,
    B(λ) = b(λ) E(λ) / c(λ)
    B_inf^c            = ∫ S_c B(λ) dλ  (same camera constant as J)

These are the secant (range-averaged) forms: the model is exact, for a white
target, at the range the coefficient is taken at, and both coefficients
depend on that range, as the paper stresses. All inputs are arrays on one
uniform wavelength grid; spectra have shape (N,), sensors (N, 3), results
(3,) or (R, 3) for R ranges. Integrals are trapezoidal in λ (nm).
"""

from __future__ import annotations

import numpy as np


def integrate(wl: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Trapezoidal integral over wavelength (axis 0) of (N,) or (N, ...)."""
    return np.trapezoid(y, wl, axis=0)


def band_mean(wl, weight, x) -> np.ndarray:
    """Effective band value ∫ w_c x dλ / ∫ w_c dλ, weight (N, 3), x (N,) -> (3,)."""
    return integrate(wl, weight * x[:, None]) / integrate(wl, weight)


def _safe_ratio(num, den) -> np.ndarray:
    return np.divide(num, den, out=np.zeros_like(num, dtype=float), where=den > 0)


def direct_transmission(wl, weight, c, ranges) -> np.ndarray:
    """Band transmission of a white target's signal over each range, (R, 3).

    ``weight`` = S_c(λ) E(λ) (N, 3); ``c`` beam attenuation, 1/m (N,);
    ``ranges`` in m (R,). Unitless, in (0, 1].
    """
    r = np.atleast_1d(np.asarray(ranges, dtype=float))
    decay = np.exp(-c[None, :] * r[:, None])                       # (R, N)
    num = np.trapezoid(weight[None, :, :] * decay[:, :, None], wl, axis=1)
    return num / integrate(wl, weight)[None, :]


def secant_coefficient(transmission, ranges, at_zero) -> np.ndarray:
    """-ln(T) / r per band, 1/m; ``at_zero`` (3,) is used where r = 0."""
    r = np.atleast_1d(np.asarray(ranges, dtype=float))[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = -np.log(transmission) / r
    return np.where(r > 0, beta, at_zero[None, :])


def beta_d(wl, weight, c, ranges) -> np.ndarray:
    """beta_D^c at each range for a white target (ρ = 1), 1/m, (R, 3)."""
    t = direct_transmission(wl, weight, c, ranges)
    return secant_coefficient(t, ranges, band_mean(wl, weight, c))


def backscatter_weight(sensor, light, b_shape, c) -> np.ndarray:
    """S_c(λ) B(λ) with B = b E / c, the weight of the backscatter integrals (N, 3).

    ``b_shape`` is b(λ) or any multiple of it: beta_B does not depend on its
    scale. Where c = 0 the ratio is taken as 0.
    """
    return sensor * (light * _safe_ratio(b_shape, c))[:, None]


def beta_b(wl, sensor, light, b_shape, c, ranges) -> np.ndarray:
    """beta_B^c at each range, 1/m, (R, 3).

    When the water does not scatter at all (b_shape = 0) the veiling light
    vanishes and beta_B is moot; it is then reported with the weight S_c E
    so that it stays finite.
    """
    w = backscatter_weight(sensor, light, b_shape, c)
    if not np.all(integrate(wl, w) > 0):
        w = sensor * light[:, None]
    t = direct_transmission(wl, w, c, ranges)   # 1 - F = ∫ w e^{-cz} / ∫ w
    return secant_coefficient(t, ranges, band_mean(wl, w, c))


def b_inf(wl, sensor, light, b, c, reference_light) -> np.ndarray:
    """B_inf^c = ∫ S_c E b/c dλ / ∫ S_c E_ref dλ, (3,), unitless.

    Units: 1 is the signal of a white Lambertian target lit by
    ``reference_light`` (the surface daylight), the same units as J when
    J = reflectance * (light at the camera relative to the surface).
    """
    num = integrate(wl, backscatter_weight(sensor, light, b, c))
    return num / integrate(wl, sensor * reference_light[:, None])


def spectral_factors(wl, weight, veil_weight, a, b, c, scattered_share, ranges) -> dict[str, np.ndarray]:
    """How much the spectral integral along a ray differs from one coefficient per band, (R, 3) each.

    A band's light is a mixture of wavelengths, each attenuated at its own
    c(λ); the band (camera-weighted) coefficient treats it as one. Per band,
    with ``<x> = ∫ w x dλ / ∫ w dλ`` (``weight`` w = S_c E: the light at the
    camera seen by the band) and ``x̄ = <x>`` the band value:

    - direct: the unscattered light of a white surface,
      ``<exp(-c r)> / exp(-c̄ r)`` (= exp((c̄ - beta_D(r)) r), >= 1);
    - scattered: its forward-scattered part, ``<S(a, b, r)> / S(ā, b̄, r)``
      with ``scattered_share(a, b, ranges)`` -> (R, N) the forward-scattered share
      of an extended surface's light for absorption and scattering arrays
      (:func:`aquastereo.media.forward.scattered_transmission`; 1 where
      nothing scatters);
    - veil: the path radiance of a ray of length r,
      ``<(b / c)(1 - exp(-c r))> / ((b̄ / c̄)(1 - exp(-c̄ r)))`` over
      ``veil_weight`` (S_c times the light that scatters: the sun at depth),
      with the last row (r = inf) the open water's ``<b / c> / (b̄ / c̄)``;
      b̄, c̄ are the renderers' band values (over ``weight``). It is exact for
      single scattering, and -> 1 as r -> 0 when the two weights agree.

    ``ranges`` (R,) are finite and >= 0 but for the veil's, which also gives
    a last row at infinity: the veil factor has shape (R + 1, 3).
    Where a denominator vanishes (no scattering) the factor is 1.
    """
    r = np.atleast_1d(np.asarray(ranges, dtype=float))
    rr = r[:, None]                                                         # (R, 1)

    def mean(w, x):  # <x> per band over w, x (R, N) or (N,) -> (R, 3)
        x = np.broadcast_to(x, (len(r), len(wl)))
        return np.trapezoid(w[None] * x[:, :, None], wl, axis=1) / integrate(wl, w)[None, :]

    def ratio(num, den):
        return np.where(np.abs(den) > 1e-300, num / np.where(np.abs(den) > 1e-300, den, 1.0), 1.0)

    cb = band_mean(wl, weight, c)
    direct = ratio(direct_transmission(wl, weight, c, r), np.exp(-cb * rr))
    ab, bb = band_mean(wl, weight, a), band_mean(wl, weight, b)
    scattered = ratio(mean(weight, scattered_share(a, b, r)), scattered_share(ab, bb, r))
    scattered = np.where(rr > 0, scattered, 1.0)
    # The band values the renderers use are weighted by ``weight``; the veil's spectrum by ``veil_weight``.
    omega = _safe_ratio(b, c)
    omega_band = _safe_ratio(bb, cb)
    veil = ratio(mean(veil_weight, omega * -np.expm1(-c * rr)), omega_band * -np.expm1(-cb * rr))
    veil = np.where(rr > 0, veil, ratio(band_mean(wl, veil_weight, b), bb)[None, :])  # r -> 0: <b> / b̄
    veil_inf = ratio(band_mean(wl, veil_weight, omega), omega_band)
    return {"direct": direct, "scattered": scattered, "veil": np.vstack([veil, veil_inf[None, :]])}
