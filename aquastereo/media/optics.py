"""The resolved optics of one water condition, in the camera's three bands.

:class:`WaterOptics` is what the renderers consume. It is produced from a
:class:`~aquastereo.media.condition.WaterCondition` by
:func:`aquastereo.media.resolve_optics` (IOPs from ``jerlov``, integrated
against a camera sensitivity from colour-science).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

RGB = tuple[float, float, float]

#: The ranges (m) at which the spectral factors are tabulated: uniform in log(1 + r) up to 400 m.
SPECTRAL_RANGES_M = tuple(float(x) for x in np.expm1(np.linspace(0.0, np.log1p(400.0), 97)))
#: The ranges (m) at which a record summarises the spectral factors.
SPECTRAL_RECORD_RANGES_M = (1.0, 4.0, 8.0, 16.0)
SPECTRAL_KINDS = ("direct", "scattered", "veil")


@dataclass(frozen=True)
class WaterOptics:
    """Per-band (R, G, B) optical coefficients, all in 1/m unless stated.

    a, b, c: absorption, scattering, beam attenuation (c = a + b).
    albedo: single-scattering albedo b / c (unitless).
    g: Henyey-Greenstein asymmetry of the phase function.
    kd: diffuse attenuation of downwelling light (effective over [0, depth]).
    sun_at_depth: downwelling daylight at the camera depth relative to the
        surface, per band (E_d(λ, depth) / E_d(λ, 0) of the radiative transfer
        for these a, b, g, integrated over the band; unitless, <= 1).
    beta_d, beta_b, b_inf: the revised-model (Sea-thru) band integrals:
        direct-signal attenuation, backscatter attenuation (1/m) and veiling
        light (linear radiance relative to the surface's). ``b_inf`` here is
        the band integral of ``b E / c``, i.e. an isotropic light field of
        radiance E / pi: an upper bound, about 2 / B(g) (~87x at g = 0.9) too
        bright. The renderers do not use these three: the veil and the
        direct transmission come from :mod:`aquastereo.media.light`, whose
        B_inf per view direction is recorded with every sample
        (``renderer.light.b_inf_horizontal``).
    camera: the camera sensitivity the bands were integrated against.
    warnings: provenance warnings from the IOP source, surfaced to the user.

    Added fields (defaulted, so older records still load):
    light_at_camera: band signal of a white Lambertian target lit by all
        the condition's lights at the camera, relative to the same target
        lit by surface daylight (= sun_at_depth for lights "sun"; unitless).
    beta_d_forward: beta_d with c replaced by a + (1 - g) b (similarity
        relation), between a and c (1/m); a rough estimate: the light model's
        own (``renderer.light.beta_d_forward_1m``) is what the renderers use.
    reference_range_m: range (m) at which beta_d, beta_b, beta_d_forward
        were evaluated (they depend on range; see media.resolve.beta_d_at).
    iop_source: the jerlov source actually used ("user" for custom IOPs).
    sun_at_depth_jerlov, kd_jerlov: the same from the tabulated Jerlov Kd
        (Gordon's where the source has none, the user's own ``kd`` for custom
        IOPs): a cross-check, recorded beside the values used.
    spectral: the band's light is a mix of wavelengths attenuated each at its
        own c(λ); per kind ("direct": the unscattered light, "scattered": its
        forward-scattered part, "veil": the path radiance), the factor by
        which the spectral integral differs from the band coefficients, per
        range of :data:`SPECTRAL_RANGES_M` (the veil's with a last row at
        infinity): :func:`aquastereo.media.seathru.spectral_factors`.
        Read with :meth:`spectral_factor`; None: one wavelength per band
        (factors of 1), as for optics made by hand.

    How each band value is weighted is stated in :mod:`aquastereo.media.resolve`.
    """

    a: RGB
    b: RGB
    c: RGB
    albedo: RGB
    g: float
    kd: RGB
    sun_at_depth: RGB
    beta_d: RGB
    beta_b: RGB
    b_inf: RGB
    camera: str
    warnings: tuple[str, ...] = field(default_factory=tuple)
    light_at_camera: RGB | None = None
    beta_d_forward: RGB | None = None
    reference_range_m: float = 1.0
    iop_source: str = ""
    sun_at_depth_jerlov: RGB | None = None
    kd_jerlov: RGB | None = None
    spectral: tuple[tuple[str, tuple[RGB, ...]], ...] | None = None

    def spectral_factor(self, kind: str, ranges) -> np.ndarray:
        """The spectral factor of ``kind`` at each range (m; any shape, inf for open water), (..., 3).

        Interpolated in log(1 + r) on the logarithm of the factor; past the
        last tabulated range the last value is held (the light it multiplies
        is gone by then), but for the veil at infinity, which has its own row.
        Non-finite ranges give the open-water veil factor, or 1 for the
        direct and scattered kinds; without tables every factor is 1.
        """
        if kind not in SPECTRAL_KINDS:
            raise ValueError(f"kind must be one of {', '.join(SPECTRAL_KINDS)}, got {kind!r}")
        r = np.asarray(ranges, dtype=np.float64)
        if self.spectral is None:
            return np.ones(r.shape + (3,))
        table = np.log(np.asarray(dict(self.spectral)[kind], dtype=np.float64))
        grid = np.log1p(np.asarray(SPECTRAL_RANGES_M))
        finite = np.isfinite(r)
        u = np.log1p(np.where(finite, np.clip(r, 0.0, None), 0.0))
        out = np.stack([np.interp(u, grid, table[: len(grid), k]) for k in range(3)], axis=-1)
        far = table[len(grid)] if kind == "veil" else np.zeros(3)
        return np.exp(np.where(finite[..., None], out, far))

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["warnings"] = list(self.warnings)
        if self.spectral is not None:  # a summary: the tables follow from the condition
            ranges = np.asarray(SPECTRAL_RECORD_RANGES_M)
            out["spectral"] = {"ranges_m": list(SPECTRAL_RECORD_RANGES_M), **{
                kind: np.round(self.spectral_factor(kind, ranges), 4).tolist() for kind in SPECTRAL_KINDS}}
            out["spectral"]["veil_open_water"] = np.round(self.spectral_factor("veil", np.inf), 4).tolist()
        return out
