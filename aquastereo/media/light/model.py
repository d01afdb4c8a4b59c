"""The light model of one condition (:class:`InWaterLight`): built once per condition, cached, shared by
both renderers."""

from __future__ import annotations

import math
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import torch

from aquastereo.errors import InputError
from aquastereo.media.condition import WaterCondition
from aquastereo.media.optics import WaterOptics
from .common import _like, _path_integral, _seed_of, _spectral_lookup, _tensors, one_cpu_thread
from .open_water import open_water_field
from .phase import hg_phase, sun_direction
from .spread import SPREAD_EDGES_DEG, SPREAD_PHOTONS, SPREAD_RANGES_M, spread_for
from .veil import VEIL_GRID, VEIL_PATHS, VEIL_RANGES_M, VeilTable, multiple_scattering_veil, scene_extent


#: Photons per band of the open-water walk, and of the (cached, unit-attenuation) forward-spread walk.
PHOTONS = 1 << 16


DIRECT_MODELS = ("forward", "beam")


#: :meth:`InWaterLight.veil` works on images in row bands of about this many pixels.
VEIL_BAND_PIXELS = 1 << 19


@dataclass(frozen=True, eq=False)
class InWaterLight:
    """The light field's summary for one condition, per band (R, G, B), in image radiance units.

    Image units: a white Lambertian target under the surface daylight has
    radiance 1 (so the downwelling irradiance there is pi).

    Spectral along the ray: the walks run per band; the forward spread
    (``spread_before``) and the veil carry the optics' spectral factors
    (:meth:`aquastereo.media.optics.WaterOptics.spectral_factor`), the spread
    per source range, the veil per ray range; :meth:`beam_transmission` is the
    unscattered light's ``exp(-c r)`` times the direct factor.
    """

    depth_m: float
    sun_zenith_deg: float
    g: float
    c: np.ndarray                 # (3,) 1/m
    b: np.ndarray                 # (3,) 1/m
    surface_irradiance: np.ndarray  # (3,) F: horizontal irradiance just below the surface
    ed_at_camera: np.ndarray      # (3,) E_d at the camera = pi * sun_at_depth
    ed_ratio: np.ndarray          # (3,) E_d(depth) / E_d(0) from the RTE
    diffuse_share: np.ndarray     # (3,) scattered share of E_d at the camera
    spread_before: np.ndarray     # (R, R, n_bins, 3) [j, k]: of plane j's spread, first scattered nearer than plane k
    fields: tuple                 # per band OpenWaterField (unit surface irradiance)
    photons: int
    paths: int
    seed: int
    # log of the optics' spectral factors per SPECTRAL_RANGES_M (+ a row for open water), or None (1)
    spectral_direct: np.ndarray | None = None
    spectral_veil: np.ndarray | None = None
    _tables: dict = field(default_factory=dict, repr=False)

    @property
    def spread(self) -> np.ndarray:
        """The forward-scattering spread of each plane, whole (len(SPREAD_RANGES_M), n_bins, 3): ``spread_before[j, j]``."""
        j = np.arange(self.spread_before.shape[0])
        return self.spread_before[j, j]

    @property
    def sun_direction(self) -> np.ndarray:
        return sun_direction(self.sun_zenith_deg)

    @property
    def beam_irradiance(self) -> np.ndarray:
        """Irradiance of the sun's beam just below the surface, on a plane normal to it (3,)."""
        return self.surface_irradiance / float(self.sun_direction[1])

    @property
    def albedo(self) -> np.ndarray:
        return np.divide(self.b, self.c, out=np.zeros(3), where=self.c > 0)

    # -- the veil -------------------------------------------------------------------------------

    def veil_table(self, tan_x_max: float, tan_y_min: float, tan_y_max: float, margin: float = 0.0) -> VeilTable:
        """The multiple-scattering veil over a block of view directions (cached; seeded by the block).

        The scene the table assumes is the block itself (a surface lifted from the picture ends with
        it) or, with ``margin > 0``, the block widened to the horizon (:func:`.veil.scene_extent`).
        """
        # The block is kept as given, to a thousandth.
        q = 1e-3
        key = (round(max(tan_x_max, 0.0) / q) * q, round(tan_y_min / q) * q, round(tan_y_max / q) * q)
        extent = scene_extent(*key, margin)
        if (key, extent) not in self._tables:
            nx = VEIL_GRID[0] if key[0] > 0 else 1
            ny = VEIL_GRID[1] if key[2] > key[1] else 1
            tan_x = np.linspace(0.0, key[0], nx)
            tan_y = np.linspace(key[1], key[2], ny)
            grid = np.stack(np.broadcast_arrays(tan_x[None, :], tan_y[:, None], np.ones((1, 1))), axis=-1)
            grid = grid / np.linalg.norm(grid, axis=-1, keepdims=True)
            values = np.zeros((ny, nx, len(VEIL_RANGES_M) + 1, 3))
            for band in range(3):  # each band its own stream, the same in every condition
                rng = np.random.default_rng([self.seed, band, *(int(round(k / q)) + 100_000 for k in key)])
                ms = multiple_scattering_veil(grid.reshape(-1, 3), VEIL_RANGES_M, self.paths, rng,
                                              self.fields[band], extent)
                values[..., band] = ms.reshape(ny, nx, -1) * self.surface_irradiance[band]
            self._tables[key, extent] = VeilTable(tan_x, tan_y, np.concatenate([VEIL_RANGES_M, [np.inf]]), values)
        return self._tables[key, extent]

    def table_for(self, dirs: np.ndarray | torch.Tensor, margin: float = 0.0) -> VeilTable:
        """The veil table covering the view directions ``dirs`` (..., 3), all looking forward (z > 0).

        The block of directions is also taken as the extent of the scene
        (a surface lifted from the picture ends with it; with ``margin > 0``
        the scene goes on past it to the horizon): ask with a whole view's
        rays, not one.
        """
        if not bool((dirs[..., 2] > 1e-6).all()):
            raise InputError("the veil is tabulated for forward-looking cameras (every ray with z > 0)")
        tx = abs(dirs[..., 0]) / dirs[..., 2]
        ty = dirs[..., 1] / dirs[..., 2]
        return self.veil_table(float(tx.max()), float(ty.min()), float(ty.max()), margin)

    def single_scattering(self, dirs: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """The sun's beam scattered once into each view ray, exactly, (..., 3) (NumPy; see :meth:`veil_tensor`).

        A ray that ends on a surface is taken to end on a plane normal to it
        (as the table's rays do): when the sun lies on that plane's far side
        the plane shadows the beam along the ray.
        """
        with one_cpu_thread():
            return self._single_scattering(*_tensors(dirs, ranges)).numpy()

    def _single_scattering(self, dirs: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        closed = torch.isfinite(r) & (r >= 0)
        r = torch.where(closed, r, torch.inf)
        vy = dirs[..., 1]
        t_surf = torch.where(vy < 0, self.depth_m / (-vy).clamp(min=1e-12), torch.inf)
        c = _like(self.c, dirs)
        mu_s = float(self.sun_direction[1])
        cos = dirs @ _like(-self.sun_direction, dirs)
        j_ss = _like(self.b * self.beam_irradiance * np.exp(-self.c * self.depth_m / mu_s), dirs) * \
            hg_phase(cos, self.g)[..., None]
        path = _path_integral(c * (1.0 + vy[..., None] / mu_s), torch.minimum(r, t_surf)[..., None])
        return torch.where((closed & (cos > 0.0))[..., None], 0.0, j_ss * path)

    def veil_parts(self, dirs: np.ndarray, ranges: np.ndarray, blocker_ranges: np.ndarray | None = None,
                   table: VeilTable | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Single- and multiple-scattering path radiance along view rays, each (..., 3) (NumPy, float64).

        Args:
            dirs: (..., 3) unit view directions, camera frame, looking forward (z > 0).
            ranges: (...) range to the surface the ray meets, m (inf or NaN: open water).
            blocker_ranges: (...) range, along the same ray, of the scene that
                shades the water around the ray's end (>= ``ranges``; default:
                the ray's own surface). A near object before a far wall shades
                less of the water in front of it than a wall at its own range.

        With the table's veil ``V(R)`` in front of a scene at range ``R``, and
        the shading of the source depending only on the distance to it, the
        veil of a ray ending at ``r`` before a scene at ``R >= r`` is
        ``V(R) - exp(-c r) V(R - r)``.

        ``table``: the multiple-scattering table to read (default: :meth:`table_for` these ``dirs``).
        """
        dirs_t, r_t, blocker_t = _tensors(dirs, ranges, blocker_ranges)
        table = table if table is not None else self.table_for(dirs)
        with one_cpu_thread():
            ss, ms = self._veil_parts(dirs_t, r_t, blocker_t, table)
        return ss.numpy(), ms.numpy()

    def _veil_parts(self, dirs: torch.Tensor, r: torch.Tensor, blocker: torch.Tensor | None,
                    table: VeilTable) -> tuple[torch.Tensor, torch.Tensor]:
        ss, ms = self._band_veil_parts(dirs, r, blocker, table)
        if self.spectral_veil is None:
            return ss, ms
        f = _spectral_lookup(self.spectral_veil, r)
        return ss * f, ms * f

    def _band_veil_parts(self, dirs: torch.Tensor, r: torch.Tensor, blocker: torch.Tensor | None,
                         table: VeilTable) -> tuple[torch.Tensor, torch.Tensor]:
        ss = self._single_scattering(dirs, r)
        if blocker is None:
            return ss, table.lookup(dirs, r)[0]
        closed = torch.isfinite(r)
        r0 = torch.where(closed, r, 0.0)
        big = torch.maximum(blocker, torch.where(closed, r, torch.inf))
        rest = torch.where(closed, big - r0, torch.inf)
        rest = torch.where(torch.isfinite(rest), rest, torch.inf)
        v_big, v_rest = table.lookup(dirs, big, torch.where(closed, rest, 0.0))
        ms = v_big - torch.where(closed[..., None], torch.exp(-_like(self.c, dirs) * r0[..., None]) * v_rest, 0.0)
        return ss, ms.clamp(min=0.0)

    def veil(self, dirs: np.ndarray, ranges: np.ndarray, blocker_ranges: np.ndarray | None = None,
             margin: float = 0.0) -> np.ndarray:
        """Path radiance (the veil) along view rays, (..., 3), image units (NumPy, float64; see :meth:`veil_parts`)."""
        with one_cpu_thread():
            return self.veil_tensor(*_tensors(dirs, ranges, blocker_ranges), margin=margin).numpy()

    def veil_tensor(self, dirs: torch.Tensor, ranges: torch.Tensor,
                    blocker_ranges: torch.Tensor | None = None, margin: float = 0.0) -> torch.Tensor:
        """:meth:`veil` on tensors, in their dtype and on their device.

        An image (H x W x 3 ``dirs``) is evaluated in row bands of about
        :data:`VEIL_BAND_PIXELS` pixels, all reading the whole view's table,
        so that the temporaries scale with the band, not the image. ``margin > 0``: the scene goes on past
        the view (:meth:`table_for`).
        """
        table = self.table_for(dirs, margin)
        if dirs.ndim != 3 or dirs.shape[0] * dirs.shape[1] <= VEIL_BAND_PIXELS:
            ss, ms = self._veil_parts(dirs, ranges, blocker_ranges, table)
            return ss + ms
        out = torch.empty(dirs.shape, dtype=dirs.dtype, device=dirs.device)
        rows = max(1, VEIL_BAND_PIXELS // dirs.shape[1])
        for y in range(0, dirs.shape[0], rows):
            band = slice(y, y + rows)
            ss, ms = self._veil_parts(dirs[band], ranges[band], None if blocker_ranges is None else blocker_ranges[band],
                                      table)
            out[band] = ss + ms
        return out

    def b_inf(self, dirs: np.ndarray) -> np.ndarray:
        """The veil at infinite range per view direction (open water), (..., 3)."""
        dirs = np.asarray(dirs, dtype=np.float64)
        return self.veil(dirs, np.full(dirs.shape[:-1], np.inf))

    # -- the direct signal --------------------------------------------------------------------

    def direct_transmission(self, ranges: np.ndarray, model: str = "forward") -> np.ndarray:
        """Share of a surface's radiance reaching the camera over ``ranges`` (...,) -> (..., 3).

        "beam": exp(-c r) (times the spectral factor). "forward": that plus all the forward-scattered
        light of a uniform surface filling the view (the spread summed).
        """
        r = np.asarray(ranges, dtype=np.float64)
        with one_cpu_thread():
            beam = self.beam_transmission(torch.as_tensor(r)).numpy()
        if model == "beam":
            return beam
        if model != "forward":
            raise InputError(f"direct model must be one of {', '.join(DIRECT_MODELS)}, got {model!r}")
        total = self.spread.sum(axis=1)  # (R, 3)
        scattered = np.stack([np.interp(r, SPREAD_RANGES_M, total[:, k]) for k in range(3)], axis=-1)
        return beam + scattered

    def beam_transmission(self, ranges: torch.Tensor) -> torch.Tensor:
        """The unscattered share of a surface's light over ``ranges`` (...,) -> (..., 3): ``exp(-c r)``
        per band times the spectral direct factor; in the ranges' dtype and on their device."""
        beam = torch.exp(-_like(self.c, ranges) * ranges[..., None])
        if self.spectral_direct is None:
            return beam
        return beam * _spectral_lookup(self.spectral_direct, ranges)

    def effective_beta_d(self, range_m: float = 1.0) -> np.ndarray:
        """-ln(T_forward(r)) / r per band (1/m)."""
        return -np.log(self.direct_transmission(np.array(range_m))) / range_m

    def to_record(self) -> dict[str, Any]:
        """What a sample records of the light model (JSON-ready)."""
        horizontal = np.array([0.0, 0.0, 1.0])
        lst = lambda a: [float(x) for x in np.asarray(a).reshape(-1)]  # noqa: E731
        return {
            "model": "plane-parallel RTE: exact single scattering + backward Monte Carlo multiple scattering (media.light)",
            "surface_depth_m": float(self.depth_m),
            "sun_zenith_deg": float(self.sun_zenith_deg),
            "surface_irradiance": lst(self.surface_irradiance),
            "ed_at_camera": lst(self.ed_at_camera),
            "ed_ratio_rte": lst(self.ed_ratio),
            "kd_rte": lst(-np.log(self.ed_ratio) / self.depth_m) if self.depth_m > 0 else None,
            "diffuse_share": lst(self.diffuse_share),
            "b_inf_horizontal": lst(self.b_inf(horizontal)),
            "beta_d_forward_1m": lst(self.effective_beta_d(1.0)),
            "photons": int(self.photons),
            "veil_paths": int(self.paths),
            "seed": int(self.seed),
            "spectral": ("range-dependent band factors from the spectral integral (media.seathru.spectral_factors)"
                         if self.spectral_veil is not None else None),
        }


#: The scene that shades the water around a ray's end is taken at the larger of the ray's own range
#: and the range map smoothed with a Gaussian of this share of the image width.
BLOCKER_SIGMA = 0.1


def blocker_range(rng: np.ndarray) -> np.ndarray:
    """Per pixel, the range of the scene that shades the water near the ray's end (H x W, m).

    A near object in front of a far wall shades the water in front of it as
    the wall does, not as a wall at its own range would; the smoothed range
    map (non-finite: open water, kept as such) stands for the wall.
    """
    from scipy.ndimage import gaussian_filter

    r = np.asarray(rng, dtype=np.float64)
    finite = np.isfinite(r)
    if not finite.any():
        return r
    # A smooth field: filtered at reduced resolution, then taken back up (nearest).
    f = max(1, int(r.shape[1] // 96))
    h, w = r.shape
    sub = (slice(None, None, f), slice(None, None, f))
    sigma = BLOCKER_SIGMA * w / f
    num = gaussian_filter(np.where(finite, r, 0.0)[sub], sigma, mode="nearest")
    den = gaussian_filter(finite.astype(float)[sub], sigma, mode="nearest")
    small = np.divide(num, den, out=np.full_like(num, np.inf), where=den > 1e-6)
    smooth = np.repeat(np.repeat(small, f, axis=0), f, axis=1)[:h, :w]
    return np.where(finite, np.maximum(smooth, r), np.inf)


#: Light models kept per process (3.6-7.7 MB each with their veil tables): with random conditions every
#: sample has its own, so only the recent ones (a sweep's values of one sample) are worth keeping.
LIGHTS_KEPT = 32


@lru_cache(maxsize=LIGHTS_KEPT)
def _light(optics: WaterOptics, depth_m: float, sun_zenith_deg: float, photons: int, paths: int) -> InWaterLight:
    c = np.asarray(optics.c, dtype=np.float64)
    b = np.asarray(optics.b, dtype=np.float64)
    albedo = np.asarray(optics.albedo, dtype=np.float64)
    # Common random numbers: every condition draws the same streams (one per band), so a small change of
    # the water changes the light model by that change, not by a new Monte Carlo draw.
    seed = _seed_of("common", photons, paths)
    sun = sun_direction(sun_zenith_deg)
    ed = np.zeros(3)
    ed_diffuse = np.zeros(3)
    n_r, n_bins = len(SPREAD_RANGES_M), len(SPREAD_EDGES_DEG) - 1
    before = np.zeros((n_r, n_r, n_bins, 3))
    fields = []
    # The bands' spreads (each walk seeded by its own albedo) in a second thread while the open-water
    # fields draw from the condition's stream in this one: NumPy lets go of the GIL in its loops.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="aquastereo-spread") as pool:
        spreads = [pool.submit(spread_for, c[band], albedo[band], optics.g, SPREAD_PHOTONS) for band in range(3)]
        for band in range(3):
            ed[band], ed_diffuse[band], field_ = open_water_field(c[band], albedo[band], optics.g, sun, depth_m,
                                                                  photons, np.random.default_rng([seed, band]))
            fields.append(field_)
        for band in range(3):
            before[..., band] = spreads[band].result()
    spectral_direct = spectral_veil = None
    if optics.spectral is not None:  # the spread of each source range, by the spectral factor of that range
        before *= optics.spectral_factor("scattered", SPREAD_RANGES_M)[:, None, None, :]
        tables = dict(optics.spectral)
        spectral_veil = np.log(np.asarray(tables["veil"], dtype=np.float64))
        spectral_direct = np.log(np.vstack([np.asarray(tables["direct"], dtype=np.float64), np.ones((1, 3))]))
    ed_cam = math.pi * np.asarray(optics.sun_at_depth, dtype=np.float64)
    scale = np.divide(ed_cam, ed, out=np.zeros(3), where=ed > 0)  # F, the irradiance just below the surface
    return InWaterLight(
        depth_m=float(depth_m), sun_zenith_deg=float(sun_zenith_deg), g=float(optics.g), c=c, b=b,
        surface_irradiance=scale, ed_at_camera=ed_cam, ed_ratio=ed,
        diffuse_share=np.divide(ed_diffuse, ed, out=np.zeros(3), where=ed > 0),
        spread_before=before, photons=photons, paths=paths, seed=seed,
        fields=tuple(fields), spectral_direct=spectral_direct, spectral_veil=spectral_veil,
    )


def light_for(optics: WaterOptics, depth_m: float, sun_zenith_deg: float, photons: int = PHOTONS,
              paths: int = VEIL_PATHS) -> InWaterLight:
    """The :class:`InWaterLight` of band optics with the camera ``depth_m`` below the surface (cached, seeded)."""
    if depth_m < 0:
        raise InputError(f"depth_m must be >= 0, got {depth_m}")
    if not 0.0 <= sun_zenith_deg < 90.0:
        raise InputError(f"sun zenith must be in [0, 90) degrees, got {sun_zenith_deg}")
    if not -1.0 < optics.g < 1.0:
        raise InputError(f"g must lie in (-1, 1), got {optics.g}")
    key = (optics, float(depth_m), float(sun_zenith_deg), int(photons), int(paths))
    with _building_lock:  # one build per condition: a caller that finds it under way waits for it
        pending = _building.get(key)
        if pending is None:
            pending = _building[key] = Future()
            owner = True
        else:
            owner = False
    if owner:
        try:
            pending.set_result(_light(*key))
        except BaseException as exc:  # the caller and anyone waiting get the same error
            pending.set_exception(exc)
        finally:
            with _building_lock:
                del _building[key]
    return pending.result()


_building: dict[tuple, Future] = {}


_building_lock = threading.Lock()


def prefetch_light(optics: WaterOptics, depth_m: float, sun_zenith_deg: float) -> threading.Thread:
    """Start building the light model of a condition in a background thread (daemon) and return it.

    :func:`light_for` for the same condition then takes the finished model,
    or waits for the build under way. The model is the same as when built in
    the caller's thread (it depends only on the condition). A build that fails
    is left for the caller's own :func:`light_for` to report.
    """
    def build():
        try:
            light_for(optics, depth_m, sun_zenith_deg)
        except Exception:  # noqa: BLE001 - reported when the sample itself asks for it
            pass

    thread = threading.Thread(target=build, name="aquastereo-light-prefetch", daemon=True)
    thread.start()
    return thread


def in_water_light(cond: WaterCondition, optics: WaterOptics | None = None, photons: int = PHOTONS,
                   paths: int = VEIL_PATHS) -> InWaterLight:
    """The :class:`InWaterLight` of a condition (cached; deterministic in the condition)."""
    if optics is None:
        from aquastereo.media.resolve import resolve_optics

        optics = resolve_optics(cond)
    return light_for(optics, cond.depth_m, cond.sun_zenith_deg, photons, paths)
