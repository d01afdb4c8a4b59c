"""The light under water at the camera, and the veil it makes: one model for both renderers.

The modules: :mod:`.phase` (the phase function and the walks' pieces), :mod:`.open_water` (the
open-water field), :mod:`.veil` (the multiple-scattering veil table), :mod:`.spread` (the forward
spread), :mod:`.spots` (the rig's lights), :mod:`.model` (one condition's light model, cached),
:mod:`.common` (seeds, threads, tensors), :mod:`.witness` (Tyler's measured field).

Setting. A plane-parallel, horizontally infinite, homogeneous ocean: the sea
surface lies ``depth_m`` above the camera, the water goes on below, and the
sun's beam enters through the surface travelling along ``sun_direction``
(in-water zenith ``sun_zenith_deg``, from behind the cameras). The camera
frame is the project's (x right, y down, z forward); depth below the surface
is ``depth_m + y``. Each band has the RGB IOPs of :class:`WaterOptics`
(``c``, ``albedo = b / c``) and a Henyey-Greenstein phase function of
asymmetry ``g``. This is the scene the volumetric Mitsuba render draws (its
water surface is at the true depth), so the two can be compared directly.

What is computed, once per condition (:func:`light_for`, cached):

- **The open-water field** around the camera depth (:func:`open_water_field`):
  a seeded forward photon walk from the surface (HG scattering, survival
  weights, Russian roulette) gives the downwelling irradiance ``E_d`` at the
  camera (beam plus the diffuse light the water makes of it), and the
  diffuse radiance per direction bin from a track-length estimator, whence
  the source of scattering orders >= 2, ``J_ms``, per depth (each zenith row's own depth profile).
- **Single scattering, exactly.** The unscattered beam at depth ``d`` has
  irradiance ``E_perp exp(-c d / mu_s)`` on a plane normal to it; scattered
  once into a view ray it gives the source ``b p(cos) E_perp exp(-c d / mu_s)``,
  whose integral along the ray is closed-form.
- **Multiple scattering, tabulated** (:meth:`InWaterLight.veil_table`, per
  block of view directions; :func:`multiple_scattering_veil`): the path
  radiance of orders >= 2 along a view ray that ends, at each tabulated
  range, on a black rectangle normal to the optical axis and as wide as the
  view (a surface lifted from the picture), and in open water. A backward
  walk from the camera takes the open-water source at each collision, takes
  off the open-water light of directions that come from the rectangle and
  traces those on. Paths leave through the sea surface into a dark sky.
- **The veil of a view ray** of direction ``v`` and range ``r``: single plus
  multiple scattering, interpolated in direction and range. Its limit at
  ``r -> inf`` is B_inf per view direction, the path radiance at infinity
  ``(1/c) int beta(psi) L(psi) dOmega`` (Mobley, *Light and Water*;
  Jaffe 1990), up to the depth variation along the ray.
- **The direct signal** of a surface at range ``r``: Beer-Lambert
  ``exp(-c r)`` ("beam"), plus ("forward", the default) the light of the
  surfaces around the ray that the water scatters into it: a backward
  photon walk from the camera scores its survival weight, per angle off the
  ray, where it first reaches a plane at each range (:func:`forward_spread`),
  a point-spread function the renderers apply to the image. With g = 0.9
  a surface filling the view keeps a share between ``exp(-a r)`` and
  ``exp(-c r)``, nearer the former, as volumetric renders show. The walk
  also records where each photon was first scattered: light from a farther
  surface reaches a pixel whose own surface is nearer only if it was
  scattered in front of that surface (``InWaterLight.spread_before``).

Scale. The MC runs with unit horizontal irradiance just below the surface.
The absolute scale is set by the measured optics: the downwelling
irradiance at the camera is ``pi * sun_at_depth`` (``sun_at_depth`` from the
Jerlov Kd spectrum, :mod:`aquastereo.media.resolve`), the irradiance under
which a white Lambertian target has radiance ``sun_at_depth``, i.e. exactly
the light the surface radiance ``J = clean * sun_at_depth`` assumes. So the
sun's irradiance just below the surface is
``F = pi * sun_at_depth / (E_d(depth) / E_d(0))`` with the ratio from the
same RTE, and the beam's is ``F / mu_s``. Both renderers use these numbers.

Not modelled: the scene's shadowing of the water column (small: the sun is
behind the cameras), light reflected by the sea floor, skylight (the sun's
beam is the only source; its diffuse field is built by the water itself),
the surface's Fresnel loss (folded into ``sun_at_depth``'s normalisation).
"""

from .common import LIGHT_SEED, _key_text, _path_integral, _seed_of, one_cpu_thread  # noqa: F401
from .phase import MAX_STEPS, ROULETTE_SURVIVAL, ROULETTE_WEIGHT, hg_phase, sample_hg_cos, sun_direction  # noqa: F401
from .open_water import (  # noqa: F401
    FIELD_FLIGHTS_PER_PHOTON, FIELD_MAX_BATCHES, FIELD_QUAD, FIELD_SMOOTH_BINS, FIELD_TAU_BELOW, FIELD_TAU_STEP,
    OpenWaterField, RADIANCE_AZIMUTH_EDGES, RADIANCE_BIN_DEG, RADIANCE_ZENITH_EDGES, SOURCE_AZIMUTH_DEG,
    SOURCE_ZENITH_DEG, WINDOW_M, open_water_field
)
from .veil import VEIL_GRID, VEIL_PATHS, VEIL_RANGES_M, VeilTable, multiple_scattering_veil  # noqa: F401
from .spread import (  # noqa: F401
    SPREAD_EDGES_DEG, SPREAD_PHOTONS, SPREAD_RANGES_M, SPREAD_TAU, forward_spread, spread_for
)
from .spots import (  # noqa: F401
    SPOT_BEAM_DEG, SPOT_CUTOFF_DEG, SPOT_OFFSET_M, SPOT_STEPS, SPOT_STRIDE, spot_falloff, spot_irradiance,
    spot_positions, spot_veil
)
from .model import (  # noqa: F401
    BLOCKER_SIGMA, DIRECT_MODELS, InWaterLight, LIGHTS_KEPT, PHOTONS, VEIL_BAND_PIXELS, _building, _light,
    blocker_range, in_water_light, light_for, prefetch_light
)
from .witness import tyler1958_field  # noqa: F401
