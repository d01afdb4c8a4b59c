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
