"""Spectral inputs of the band integrals: IOPs, Kd, light, camera sensitivity.

Everything here lives on one wavelength grid, :data:`WAVELENGTHS_NM`
(400-700 nm in 5 nm steps). 700 nm is where the Solonenko & Mobley tables end;
the camera sensitivities shipped with colour-science carry less than 0.03 % of
their response outside 400-700 nm, so the truncation is below anything a
renderer can show.

Sources of each spectrum:

- a(λ), b(λ): ``jerlov.water(type, source=...)``, linearly interpolated onto
  the grid by jerlov itself (its provenance warnings are captured and handed
  on), or the user's own ``custom_iops``.
- Kd(λ), the cross-check of the light at depth (which comes from a, b and g:
  :mod:`aquastereo.media.downwelling`): the source's own Kd where it tabulates one (solonenko2015), else
  Gordon's approximation ``Kd = 1.0395 (a + bb) / mu_w`` (Gordon 1989, Limnol.
  Oceanogr. 34, 1389), with mu_w the cosine of the in-water sun zenith and
  ``bb = b * B(g)`` from the Henyey-Greenstein phase function of the
  condition. A tabulated Kd is moved by the same model when turbidity or sun
  zenith differ from the table's reference (see :func:`kd_spectrum`).
- daylight: CIE D65 (colour-science); artificial lights: the CIE LED
  illuminant :data:`SPOT_ILLUMINANT` (colour-science), scaled to the radiant
  power of D65 over the grid times ``spot_power``.
- camera: ``colour.MSDS_CAMERA_SENSITIVITIES[camera]``, zero outside its data.
"""

from __future__ import annotations

import math
import warnings
from functools import lru_cache

import numpy as np

from aquastereo.errors import InputError

#: The integration grid, nm.
WAVELENGTHS_NM = np.arange(400.0, 700.0 + 1e-9, 5.0)
WAVELENGTHS_NM.setflags(write=False)

#: Jerlov sources that carry both a and b (others give Kd only).
IOP_SOURCES = ("solonenko2015", "williamson2022")
#: The default IOP source: the only one covering all ten Jerlov types.
DEFAULT_IOP_SOURCE = "solonenko2015"
#: Default camera: the one colour-science sensitivity spanning 400-700 nm.
DEFAULT_CAMERA = "Nikon 5100 (NPL)"
#: Spectrum of the artificial (dive) lights, a CIE 2018 white LED at 5109 K.
SPOT_ILLUMINANT = "LED-B4"
#: Gordon (1989): Kd = GORDON_D0 * (a + bb) / mu_w for a sun in clear sky.
GORDON_D0 = 1.0395
#: The in-water sun zenith (degrees) a tabulated Kd is taken to refer to.
#: The tables do not state one; using the package default means a condition
#: at the default zenith and turbidity 1 uses the tabulated Kd unchanged.
KD_REFERENCE_ZENITH_DEG = 30.0
#: Critical angle of the water surface (n = 1.333): the largest in-water zenith.
MAX_SUN_ZENITH_DEG = 48.6


@lru_cache(maxsize=1)
def camera_names() -> tuple[str, ...]:
    """Names of the camera sensitivities colour-science ships."""
    import colour

    return tuple(colour.MSDS_CAMERA_SENSITIVITIES.keys())


@lru_cache(maxsize=None)
def camera_sensitivity(camera: str) -> np.ndarray:
    """Camera spectral sensitivity on the grid, shape (N, 3), columns R, G, B.

    Unitless; scaled so that the green channel peaks at 1 (the scale cancels
    from every band coefficient).
    """
    import colour

    if camera not in colour.MSDS_CAMERA_SENSITIVITIES:
        known = ", ".join(colour.MSDS_CAMERA_SENSITIVITIES.keys())
        raise InputError(f"unknown camera {camera!r}; known cameras: {known}")
    msds = colour.MSDS_CAMERA_SENSITIVITIES[camera].copy()
    shape = colour.SpectralShape(WAVELENGTHS_NM[0], WAVELENGTHS_NM[-1], 5.0)
    msds = msds.align(shape, extrapolator_kwargs={"method": "Constant", "left": 0.0, "right": 0.0})
    by_label = dict(zip([label.lower() for label in msds.labels], msds.values.T))
    sens = np.stack([by_label["red"], by_label["green"], by_label["blue"]], axis=1)
    sens = np.clip(sens, 0.0, None) / sens[:, 1].max()
    sens.setflags(write=False)
    return sens


@lru_cache(maxsize=None)
def illuminant(name: str) -> np.ndarray:
    """A colour-science illuminant on the grid, relative spectral power (N,)."""
    import colour

    sd = colour.SDS_ILLUMINANTS[name].copy()
    sd = sd.align(colour.SpectralShape(WAVELENGTHS_NM[0], WAVELENGTHS_NM[-1], 5.0))
    values = np.asarray(sd.values, dtype=float)
    values.setflags(write=False)
    return values


def daylight() -> np.ndarray:
    """Surface daylight, CIE D65, relative spectral power on the grid (N,)."""
    return illuminant("D65")


def spot_light(power: float) -> np.ndarray:
    """Artificial light at the camera, (N,): the LED spectrum with the radiant
    power of :func:`daylight` over the grid, times ``power``."""
    led = illuminant(SPOT_ILLUMINANT)
    return led * (power * daylight().sum() / led.sum())


def backscatter_fraction_hg(g: float) -> float:
    """Backscattered share bb/b of a Henyey-Greenstein phase function (unitless).

    ``B(g) = (1 - g) / (2 g) * ((1 + g) / sqrt(1 + g^2) - 1)``; 0.5 at g = 0.
    About 0.023 at g = 0.9, within the 0.013-0.044 Petzold measured.
    """
    if abs(g) < 1e-6:
        return 0.5
    return (1.0 - g) / (2.0 * g) * ((1.0 + g) / math.sqrt(1.0 + g * g) - 1.0)


def _capture(call):
    """Run ``call`` and return (result, messages of the warnings it raised).

    The filter is changed only inside this context, so nothing is silenced
    for the rest of the process; the caller hands the messages on.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = call()
    return result, tuple(str(w.message) for w in caught if issubclass(w.category, UserWarning))


@lru_cache(maxsize=None)
def jerlov_spectra(water_type: str, source: str):
    """a, b and the tabulated Kd (or None) of a Jerlov type on the grid, 1/m.

    Returns ``(a, b, kd_or_None, source_used, notes)``; ``notes`` holds
    jerlov's provenance warnings and every substitution made here:

    - a source that lacks the type (williamson2022 has no I, IA, 7C, 9C) is
      replaced by :data:`DEFAULT_IOP_SOURCE`;
    - values the source leaves missing (solonenko2015 a and Kd of 3C from
      675 nm and 5C from 600 nm) are taken from williamson2022 (a), or left
      as NaN for Kd, which :func:`kd_spectrum` then fills with Gordon's model.
    """
    import jerlov

    notes: list[str] = []
    if water_type not in jerlov.get_source(source).water_types:
        notes.append(
            f"IOP source {source!r} does not cover Jerlov {water_type}; "
            f"used {DEFAULT_IOP_SOURCE!r} instead"
        )
        source = DEFAULT_IOP_SOURCE
    water = jerlov.water(water_type, source=source)
    wl = WAVELENGTHS_NM
    (a, b), caught = _capture(lambda: (np.array(water.a(wl)), np.array(water.b(wl))))
    notes.extend(caught)
    kd = None
    if water.has("Kd"):
        kd, caught = _capture(lambda: np.array(water.kd(wl)))
        notes.extend(caught)
    missing = np.isnan(a)
    if missing.any():
        other = "williamson2022"
        filler = jerlov.water(water_type, source=other)
        fill, caught = _capture(lambda: np.array(filler.a(wl[missing])))
        notes.extend(caught)
        a[missing] = fill
        notes.append(
            f"a of Jerlov {water_type} is missing in {source!r} at "
            f"{wl[missing][0]:g}-{wl[missing][-1]:g} nm; filled from {other!r}"
        )
    if kd is not None and np.isnan(kd).any():
        gap = wl[np.isnan(kd)]
        notes.append(
            f"Kd of Jerlov {water_type} is missing in {source!r} at "
            f"{gap[0]:g}-{gap[-1]:g} nm; the Kd cross-check takes Gordon's Kd there (the light at depth comes "
            "from a and b)"
        )
    for arr in (a, b, kd):
        if arr is not None:
            arr.setflags(write=False)
    return a, b, kd, source, tuple(dict.fromkeys(notes))


def custom_spectra(custom: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """User-supplied a, b (and optional kd) interpolated onto the grid, 1/m."""
    wl = np.asarray(custom["wavelength_nm"], dtype=float)
    out = [np.interp(WAVELENGTHS_NM, wl, np.asarray(custom[k], dtype=float)) for k in ("a", "b")]
    kd = custom.get("kd")
    out.append(None if kd is None else np.interp(WAVELENGTHS_NM, wl, np.asarray(kd, dtype=float)))
    return out[0], out[1], out[2]


def mu_w(sun_zenith_deg: float) -> float:
    """Cosine of the in-water sun zenith (unitless)."""
    return math.cos(math.radians(sun_zenith_deg))


def gordon_kd(a: np.ndarray, bb: np.ndarray, sun_zenith_deg: float) -> np.ndarray:
    """Gordon's (1989) Kd = 1.0395 (a + bb) / mu_w, 1/m."""
    return GORDON_D0 * (a + bb) / mu_w(sun_zenith_deg)


def kd_spectrum(a, b_ref, turbidity, g, sun_zenith_deg, kd_table=None) -> np.ndarray:
    """Kd(λ) in 1/m for the condition.

    ``b_ref`` is the source's scattering at turbidity 1. Without a table this
    is Gordon's Kd with ``bb = turbidity * b_ref * B(g)``. With a table, the
    table is kept and moved by Gordon's change between the reference
    (turbidity 1, :data:`KD_REFERENCE_ZENITH_DEG`) and the condition; NaN
    entries of the table take Gordon's value. The result is held at or above
    ``a + bb``, the least Kd any light field can have.
    """
    share = backscatter_fraction_hg(g)
    bb = turbidity * b_ref * share
    model = gordon_kd(a, bb, sun_zenith_deg)
    if kd_table is None:
        kd = model
    else:
        shift = model - gordon_kd(a, b_ref * share, KD_REFERENCE_ZENITH_DEG)
        kd = np.where(np.isnan(kd_table), model, kd_table + shift)
    return np.maximum(kd, a + bb)
