"""Procedural scenes with exact disparity: textured terrain, slanted planes and boxes.

Both views are ray-cast analytically through the same 3D scene, and surfaces
carry a solid (3D) texture evaluated at the hit point, so the right view is
the left's geometry seen from ``baseline`` to the right, exactly. Disparity
is ``fx * b / z`` at each left pixel centre. Everything is seeded from
``(seed, index)``.

Speed. A seed gives the same bytes as the plain per-ray algorithm
(march every downward ray on the whole grid, bisect, texture every hit), but
work that cannot change a result is skipped and the rest is vectorised:

- boxes and plates are tested only against the rays inside the bounding
  rectangle of their projected corners, and the back wall skips its
  in-rectangle test when no hit can reach its edges;
- the terrain march evaluates a ray only on the steps where its height is in
  the terrain's height band (while higher than the terrain can reach, a ray is
  surely above the ground; once lower than its lowest, surely under it), and
  only until it passes a nearer surface;
- the bisection evaluates a midpoint only where its sign does not follow from
  the chord through two evaluated points and a bound on the terrain's curvature;
- with Dr.Jit's LLVM backend (a dependency, through Mitsuba), the terrain's
  march and bisection and the texture run as fused kernels (see
  :class:`_Kernels` for why they give the same bytes); without it, or in a
  process forked from one that loaded Dr.Jit, numpy does it all, with the same bytes.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..io.images import linear_to_srgb8
from ..sample import Calibration, StereoSample
from .base import Source

#: Each pair's baseline (m) is drawn log-uniformly from this interval: with scenes 1.5-16 m away and
#: fx = 0.9 W, disparities from about 0.0015 W to 0.7 W (median about 0.025 W).
BASELINE_RANGE_M = (0.025, 1.2)

# The terrain march: a geometric grid of ray distances, then bisection of the first bracket.
_MARCH_T = np.geomspace(0.3, 60.0, 64)
_BISECT_STEPS = 24
_CHUNK = 1 << 14  # points per numpy texture chunk: the temporaries stay in the CPU cache

# Lattice hash constants (per axis, seed, and the mixing round).
_HX, _HY, _HZ, _HS, _HM = 73856093, 19349663, 83492791, 2654435761, 1274126177

# Dr.Jit kernels: used when a view has at least this many rays (below, numpy is as quick as the
# kernels' start-up). Tests switch them off to check that both paths give the same bytes.
USE_KERNELS = True
KERNEL_MIN_RAYS = 20000
# A scene of at least this many rays per view hands the memory its kernels used back when it is done
# (Dr.Jit keeps freed blocks for reuse: about 0.7 GB after a 4000 x 3000 scene); smaller ones keep it.
KERNEL_RELEASE_RAYS = 1 << 21
# A sign of y - terrain height is taken as certain only where the value is further than this from
# zero: the kernels' sin/cos and the C library's agree to an ulp on the same arguments, and the
# rounding of the terrain's sum is ~1e-15 m, so evaluations differ by < 1e-13 m (measured: 4e-15).
_SIGN_TOL = 1e-11


@dataclass(frozen=True)
class _Box:
    center: np.ndarray  # 3
    half: np.ndarray  # 3
    yaw: float


@dataclass(frozen=True)
class _Plane:
    point: np.ndarray
    normal: np.ndarray
    u_axis: np.ndarray
    v_axis: np.ndarray
    half_u: float
    half_v: float


def _value_noise_xyz(px: np.ndarray, py: np.ndarray, pz: np.ndarray, seed: int) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] at points (px, py, pz), from hashed lattice values.

    The lattice value at integer ``(ix, iy, iz)`` is ``((m ^ (m >> 16)) & 0xFFFF) / 65535`` with
    ``m = (n ^ (n >> 13)) * HM`` and ``n = ix*HX ^ iy*HY ^ iz*HZ ^ seed*HS`` (int64, wrapping);
    the noise is the blend ``sum(((wx * wy) * wz) * value)`` of a cell's eight corners with
    smoothstep weights, summed in the order of the corner offsets (x, then y, then z).
    ``(i + 1) * H == i * H + H`` in wrapping int64, so each axis's two products are made once.
    """
    n = len(px)
    weights, keys = [], []
    for c, mult in ((px, _HX), (py, _HY), (pz, _HZ)):
        floor = np.floor(c)
        f = c - floor
        w1 = f * f * (3.0 - 2.0 * f)
        weights.append((1 - w1, w1))
        k0 = floor.astype(np.int64)
        k0 *= mult
        keys.append((k0, k0 + mult))
    salt = np.int64(seed) * _HS
    kz = [keys[2][0] ^ salt, keys[2][1] ^ salt]
    out = np.empty(n)
    term = np.empty(n)
    hv = np.empty(n, dtype=np.int64)
    sh = np.empty(n, dtype=np.int64)
    first = True
    for dx in (0, 1):
        for dy in (0, 1):
            kxy = keys[0][dx] ^ keys[1][dy]
            wxy = weights[0][dx] * weights[1][dy]
            for dz in (0, 1):
                np.bitwise_xor(kxy, kz[dz], out=hv)
                np.right_shift(hv, 13, out=sh)
                hv ^= sh
                hv *= _HM
                np.right_shift(hv, 16, out=sh)
                hv ^= sh
                hv &= 0xFFFF
                np.divide(hv, 65535.0, out=term)
                if first:  # the sum starts from 0.0: 0.0 + v == v
                    np.multiply(wxy, weights[2][dz], out=out)
                    out *= term
                    first = False
                else:
                    w = wxy * weights[2][dz]
                    w *= term
                    out += w
    return out


def _texture(points: np.ndarray, palette: np.ndarray, freq: float, seed: int, stripes: bool) -> np.ndarray:
    """Linear RGB albedo of a solid texture: fractal noise mapped through a 3-colour palette."""
    out = np.empty((len(points), 3))
    for start in range(0, len(points), _CHUNK):
        out[start:start + _CHUNK] = _texture_chunk(points[start:start + _CHUNK], palette, freq, seed, stripes)
    return out


def _texture_chunk(points: np.ndarray, palette: np.ndarray, freq: float, seed: int, stripes: bool) -> np.ndarray:
    q = (points * freq).T  # 3 x N; times 2**octave below is exact (a power of two)
    n = np.zeros(len(points))
    amp, total = 1.0, 0.0
    for octave in range(4):
        s = 2**octave
        n += amp * _value_noise_xyz(q[0] * s, q[1] * s, q[2] * s, seed + octave)
        total += amp
        amp *= 0.5
    n /= total
    if stripes:
        n = 0.5 * n + 0.5 * (0.5 + 0.5 * np.sin(_stripe_phase(points[:, 0], points[:, 2], freq)))
    t = np.clip((n - 0.2) / 0.6, 0, 1)[:, None]
    lo, mid, hi = palette
    rgb = np.where(t < 0.5, lo + (mid - lo) * (t * 2), mid + (hi - mid) * (t * 2 - 1))
    return np.clip(rgb, 0.01, 0.95)


def _stripe_phase(x: np.ndarray, z: np.ndarray, freq) -> np.ndarray:
    return x * freq * 1.5 + z * freq * 0.7


def _box_rotation(box: _Box) -> np.ndarray:
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # world -> box frame


def _box_corners(box: _Box) -> np.ndarray:
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return box.center + (signs * box.half) @ _box_rotation(box)  # rot.T @ q for each corner q


def _plate_corners(pl: _Plane) -> np.ndarray:
    return np.array([pl.point + su * pl.half_u * pl.u_axis + sv * pl.half_v * pl.v_axis
                     for su in (-1, 1) for sv in (-1, 1)])


class ProceduralScene:
    """A random scene: terrain below, a slanted back wall, boxes and floating plates."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.ground_y = rng.uniform(0.8, 1.6)  # metres below the camera (y down)
        self.terrain = [(rng.uniform(0.15, 0.6), rng.uniform(0.2, 1.2), rng.uniform(0, 2 * np.pi),
                         rng.uniform(-1, 1)) for _ in range(4)]
        z_back = rng.uniform(9.0, 16.0)
        tilt = rng.uniform(-0.35, 0.35)
        normal = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
        self.wall = _Plane(np.array([0.0, 0.0, z_back]), normal, np.array([np.cos(tilt), 0, np.sin(tilt)]),
                           np.array([0.0, 1.0, 0.0]), 1e3, 1e3)
        self.boxes = []
        for _ in range(rng.integers(2, 5)):
            z = rng.uniform(2.0, 8.0)
            half = rng.uniform([0.2, 0.2, 0.2], [0.8, 0.9, 0.8])
            x = rng.uniform(-0.5, 0.5) * z * 0.8
            y = self.ground_y - half[1] + rng.uniform(-0.1, 0.3)
            self.boxes.append(_Box(np.array([x, y, z]), half, rng.uniform(-0.8, 0.8)))
        self.plates = []
        for _ in range(rng.integers(1, 4)):
            z = rng.uniform(1.5, 6.0)
            c = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.4, 0.2) * z, z])
            yaw, pitch = rng.uniform(-0.7, 0.7), rng.uniform(-0.4, 0.4)
            n = np.array([np.sin(yaw) * np.cos(pitch), np.sin(pitch), -np.cos(yaw) * np.cos(pitch)])
            u = np.cross([0.0, 1.0, 0.0], n)
            u /= np.linalg.norm(u)
            v = np.cross(n, u)
            self.plates.append(_Plane(c, n, u, v, rng.uniform(0.2, 0.7), rng.uniform(0.2, 0.6)))
        n_obj = 2 + len(self.boxes) + len(self.plates)
        base = rng.uniform(0.05, 0.9, size=(n_obj, 3))
        self.palettes = [np.stack([b * 0.25, b, np.clip(b * 1.3 + 0.1, 0, 1)]) for b in base]
        self.freqs = rng.uniform(1.5, 6.0, size=n_obj)
        self.stripes = rng.random(n_obj) < 0.3
        self.tex_seed = int(rng.integers(0, 2**31 - 1))

    def _terrain_height(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        y = np.full_like(x, self.ground_y)
        for amp, freq, phase, mix in self.terrain:
            y -= amp * 0.3 * np.sin(freq * (x * mix + z) + phase) * np.cos(freq * 0.7 * x - phase)
        return y

    def _terrain_band(self) -> tuple[float, float]:
        """Heights (y) between which the terrain surely lies, with a margin far above rounding."""
        reach = sum(abs(amp * 0.3) for amp, *_ in self.terrain)
        return self.ground_y - reach - 1e-9, self.ground_y + reach + 1e-9

    def _terrain_s(self, origin: np.ndarray, d: np.ndarray, t) -> np.ndarray:
        """Signed height of points ``origin + d * t`` over the terrain (>= 0: at or below the ground)."""
        p = origin + d * (t[:, None] if np.ndim(t) else t)
        return p[:, 1] - self._terrain_height(p[:, 0], p[:, 2])

    def cast(self, origin: np.ndarray, dirs: np.ndarray,
             raster: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hit distance t (along unit-norm-free dirs) and object id per ray; id -1 = miss.

        ``raster = (a, b)`` says that ``dirs`` is the row-major raster ``(a[col], b[row], 1)``
        (both increasing), which lets an object's bounding rectangle pick its rays directly.
        """
        wall = self._wall_t(origin, dirs, raster)
        better = (wall > 1e-6) & (wall < np.inf)
        best_t = np.where(better, wall, np.inf)
        best_id = np.where(better, 1, -1)

        def take(rays, t, obj):
            better = (t > 1e-6) & (t < best_t[rays])
            best_t[rays[better]] = t[better]
            best_id[rays[better]] = obj

        for i, box in enumerate(self.boxes):
            rays = self._rays_towards(_box_corners(box), origin, dirs, raster)
            if rays.size:
                take(rays, self._box_t(box, origin, dirs[rays]), 2 + i)
        for i, plate in enumerate(self.plates):
            rays = self._rays_towards(_plate_corners(plate), origin, dirs, raster)
            if rays.size:
                take(rays, self._plane_t(plate, origin, dirs[rays]), 2 + len(self.boxes) + i)
        rays, found = self._terrain_t(origin, dirs, best_t, raster)
        if rays.size:
            take(rays, found, 0)
        return best_t, best_id

    def _wall_t(self, origin, dirs, raster) -> np.ndarray:
        """:meth:`_plane_t` of the back wall: where no hit point can be as far as the wall's edges
        (1 km), the in-rectangle test is true wherever t is finite and is skipped."""
        pl = self.wall
        denom = dirs @ pl.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((pl.point - origin) @ pl.normal) / denom
        finite = np.isfinite(t)
        if raster is None:
            dir_len = float(np.sqrt(np.max(np.sum(dirs * dirs, axis=1))))
        else:
            dir_len = float(np.sqrt(1.0 + np.max(raster[0] ** 2) + np.max(raster[1] ** 2)))
        far = float(np.max(np.abs(t), where=finite, initial=0.0))
        if np.linalg.norm(pl.point - origin) + dir_len * far * (1 + 1e-9) < 0.999 * min(pl.half_u, pl.half_v):
            return t if finite.all() else np.where(finite, t, np.inf)
        return self._plane_t(pl, origin, dirs)

    @staticmethod
    def _rays_towards(corners: np.ndarray, origin: np.ndarray, dirs: np.ndarray,
                      raster: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """Indices of the rays that can hit a convex object with these corners (a superset)."""
        rel = corners - origin
        if np.any(rel[:, 2] <= 1e-3):  # not wholly in front of the camera: no shortcut
            return np.arange(len(dirs))
        a, b = rel[:, 0] / rel[:, 2], rel[:, 1] / rel[:, 2]
        pad = 1e-6  # in slope units (a pixel is ~1/fx); rounding in the hit test is ~1e-15
        lo_a, hi_a, lo_b, hi_b = a.min() - pad, a.max() + pad, b.min() - pad, b.max() + pad
        if raster is None:
            da, db = dirs[:, 0], dirs[:, 1]
            return np.flatnonzero((da >= lo_a) & (da <= hi_a) & (db >= lo_b) & (db <= hi_b))
        ra, rb = raster
        c0, c1 = np.searchsorted(ra, lo_a, "left"), np.searchsorted(ra, hi_a, "right")
        r0, r1 = np.searchsorted(rb, lo_b, "left"), np.searchsorted(rb, hi_b, "right")
        return (np.arange(r0, r1)[:, None] * len(ra) + np.arange(c0, c1)[None, :]).ravel()

    def _terrain_t(self, origin: np.ndarray, dirs: np.ndarray, best_t: np.ndarray,
                   raster: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        """The terrain hits of the downward rays that can beat ``best_t``: (rays, t).

        Terrain (below the camera, y down): march the downward rays on a geometric grid of t, then
        bisect the first sign change of y - height. A ray leaves the march once it has its hit, or once
        the step starts beyond the nearest other surface (a terrain hit there would lose anyway).

        A step is evaluated only where it can matter: before the ray's height reaches the terrain's
        band (``_terrain_band``) it is surely above the ground, so no sign change can end there,
        and once the previous step's height is past the band the ray is surely below it, so none
        can begin. Skipping those steps leaves every bracket, and so every hit, as it was.
        """
        if raster is None:
            rays = np.flatnonzero(dirs[:, 1] > 1e-3)
            d, best = dirs[rays], best_t[rays]
            first, last = self._band_steps(origin, d[:, 1])
        else:
            ra, rb = raster
            rows = np.flatnonzero(rb > 1e-3)  # rb increases: the rows from rows[0] to the last
            rays = np.arange(rows[0] * len(ra) if rows.size else len(dirs), len(dirs))
            d, best = dirs[len(dirs) - len(rays):], best_t[len(dirs) - len(rays):]
            first, last = (np.repeat(v, len(ra)) for v in self._band_steps(origin, rb[rows]))
        if not rays.size:
            return rays, np.empty(0)
        kernels = _Kernels.get(len(dirs)) if raster is not None else None
        if kernels is not None and origin[2] == 0.0:  # the kernel's rays are (a, b, 1) from z = 0
            sel, lo, hi, start = kernels.terrain(self, origin, raster, rows, best, d, first, last)
        else:
            # step j runs while step j - 1 is nearer than the nearest other surface
            last = np.minimum(last, _count_below(_MARCH_T, best))
            todo = np.flatnonzero(first <= last)
            sel, step = self._march(origin, d, todo, first[todo], first[todo] > 0, last)
            lo, hi, start = _MARCH_T[step - 1], _MARCH_T[step], np.zeros(len(sel), dtype=np.int64)
        if not sel.size:
            return sel, np.empty(0)
        return rays[sel], self._bisect(origin, d[sel], lo, hi, start)

    def _band_steps(self, origin: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per downward slope ``dy``: the first march step whose height can be in the terrain's band,
        and the last step whose previous step's can (at most the grid's last)."""
        band_lo, band_hi = self._terrain_band()
        y = origin[1] + dy[:, None] * _MARCH_T[None, :]  # as the march computes it; increasing in t
        first = np.count_nonzero(y < band_lo, axis=1)
        last = np.minimum(np.count_nonzero(y < band_hi, axis=1), len(_MARCH_T) - 1)
        return first, last

    def _march(self, origin, d, rays, first, prev_neg, last) -> tuple[np.ndarray, np.ndarray]:
        """The exact march of ``rays`` (indices into ``d``) from step ``first`` (``prev_neg``: the step
        before was above the ground) to ``last``: the rays with a bracket and its upper step."""
        order = np.argsort(first, kind="stable")
        rays, first, prev_neg = rays[order], first[order], prev_neg[order]
        starts = np.searchsorted(first, np.arange(len(_MARCH_T) + 1))
        cur = np.empty(0, dtype=np.int64)
        cur_neg = np.empty(0, dtype=bool)
        hits, steps = [], []
        for j, t in enumerate(_MARCH_T):
            if starts[j + 1] > starts[j]:
                cur = np.concatenate([cur, rays[starts[j]:starts[j + 1]]])
                cur_neg = np.concatenate([cur_neg, prev_neg[starts[j]:starts[j + 1]]])
            keep = last[cur] >= j
            if not keep.all():
                cur, cur_neg = cur[keep], cur_neg[keep]
            if not cur.size:
                continue
            s = self._terrain_s(origin, d[cur], t)
            hit = cur_neg & (s >= 0)
            neg = s < 0
            if hit.any():
                hits.append(cur[hit])
                steps.append(np.full(int(hit.sum()), j))
                cur, neg = cur[~hit], neg[~hit]
            cur_neg = neg
        if not hits:
            return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
        return np.concatenate(hits), np.concatenate(steps)

    def _bisect(self, origin, d, lo, hi, start) -> np.ndarray:
        """The bracket's upper end after the bisection, each ray resuming at its own ``start`` step.

        From step 0, a midpoint is evaluated only where its sign does not follow from the chord
        through the two evaluated points around it (see :meth:`_curvature`); resumed rays (the
        kernels' few undecided ones) are evaluated at every step.
        """
        lo, hi = np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)
        fresh = np.flatnonzero(start == 0)
        if fresh.size:
            hi[fresh] = self._bisect_chords(origin, d[fresh], lo[fresh], hi[fresh])
        resumed = np.flatnonzero(start > 0)
        for step in range(int(start[resumed].min()) if resumed.size else _BISECT_STEPS, _BISECT_STEPS):
            on = resumed[start[resumed] <= step]
            mid = 0.5 * (lo[on] + hi[on])
            below = self._terrain_s(origin, d[on], mid) >= 0
            hi[on] = np.where(below, mid, hi[on])
            lo[on] = np.where(below, lo[on], mid)
        return hi

    def _curvature(self, dx) -> np.ndarray:
        """A bound on |d^2/dt^2 (y - height)| along rays of slope ``dx`` (z slope 1), over 2, with a margin.

        Each terrain term is c sin(A) cos(B) with A and B affine in t (A' = f (dx mix + 1),
        B' = 0.7 f dx), so its second derivative is at most |c| (|A'| + |B'|)^2. Between two points
        p < q where y - height is known, it then differs from their chord by at most
        ``curvature * (t - p) * (q - t)``.
        """
        curve = 0.0
        for amp, freq, _, mix in self.terrain:
            curve = curve + abs(amp * 0.3) * (np.abs(freq * (dx * mix + 1.0)) + np.abs(freq * 0.7 * dx)) ** 2
        return 0.5 * 1.01 * curve

    def _bisect_chords(self, origin, d, lo, hi) -> np.ndarray:
        """The plain bisection's result, with the sign of a midpoint evaluated only where the chord
        bound leaves it open (certain: further than _SIGN_TOL from zero, errors included)."""
        half_curve = self._curvature(d[:, 0])
        p, q = lo.copy(), hi.copy()
        sp, sq = self._terrain_s(origin, d, p), self._terrain_s(origin, d, q)
        for _ in range(_BISECT_STEPS):
            mid = 0.5 * (lo + hi)
            chord = sp + (sq - sp) * ((mid - p) / (q - p))
            err = half_curve * (mid - p) * (q - mid) + _SIGN_TOL
            below = chord - err > 0
            open_ = np.flatnonzero(~below & ~(chord + err < 0))
            if open_.size:
                s = self._terrain_s(origin, d[open_], mid[open_])
                b = s >= 0
                below[open_] = b
                up, down = open_[b], open_[~b]  # the evaluated midpoint becomes the new end's node
                q[up], sq[up] = mid[up], s[b]
                p[down], sp[down] = mid[down], s[~b]
            hi = np.where(below, mid, hi)
            lo = np.where(below, lo, mid)
        return hi

    @staticmethod
    def _plane_t(pl: _Plane, origin, dirs):
        denom = dirs @ pl.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((pl.point - origin) @ pl.normal) / denom
        p = np.empty_like(dirs)  # origin + dirs * t - point, a column at a time (the same values)
        for k in range(3):
            np.multiply(dirs[:, k], t, out=p[:, k])
            p[:, k] += origin[k]
            p[:, k] -= pl.point[k]
        inside = (np.abs(p @ pl.u_axis) <= pl.half_u) & (np.abs(p @ pl.v_axis) <= pl.half_v)
        return np.where(inside & np.isfinite(t), t, np.inf)

    @staticmethod
    def _box_t(box: _Box, origin, dirs):
        rot = _box_rotation(box)
        o = rot @ (origin - box.center)
        d = dirs @ rot.T
        near, far = -box.half - o, box.half - o
        tmin = tmax = None
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):  # slabs; fmax/fmin over the axes skip NaN, as nanmax/nanmin do
                t1, t2 = near[k] / d[:, k], far[k] / d[:, k]
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                tmin = lo if tmin is None else np.fmax(tmin, lo)
                tmax = hi if tmax is None else np.fmin(tmax, hi)
        return np.where((tmax >= tmin) & (tmax > 0), np.where(tmin > 0, tmin, np.inf), np.inf)

    def shade(self, points: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Linear RGB of the solid texture at each hit (N x 3), with soft top-down shading."""
        rgb = np.zeros((len(points), 3))
        for obj, idx in _groups(ids, len(self.palettes)):
            rgb[idx] = _texture(points[idx], self.palettes[obj], self.freqs[obj], self.tex_seed + 7 * obj,
                                bool(self.stripes[obj]))
        return rgb

    def shade_view(self, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray, ids: np.ndarray,
                   raster: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """:meth:`shade` at the hits ``origin + dirs * t`` (t inf: at the origin) of one view."""
        return self._shade_later(origin, dirs, t, ids, raster)()

    def _shade_later(self, origin, dirs, t, ids, raster):
        """:meth:`shade_view` as a function that returns it: the kernel, if any, runs in the meantime."""
        if not np.isfinite(t).all():
            t = np.where(np.isfinite(t), t, 0.0)
        kernels = _Kernels.get(len(dirs)) if raster is not None else None
        if kernels is None:
            rgb = self.shade(origin + dirs * t[:, None], ids)
            return lambda: rgb
        phase = np.zeros(len(t))
        striped = np.flatnonzero(np.append(self.stripes, False)[ids])  # id -1: the appended False
        if striped.size:
            x = origin[0] + dirs[striped, 0] * t[striped]
            z = origin[2] + dirs[striped, 2] * t[striped]
            phase[striped] = np.sin(_stripe_phase(x, z, self.freqs[ids[striped]]))
        return kernels.shade(self, origin, t, ids, raster, phase)


def _groups(ids: np.ndarray, n_obj: int):
    """(object, indices of its rays in increasing order) for each object that has rays."""
    small = ids.astype(np.int8)  # numpy's stable sort of int8 is a radix sort
    order = np.argsort(small, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(small + 1, minlength=n_obj + 1))])
    for obj in range(n_obj):
        if bounds[obj + 2] > bounds[obj + 1]:
            yield obj, order[bounds[obj + 1]:bounds[obj + 2]]


def _count_below(grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``np.searchsorted(grid, values)`` (how many grid points are < each value) for a geometric grid."""
    ratio = np.log(grid[-1] / grid[0]) / (len(grid) - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        guess = np.log(values / grid[0]) / ratio
    k = np.clip(np.nan_to_num(np.ceil(guess), nan=0.0, posinf=len(grid), neginf=0.0), 0, len(grid)).astype(np.int64)
    padded = np.concatenate([[-np.inf], grid, [np.inf]])  # padded[k] = grid[k - 1]
    while True:  # the guess is off by a step at most; settle it with exact comparisons
        down = padded[k] >= values  # grid[k - 1] >= v: k too large
        k -= down
        up = padded[k + 1] < values  # grid[k] < v: k too small
        k += up
        if not (down.any() or up.any()):
            return k


class _Kernels:
    """The terrain and the texture as Dr.Jit (LLVM) kernels, giving the numpy path's bytes.

    Texture: the same float operations in the same order on the same values, which IEEE
    arithmetic rounds the same way. Dr.Jit's LLVM backend fuses no multiply-add; it does turn a
    division by a literal into a product with its reciprocal, so every divisor is opaque (and fast
    math, which only touches ``x * 0``, is off). The stripes' sine comes from numpy.

    Terrain: the march and the bisection only use signs of y - height; every value they produce
    is a grid point or a midpoint ``0.5 * (lo + hi)``, computed the same way here. The kernels'
    sin/cos differ from the C library's by an ulp, so a sign is decided here only where the value
    is more than ``_SIGN_TOL`` from zero; a ray with a closer one stops at that step, and numpy
    finishes it with its own evaluation. The bisection evaluates a midpoint only where its sign
    does not already follow from the chord through two evaluated points around it and a bound on
    the curvature of y - height along the ray (about 6 evaluations a ray instead of 24).

    Dr.Jit arrays made from numpy arrays share their memory, and kernels run asynchronously:
    nothing handed to a kernel is written to until its results have been read.
    """

    _state: tuple[int, "_Kernels | None"] | None = None

    def __init__(self, dr, jit) -> None:
        self.dr, self.jit = dr, jit
        self.grid = jit.Float64(_MARCH_T)

    @classmethod
    def get(cls, n_rays: int) -> "_Kernels | None":
        if not USE_KERNELS or n_rays < KERNEL_MIN_RAYS:
            return None
        pid = os.getpid()
        if cls._state is None:
            try:
                import drjit as dr
                import drjit.llvm as jit

                if not dr.has_backend(dr.JitBackend.LLVM):
                    raise RuntimeError("no LLVM backend")
                cls._state = (pid, cls(dr, jit))
            except Exception:  # no Dr.Jit or no LLVM: the numpy path, same bytes
                cls._state = (pid, None)
        return cls._state[1] if cls._state[0] == pid else None  # not in a forked child

    def _opaque(self, value: float):
        return self.dr.opaque(self.jit.Float64, float(value))

    def _terrain_s(self, consts, dx, dy, t):
        """y - height at ``origin + (dx, dy, 1) * t``, as :meth:`ProceduralScene._terrain_s` (to an ulp)."""
        dr = self.dr
        ox, oy, ground, terms = consts
        x = ox + dx * t
        h = ground
        for c, f, phase, mix, f7 in terms:
            h = h - c * dr.sin(f * (x * mix + t) + phase) * dr.cos(f7 * x - phase)
        return (oy + dy * t) - h

    def terrain(self, scene: ProceduralScene, origin, raster, rows, best, d, first, last):
        """March and bisect the downward rays of the raster (rows ``rows``, which run to its end) from
        ``origin`` (z = 0): (rays with a bracket, its lo and hi and the bisection step each resumes at
        in numpy), rays as indices into ``rows``' rays, ``d`` their directions.

        The march stops a ray at step j once j > ``last`` or step j - 1 is as far as ``best``.
        """
        consts = (self._opaque(origin[0]), self._opaque(origin[1]), self._opaque(scene.ground_y),
                  [tuple(self._opaque(v) for v in (amp * 0.3, freq, phase, mix, freq * 0.7))
                   for amp, freq, phase, mix in scene.terrain])
        tol = self._opaque(_SIGN_TOL)
        ray, j, prev_neg, status = self._terrain_march(consts, tol, raster, rows, best, first, last)
        sel = np.flatnonzero(status == 1)
        step = j[sel]
        stuck = np.flatnonzero(status == 3)
        if stuck.size:  # numpy goes on from the undecided step
            last_n = last.copy()
            last_n[stuck] = np.minimum(last[stuck], _count_below(_MARCH_T, best[stuck]))
            more, more_step = scene._march(origin, d, stuck, j[stuck], prev_neg[stuck], last_n)
            sel, step = np.concatenate([sel, more]), np.concatenate([step, more_step])
        if not sel.size:
            return sel, _MARCH_T[step - 1], _MARCH_T[step], np.zeros(0, dtype=np.int64)
        return (sel, *self._terrain_bisect(consts, tol, ray, sel, step))

    def _terrain_march(self, consts, tol, raster, rows, best, first, last):
        """The march of :meth:`terrain` in the kernel: ``ray`` (index -> its direction's x, y and row), and
        per ray the step it stopped at, whether the step before was below the terrain, and its status."""
        dr, jit = self.dr, self.jit
        ra, rb = raster
        width = len(ra)
        with dr.scoped_set_flag(dr.JitFlag.FastMath, False):
            a_j, b_j = jit.Float64(ra), jit.Float64(rb[rows])
            first_j = jit.Int32(first[::width].astype(np.int32))
            last_j = jit.Int32(last[::width].astype(np.int32))
            best_j = jit.Float64(best)

            def ray(idx):
                row, col = idx // width, idx % width
                return dr.gather(jit.Float64, a_j, col), dr.gather(jit.Float64, b_j, row), row

            idx = dr.arange(jit.UInt32, len(best))
            dx, dy, row = ray(idx)
            j_last = dr.gather(jit.Int32, last_j, row)
            j0 = dr.gather(jit.Int32, first_j, row)
            t_before = dr.gather(jit.Float64, self.grid, jit.UInt32(dr.maximum(j0 - 1, 0)))
            # status: 0 marching, 1 bracket ends at step j, 2 no hit, 3 sign at step j undecided
            status = dr.select((j0 > j_last) | ((j0 > 0) & (t_before >= best_j)), 2, dr.zeros(jit.Int32, len(best)))

            def march_body(j, prev_neg, status):
                t = dr.gather(jit.Float64, self.grid, jit.UInt32(j))
                s = self._terrain_s(consts, dx, dy, t)
                undecided = dr.abs(s) <= tol
                status = dr.select(undecided, 3, dr.select(prev_neg & (s >= 0), 1, status))
                going = status == 0
                prev_neg = dr.select(going, s < 0, prev_neg)
                j = dr.select(going, j + 1, j)
                # the next step runs while it is on the grid and this one is nearer than ``best``
                return j, prev_neg, dr.select(going & ((j > j_last) | (t >= best_j)), 2, status)

            j, prev_neg, status = dr.while_loop((j0, j0 > 0, status), lambda j, p, s: s == 0, march_body,
                                                mode="symbolic")
            dr.eval(j, prev_neg, status)
            return ray, j.numpy().astype(np.int64), prev_neg.numpy(), status.numpy()

    def _terrain_bisect(self, consts, tol, ray, sel, step):
        """The bisection of :meth:`terrain` in the kernel, for the rays ``sel`` bracketed at march ``step``:
        each bracket's lo and hi, and the bisection step it stopped at (numpy resumes there)."""
        dr, jit = self.dr, self.jit
        with dr.scoped_set_flag(dr.JitFlag.FastMath, False):
            dx, dy, _ = ray(jit.UInt32(sel.astype(np.uint32)))
            step_j = jit.UInt32(step.astype(np.uint32))
            lo = dr.gather(jit.Float64, self.grid, step_j - 1)
            hi = dr.gather(jit.Float64, self.grid, step_j)

            # |d^2/dt^2 (y - height)| <= curve along the ray: each term c sin(A) cos(B), A and B linear in t
            curve = 0.0
            for c, f, _, mix, f7 in consts[3]:
                curve = curve + dr.abs(c) * dr.square(dr.abs(f * (dx * mix + 1.0)) + dr.abs(f7 * dx))
            half_curve = 0.5 * curve * 1.01
            s_lo, s_hi = self._terrain_s(consts, dx, dy, lo), self._terrain_s(consts, dx, dy, hi)

            # A midpoint's sign is certain, without evaluating it, where the chord through two evaluated
            # points (p, q) around the bracket is further from zero than its error bound there,
            # half_curve * (m - p) * (q - m) (+ tol for the evaluations' own errors). Else it is
            # evaluated; where that value is within tol of zero numpy decides (status 1).
            def certain(lo, hi, p, sp, q, sq):
                mid = 0.5 * (lo + hi)
                chord = sp + (sq - sp) * ((mid - p) / (q - p))
                err = half_curve * (mid - p) * (q - mid) + tol
                return mid, chord - err > 0, chord + err < 0

            def skip_body(i, lo, hi, p, sp, q, sq):
                mid, pos, _ = certain(lo, hi, p, sp, q, sq)
                return i + 1, dr.select(pos, lo, mid), dr.select(pos, mid, hi), p, sp, q, sq

            def skip_cond(i, lo, hi, p, sp, q, sq):
                _, pos, neg = certain(lo, hi, p, sp, q, sq)
                return (i < _BISECT_STEPS) & (pos | neg)

            def bisect_body(i, lo, hi, p, sp, q, sq, status):
                i, lo, hi, p, sp, q, sq = dr.while_loop((i, lo, hi, p, sp, q, sq), skip_cond, skip_body,
                                                        mode="symbolic")
                go = i < _BISECT_STEPS
                mid = 0.5 * (lo + hi)
                s = self._terrain_s(consts, dx, dy, mid)
                undecided = go & (dr.abs(s) <= tol)
                step = go & ~undecided
                below = s >= 0
                hi, q, sq = (dr.select(step & below, mid, hi), dr.select(step & below, mid, q),
                             dr.select(step & below, s, sq))
                lo, p, sp = (dr.select(step & ~below, mid, lo), dr.select(step & ~below, mid, p),
                             dr.select(step & ~below, s, sp))
                return dr.select(step, i + 1, i), lo, hi, p, sp, q, sq, dr.select(undecided, 1, status)

            zeros = dr.zeros(jit.Int32, len(sel))
            i, lo, hi, *_ = dr.while_loop((zeros, lo, hi, lo, s_lo, hi, s_hi, zeros),
                                          lambda i, lo, hi, p, sp, q, sq, s: (s == 0) & (i < _BISECT_STEPS),
                                          bisect_body, mode="symbolic")
            dr.eval(i, lo, hi)
            return lo.numpy(), hi.numpy(), i.numpy().astype(np.int64)

    def shade(self, scene: ProceduralScene, origin, t, ids, raster, stripe_sin):
        """:meth:`ProceduralScene.shade` at ``origin + dirs * t`` of the raster's rays: the kernel is
        launched, and the function returned waits for it and gives the N x 3 array."""
        dr, jit = self.dr, self.jit
        n_obj = len(scene.palettes)
        pal = np.stack(scene.palettes)  # n_obj x 3 (lo, mid, hi) x 3 (rgb)
        salts = np.array([[np.int64(scene.tex_seed + 7 * obj + octave) * _HS for octave in range(4)]
                          for obj in range(n_obj)], dtype=np.int64).ravel()
        ra, rb = raster
        with dr.scoped_set_flag(dr.JitFlag.FastMath, False):
            ids_j = jit.Int32(ids.astype(np.int32))
            obj = jit.UInt32(dr.maximum(ids_j, 0))
            idx = dr.arange(jit.UInt32, len(t))
            width = len(ra)
            a = dr.gather(jit.Float64, jit.Float64(ra), idx % width)
            b = dr.gather(jit.Float64, jit.Float64(rb), idx // width)
            tt = jit.Float64(t)
            # origin + dirs * t, dirs = (a, b, 1)
            x = self._opaque(origin[0]) + a * tt
            y = self._opaque(origin[1]) + b * tt
            z = self._opaque(origin[2]) + 1.0 * tt
            freq = dr.gather(jit.Float64, jit.Float64(scene.freqs), obj)
            q = (x * freq, y * freq, z * freq)
            salt_j = jit.Int64(salts)
            div16, total = self._opaque(65535.0), self._opaque(1.875)
            n = None
            amp = 1.0
            for octave in range(4):
                scale = float(2**octave)
                v = amp * self._noise(q[0] * scale, q[1] * scale, q[2] * scale,
                                      dr.gather(jit.Int64, salt_j, obj * 4 + octave), div16)
                n = v if n is None else n + v
                amp *= 0.5
            n = n / total
            striped = dr.gather(jit.Bool, jit.Bool(scene.stripes), obj)
            n = dr.select(striped, 0.5 * n + 0.5 * (0.5 + 0.5 * jit.Float64(stripe_sin)), n)
            tt = dr.clip((n - 0.2) / self._opaque(0.6), 0.0, 1.0)
            hit = ids_j >= 0
            out = []
            for c in range(3):
                lo_c, mid_c = (dr.gather(jit.Float64, jit.Float64(pal[:, k, c]), obj) for k in range(2))
                lo_d = dr.gather(jit.Float64, jit.Float64(pal[:, 1, c] - pal[:, 0, c]), obj)  # mid - lo
                hi_d = dr.gather(jit.Float64, jit.Float64(pal[:, 2, c] - pal[:, 1, c]), obj)  # hi - mid
                rgb = dr.select(tt < 0.5, lo_c + lo_d * (tt * 2), mid_c + hi_d * (tt * 2 - 1))
                out.append(dr.select(hit, dr.clip(rgb, 0.01, 0.95), 0.0))
            dr.eval(out)  # asynchronous: the caller goes on while it runs
        return lambda: np.stack([o.numpy() for o in out], axis=1)

    def _noise(self, px, py, pz, salt, div16):
        """:func:`_value_noise_xyz`, operation for operation."""
        dr, jit = self.dr, self.jit
        weights, keys = [], []
        for c, mult in ((px, _HX), (py, _HY), (pz, _HZ)):
            floor = dr.floor(c)
            f = c - floor
            w1 = f * f * (3.0 - 2.0 * f)
            weights.append((1 - w1, w1))
            k0 = jit.Int64(floor) * mult
            keys.append((k0, k0 + mult))
        kz = (keys[2][0] ^ salt, keys[2][1] ^ salt)
        out = None
        for dx in (0, 1):
            for dy in (0, 1):
                kxy = keys[0][dx] ^ keys[1][dy]
                wxy = weights[0][dx] * weights[1][dy]
                for dz in (0, 1):
                    hv = kxy ^ kz[dz]
                    hv = (hv ^ (hv >> 13)) * _HM
                    hv = (hv ^ (hv >> 16)) & 0xFFFF
                    term = wxy * weights[2][dz] * (jit.Float64(hv) / div16)
                    out = term if out is None else out + term
        return out


def _forget_kernels_in_child() -> None:
    # A forked child cannot use the parent's Dr.Jit threads; if Dr.Jit was loaded, stay on numpy.
    if "drjit" in sys.modules:
        _Kernels._state = (-1, None)


if hasattr(os, "register_at_fork"):  # POSIX
    os.register_at_fork(after_in_child=_forget_kernels_in_child)


class ProceduralSource(Source):
    """Unbounded seeded procedural pairs of a fixed size."""

    size = None

    def __init__(self, height: int = 240, width: int = 320, seed: int = 0) -> None:
        if height < 16 or width < 16:
            raise InputError(f"procedural size must be at least 16x16, got {height}x{width}")
        self.height, self.width, self.seed = height, width, seed
        self.spec = f"procedural:{height}x{width}"
        self._last: tuple[int, StereoSample] | None = None  # a sweep asks for one pair several times
        self._dirs: np.ndarray | None = None

    @classmethod
    def from_spec(cls, spec: str, seed: int) -> "ProceduralSource":
        if spec == "procedural":
            return cls(seed=seed)
        try:
            h, w = (int(v) for v in spec.split(":", 1)[1].lower().split("x"))
        except ValueError:
            raise InputError(f"bad procedural size in {spec!r}: use procedural:HxW, e.g. procedural:240x320") from None
        return cls(h, w, seed)

    def calibration(self, index: int | None = None) -> Calibration:
        """The rig: ``fx = 0.9 W``, centred; pair ``index``'s baseline drawn log-uniformly in
        :data:`BASELINE_RANGE_M` by :func:`aquastereo.sources.scale.placement_draws` (the scene does not
        change with it), so that the set's disparities are not one function of range. Without ``index``: 0.12 m."""
        f = 0.9 * self.width
        baseline = 0.12
        if index is not None:
            from .scale import placement_draws

            lo, hi = BASELINE_RANGE_M
            baseline = float(lo * (hi / lo) ** placement_draws(self.seed, index)[0])
        return Calibration(fx=f, fy=f, cx=(self.width - 1) / 2, cy=(self.height - 1) / 2, baseline=baseline)

    def get(self, index: int) -> StereoSample:
        if self._last is None or self._last[0] != index:
            self._last = (index, self._cast(index))
        return self._last[1]

    def _rays(self) -> np.ndarray:
        """Every pixel centre's ray (row-major, unit z), the same for every scene."""
        if self._dirs is None:
            calib = self.calibration()
            u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
            self._dirs = np.stack([(u - calib.cx) / calib.fx, (v - calib.cy) / calib.fy, np.ones_like(u)],
                                  -1).reshape(-1, 3)
        return self._dirs

    def _cast(self, index: int) -> StereoSample:
        rng = np.random.default_rng([self.seed, index, 0x5EED])
        scene = ProceduralScene(rng)
        calib = self.calibration(index)
        dirs = self._rays()
        raster = (dirs[:self.width, 0], dirs[::self.width, 1])
        shaded, depth = [], []
        for ox in (0.0, calib.baseline):  # each view's texture kernel runs while the next step goes on
            origin = np.array([ox, 0.0, 0.0])
            t, ids = scene.cast(origin, dirs, raster)
            shaded.append(scene._shade_later(origin, dirs, t, ids, raster))
            depth.append(t.reshape(self.height, self.width))
        # 8-bit codes, as a photo's (the sample's float images hold exactly k / 255): what a dataset's clean PNGs keep
        left, right = (linear_to_srgb8(rgb().reshape(self.height, self.width, 3)) for rgb in shaded)
        del shaded
        kernels = _Kernels.get(len(dirs))
        if kernels is not None and len(dirs) >= KERNEL_RELEASE_RAYS:
            kernels.dr.flush_malloc_cache()
        z_left = depth[0]  # dirs have unit z, so t is planar depth z
        disparity = np.where(np.isfinite(z_left), calib.fx * calib.baseline / z_left, np.nan)
        return StereoSample(
            left=left, right=right, disparity=disparity,
            calibration=calib, id=f"procedural-{index:06d}", source=self.spec,
            meta={"procedural_seed": [self.seed, index],
                  # the search bound a stereo method may use, as Middlebury's ndisp: exact here
                  "ndisp": float(np.ceil(np.nanmax(disparity)))},
        )
