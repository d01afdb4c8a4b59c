"""The surface pass's own estimator: light leaving the scene's surface, carried through homogeneous water.

The surface pass renders the scene as an emitter (radiance J = texture x the
light at depth) seen through the water; its veil comes from elsewhere (the
light model's table or a path-traced pass). Mitsuba's ``volpath`` solves this
with next-event estimation towards the emitter at every scattering vertex,
which is the wrong tool here: the emitter is a mesh of ~5 x 10^5 triangles that
fills the view, so each shadow ray picks a random triangle whose direction the
forward-peaked phase function (g ~ 0.9) almost never favours. That is most of
a pair's render time, and it adds noise.

This estimator solves the same radiative transfer equation without NEE:

- per path segment towards the next surface hit at distance T, the light that
  arrives unscattered is added exactly, ``beta * exp(-c T) * J(hit)`` (per
  channel; no sampling: the direct term has no noise at all);
- then a scattering distance is drawn on [0, T) (or [0, inf) when the segment
  leaves the scene) with density ``c_s exp(-c_s t)`` renormalised to the
  interval, c_s the smallest band's c, so the per-channel weights
  ``b exp(-c t) / pdf(t)`` stay bounded (no fireflies);
- a new direction is drawn from the Henyey-Greenstein phase function exactly
  (weight 1), and the walk goes on, up to ``max_depth`` (volpath's meaning: a
  path of k scatterings has k + 1 vertices after the camera's), with Russian
  roulette on low throughput from depth ``rr_depth`` (:data:`RR_DEPTH`,
  :data:`RR_THRESHOLD`).

Its expectation is volpath's on the same scene (the test suite compares the
two); the emitter mesh must carry the scene's only emitter (``area``) and a black BSDF, as
:func:`aquastereo.render.mitsuba_render.build_view_scenes` builds it.

It is not a Mitsuba integrator: written as one (a ``mi.SamplingIntegrator``
subclass in Python, registered or not) it made later, unrelated ``volpath``
renders in the same process segfault about one time in three (Mitsuba 3.9.1,
drjit 1.5, llvm_ad_rgb). Written as below it needs one precaution, taken by
:func:`aquastereo.render.mitsuba_render.render_surface_pass`: the scene is
kept alive until the next one replaces it. It generates the camera rays itself (the
``perspective`` sensor's pinhole with a box pixel filter: uniform positions
in each pixel), and uses Mitsuba only to intersect the loaded scene and
evaluate the emitter; one drjit kernel per render. Only vectorised variants
(LLVM, CUDA) run it: in ``scalar_rgb`` it would run Python per ray, so there
the pass stays on volpath.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


#: Russian roulette: from this path depth on, a path whose throughput (largest band) is below
#: :data:`RR_THRESHOLD` goes on with probability throughput / threshold, its weight raised to the
#: threshold; paths above it go on untouched (up to ``max_depth``). Measured at 16 spp against a
#: 256-spp render of the same estimator (2 cores), over volpath's default (roulette from depth 5 with
#: probability min(throughput, 0.95)): IB at 384 x 736, 3.7 -> 2.9 s a view at 6.2 -> 6.6 % raw error;
#: II, raw error 22 -> 20 % for about the same time per unit of error (1 / (s x MSE) 4.3 -> 4.0 at
#: 384 x 736, 31 -> 40 at 192 x 368); 3C at 192 x 368, 46 -> 38 % at 1.3x the time (4.7 -> 5.1): the
#: old roulette cut turbid water's long, heavy paths short, and spent clear water's time on light ones.
RR_DEPTH = 2
RR_THRESHOLD = 0.25


@dataclass
class SurfaceLight:
    """One view's surface pass (``radiance``, H x W x 3) and, when asked, what its camera rays met first.

    ``range_m`` (H x W, NaN where no sample met the scene), ``coverage`` (the
    share of samples that met the scene, 0 .. 1) and ``uv`` (H x W x 2, the
    scene's mean texture coordinate, NaN where none): the range / coverage /
    texture-coordinate pass, from the same box-filtered camera rays.
    """

    radiance: np.ndarray
    range_m: np.ndarray | None = None
    coverage: np.ndarray | None = None
    uv: np.ndarray | None = None
    #: with ``split_u``: the share of samples whose first hit has ``u > 0.5`` (the second image of a
    #: two-image texture atlas: the right-view patch of :func:`aquastereo.render.mesh.right_view_patch`)
    second_share: np.ndarray | None = None
    #: with ``split_u``: the mean range of the samples whose first hit has ``u <= 0.5`` (NaN where none)
    first_range_m: np.ndarray | None = None


def render_surface_light(scene, origin_x: float, fx: float, fy: float, cx: float, cy: float, height: int, width: int,
                         spp: int, seed: int, c: Sequence[float], b: Sequence[float], g: float,
                         max_depth: int = 16, rr_depth: int = RR_DEPTH, rr_threshold: float = RR_THRESHOLD,
                         first_hits: bool = False, split_u: bool = False) -> SurfaceLight:
    """The surface pass of one view from a loaded Mitsuba scene (see :class:`SurfaceLight`).

    The camera sits at ``(origin_x, 0, 0)`` looking along +z (x right, y down),
    pinhole ``fx, fy, cx, cy`` (pixel centres at integer coordinates). ``c`` and
    ``b`` are the water's attenuation and scattering per band (1/m), ``g`` the
    HG asymmetry; ``max_depth`` as volpath's (-1: unbounded). ``first_hits``:
    also return the range, coverage and texture coordinates of the camera
    rays' first hits on the emitting scene (the other shapes, e.g. a sea
    surface, do not count as covered).
    """
    return _render(scene, float(origin_x), float(fx), float(fy), float(cx), float(cy), int(height), int(width),
                   int(spp), int(seed), [float(v) for v in c], [float(v) for v in b], float(g),
                   int(max_depth) if max_depth >= 0 else 2**31 - 1, int(rr_depth), float(rr_threshold),
                   bool(first_hits), bool(split_u))


def _render(scene, origin_x, fx, fy, cx, cy, height, width, spp, seed, c, b, g, depth_limit, rr_depth, rr_threshold,
            first_hits, split_u=False):
    import drjit as dr
    import mitsuba as mi

    if not scene.emitters():  # nothing glows: the pass is black, and nothing is covered
        black = SurfaceLight(np.zeros((height, width, 3), np.float32))
        if first_hits:
            black.range_m = np.full((height, width), np.nan, np.float32)
            black.coverage = np.zeros((height, width), np.float32)
            black.uv = np.full((height, width, 2), np.nan, np.float32)
            black.second_share = np.zeros((height, width), np.float32) if split_u else None
        return black
    emitter = scene.emitters()[0]
    n = height * width * spp
    index = dr.arange(mi.UInt32, n)
    pixel = index // spp  # a pixel's samples side by side: coherent rays, and summed per pixel in the kernel
    # each sample's own stream, its state hashed from (seed, index) as Mitsuba's independent sampler does:
    # PCG32 streams that share a state are correlated, and neighbouring indices are one pixel's samples
    rng = mi.PCG32(size=n, initstate=mi.sample_tea_64(mi.UInt32(seed), index), initseq=mi.UInt64(index))
    # box filter: a uniform position inside the pixel; pixel (row, col) is centred on image coordinates (col, row)
    x = mi.Float(pixel % width) - 0.5 + rng.next_float32()
    y = mi.Float(pixel // width) - 0.5 + rng.next_float32()
    d = dr.normalize(mi.Vector3f((x - cx) / fx, (y - cy) / fy, 1.0))
    ray = mi.Ray3f(mi.Point3f(origin_x, 0.0, 0.0), d)
    radiance, first = _walk(scene, emitter, ray, rng, mi.Color3f(c), mi.Color3f(b), max(min(c), 1e-6), g,
                            depth_limit, rr_depth, rr_threshold)
    # per-pixel sums (each channel a full-width array: block_sum leaves literals unsummed)
    sums = [dr.block_sum(radiance[k], spp) for k in range(3)]
    if first_hits:
        glows, t, uv = first
        sums += [dr.block_sum(glows, spp), dr.block_sum(t, spp), dr.block_sum(uv[0], spp), dr.block_sum(uv[1], spp)]
        if split_u:
            second = uv[0] > 0.5
            sums += [dr.block_sum(dr.select(second, glows, 0.0), spp), dr.block_sum(dr.select(second, t, 0.0), spp)]
    dr.eval(*sums)
    planes = [np.array(a, dtype=np.float64).reshape(height, width) for a in sums]
    result = SurfaceLight((np.stack(planes[:3], axis=2) / spp).astype(np.float32))
    if first_hits:
        hits = planes[3]
        per_hit = np.where(hits > 0, 1.0 / np.maximum(hits, 1), np.nan)
        result.range_m = (planes[4] * per_hit).astype(np.float32)
        result.coverage = (hits / spp).astype(np.float32)
        result.uv = (np.stack(planes[5:7], axis=2) * per_hit[..., None]).astype(np.float32)
        if split_u:
            result.second_share = (planes[7] / spp).astype(np.float32)
            first_hits_n = hits - planes[7]
            with np.errstate(invalid="ignore", divide="ignore"):
                result.first_range_m = np.where(first_hits_n > 0.5, (planes[4] - planes[8]) / first_hits_n,
                                                np.nan).astype(np.float32)
    return result


def _walk(scene, emitter, ray, rng, sigma_t, sigma_s, c_s, g, depth_limit, rr_depth, rr_threshold):
    """One symbolic loop over every path: exact unscattered light per segment, forced scattering, HG.

    The camera rays' first intersection is made before the loop, so that
    what they meet (emitting or not, distance, texture coordinates) comes
    back too: ``(radiance, (glows, t, uv))``.
    """
    import drjit as dr
    import mitsuba as mi

    def step(ray, result, beta, depth, active, rng):
        return shade(scene.ray_intersect(ray, active), ray, result, beta, depth, active, rng)

    def shade(si, ray, result, beta, depth, active, rng):
        hit = active & si.is_valid()
        # the segment ends at any surface: the scene (the emitter, black) or the sea surface, if any
        # (light crossing it leaves the water for good); only the scene emits
        glows = hit & (si.emitter(scene, hit) != None)  # noqa: E711 - a pointer array, compared per lane
        emitted = emitter.eval(si, glows)  # one emitter: a direct call, no virtual dispatch
        result = dr.select(glows, result + beta * dr.exp(-sigma_t * si.t) * emitted, result)
        depth = depth + 1
        active = active & (depth < depth_limit) & (dr.max(beta) > 0.0)
        # a scattering distance on [0, T): the segment up to the next surface (or to infinity)
        span = dr.select(hit, 1.0 - dr.exp(-c_s * si.t), 1.0)
        t = -dr.log(1.0 - rng.next_float32() * span) / c_s
        pdf = c_s * dr.exp(-c_s * t) / span
        beta = beta * sigma_s * dr.exp(-sigma_t * t) / pdf
        # a Henyey-Greenstein direction about the current one
        u1, u2 = rng.next_float32(), rng.next_float32()
        if abs(g) > 1e-3:
            k = (1.0 - g * g) / (1.0 - g + 2.0 * g * u1)
            cos_t = dr.clip((1.0 + g * g - k * k) / (2.0 * g), -1.0, 1.0)
        else:
            cos_t = 1.0 - 2.0 * u1
        sin_t = dr.safe_sqrt(1.0 - cos_t * cos_t)
        s, co = dr.sincos(dr.two_pi * u2)
        wo = mi.Frame3f(ray.d).to_world(mi.Vector3f(sin_t * co, sin_t * s, cos_t))
        ray = mi.Ray3f(ray(t), wo)
        # Russian roulette on low throughput (RR_DEPTH, RR_THRESHOLD)
        q = dr.minimum(dr.max(beta) / rr_threshold, 1.0)
        roulette = active & (depth >= rr_depth) & (q < 1.0)
        active = active & (~roulette | (rng.next_float32() < q))
        beta = dr.select(roulette, beta / q, beta)
        return ray, result, beta, depth, active, rng

    si = scene.ray_intersect(ray)
    glows = si.is_valid() & (si.emitter(scene, si.is_valid()) != None)  # noqa: E711
    first = (dr.select(glows, mi.Float(1.0), mi.Float(0.0)), dr.select(glows, si.t, mi.Float(0.0)),
             dr.select(glows, si.uv, mi.Point2f(0.0)))
    state = shade(si, ray, mi.Color3f(0.0), mi.Color3f(1.0), mi.UInt32(0), mi.Bool(True), rng)
    state = dr.while_loop(state, lambda ray, result, beta, depth, active, rng: active, step)
    result = state[1]
    dr.eval(result, first)
    dr.sync_thread()  # finished before the caller may let the scene go
    return result, first


def vectorised_variant() -> bool:
    """Whether the active Mitsuba variant runs this as one kernel (LLVM, CUDA)."""
    import mitsuba as mi

    return not mi.variant().startswith("scalar")
