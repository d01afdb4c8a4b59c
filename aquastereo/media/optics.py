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

RGB = tuple[float, float, float]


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

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["warnings"] = list(self.warnings)
        return out
