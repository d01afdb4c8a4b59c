"""Procedural scenes with exact disparity: textured terrain, slanted planes and boxes.

Both views are ray-cast analytically through the same 3D scene, and surfaces
carry a solid (3D) texture evaluated at the hit point, so the right view is
the left's geometry seen from ``baseline`` to the right, exactly. Disparity
is ``fx * b / z`` at each left pixel centre. Everything is seeded from
``(seed, index)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..io.images import linear_to_srgb
from ..sample import Calibration, StereoSample
from .base import Source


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


def _value_noise(p: np.ndarray, seed: int) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] at points p (N x 3), from hashed lattice values."""
    cell = np.floor(p).astype(np.int64)
    f = p - cell
    f = f * f * (3.0 - 2.0 * f)

    def h(ix, iy, iz):
        n = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791) ^ (seed * 2654435761)
        n = (n ^ (n >> 13)) * 1274126177
        return ((n ^ (n >> 16)) & 0xFFFF) / 65535.0

    x, y, z = cell[:, 0], cell[:, 1], cell[:, 2]
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    out = 0.0
    for dx in (0, 1):
        wx = fx if dx else 1 - fx
        for dy in (0, 1):
            wy = fy if dy else 1 - fy
            for dz in (0, 1):
                wz = fz if dz else 1 - fz
                out = out + wx * wy * wz * h(x + dx, y + dy, z + dz)
    return out


def _texture(points: np.ndarray, palette: np.ndarray, freq: float, seed: int, stripes: bool) -> np.ndarray:
    """Linear RGB albedo of a solid texture: fractal noise mapped through a 3-colour palette."""
    n = np.zeros(len(points))
    amp, total = 1.0, 0.0
    for octave in range(4):
        n += amp * _value_noise(points * freq * 2**octave, seed + octave)
        total += amp
        amp *= 0.5
    n /= total
    if stripes:
        n = 0.5 * n + 0.5 * (0.5 + 0.5 * np.sin(points[:, 0] * freq * 1.5 + points[:, 2] * freq * 0.7))
    t = np.clip((n - 0.2) / 0.6, 0, 1)[:, None]
    lo, mid, hi = palette
    rgb = np.where(t < 0.5, lo + (mid - lo) * (t * 2), mid + (hi - mid) * (t * 2 - 1))
    return np.clip(rgb, 0.01, 0.95)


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

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hit distance t (along unit-norm-free dirs) and object id per ray; id -1 = miss."""
        n = len(dirs)
        best_t = np.full(n, np.inf)
        best_id = np.full(n, -1)

        def take(t, obj):
            nonlocal best_t, best_id
            better = (t > 1e-6) & (t < best_t)
            best_t = np.where(better, t, best_t)
            best_id = np.where(better, obj, best_id)

        take(self._plane_t(self.wall, origin, dirs), 1)
        for i, box in enumerate(self.boxes):
            take(self._box_t(box, origin, dirs), 2 + i)
        for i, plate in enumerate(self.plates):
            take(self._plane_t(plate, origin, dirs), 2 + len(self.boxes) + i)
        # Terrain (below the camera, y down): march the downward rays on a geometric grid of t, then
        # bisect the first sign change of y - height. A ray leaves the march once it has its hit, or once
        # the step starts beyond the nearest other surface (a terrain hit there would lose anyway).
        found = np.full(n, np.inf)
        active = np.flatnonzero(dirs[:, 1] > 1e-3)
        prev_t, prev_s = None, None
        brackets = []  # (rays, lo, hi) of each step's first sign changes, bisected together below
        for t in np.geomspace(0.3, 60.0, 64):
            if prev_t is not None:
                keep = prev_t < best_t[active]
                active, prev_s = active[keep], prev_s[keep]
            if not active.size:
                break
            p = origin + dirs[active] * t
            s = p[:, 1] - self._terrain_height(p[:, 0], p[:, 2])
            if prev_s is not None:
                hit = (prev_s < 0) & (s >= 0)
                if hit.any():
                    brackets.append((active[hit], np.full(hit.sum(), prev_t), np.full(hit.sum(), t)))
                    active, s = active[~hit], s[~hit]
            prev_s, prev_t = s, t
        if brackets:
            rays = np.concatenate([b[0] for b in brackets])
            lo, hi = np.concatenate([b[1] for b in brackets]), np.concatenate([b[2] for b in brackets])
            dh = dirs[rays]
            for _ in range(24):
                mid = 0.5 * (lo + hi)
                pm = origin + dh * mid[:, None]
                below = pm[:, 1] - self._terrain_height(pm[:, 0], pm[:, 2]) >= 0
                hi = np.where(below, mid, hi)
                lo = np.where(below, lo, mid)
            found[rays] = hi
        take(found, 0)
        return best_t, best_id

    @staticmethod
    def _plane_t(pl: _Plane, origin, dirs):
        denom = dirs @ pl.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((pl.point - origin) @ pl.normal) / denom
        p = origin + dirs * t[:, None] - pl.point
        inside = (np.abs(p @ pl.u_axis) <= pl.half_u) & (np.abs(p @ pl.v_axis) <= pl.half_v)
        return np.where(inside & np.isfinite(t), t, np.inf)

    @staticmethod
    def _box_t(box: _Box, origin, dirs):
        c, s = np.cos(box.yaw), np.sin(box.yaw)
        rot = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # world -> box frame
        o = rot @ (origin - box.center)
        d = dirs @ rot.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-box.half - o) / d
            t2 = (box.half - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        return np.where((tmax >= tmin) & (tmax > 0), np.where(tmin > 0, tmin, np.inf), np.inf)

    def shade(self, points: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Linear RGB of the solid texture at each hit (N x 3), with soft top-down shading."""
        rgb = np.zeros((len(points), 3))
        for obj in np.unique(ids[ids >= 0]):
            m = ids == obj
            rgb[m] = _texture(points[m], self.palettes[obj], self.freqs[obj], self.tex_seed + 7 * obj,
                              bool(self.stripes[obj]))
        return rgb


class ProceduralSource(Source):
    """Unbounded seeded procedural pairs of a fixed size."""

    size = None

    def __init__(self, height: int = 240, width: int = 320, seed: int = 0) -> None:
        if height < 16 or width < 16:
            raise InputError(f"procedural size must be at least 16x16, got {height}x{width}")
        self.height, self.width, self.seed = height, width, seed
        self.spec = f"procedural:{height}x{width}"
        self._last: tuple[int, StereoSample] | None = None  # a sweep asks for one pair several times

    @classmethod
    def from_spec(cls, spec: str, seed: int) -> "ProceduralSource":
        if spec == "procedural":
            return cls(seed=seed)
        try:
            h, w = (int(v) for v in spec.split(":", 1)[1].lower().split("x"))
        except ValueError:
            raise InputError(f"bad procedural size in {spec!r}: use procedural:HxW, e.g. procedural:240x320") from None
        return cls(h, w, seed)

    def calibration(self) -> Calibration:
        f = 0.9 * self.width
        return Calibration(fx=f, fy=f, cx=(self.width - 1) / 2, cy=(self.height - 1) / 2, baseline=0.12)

    def get(self, index: int) -> StereoSample:
        if self._last is None or self._last[0] != index:
            self._last = (index, self._cast(index))
        return self._last[1]

    def _cast(self, index: int) -> StereoSample:
        rng = np.random.default_rng([self.seed, index, 0x5EED])
        scene = ProceduralScene(rng)
        calib = self.calibration()
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        dirs = np.stack([(u - calib.cx) / calib.fx, (v - calib.cy) / calib.fy, np.ones_like(u)], -1).reshape(-1, 3)
        views = []
        for ox in (0.0, calib.baseline):
            origin = np.array([ox, 0.0, 0.0])
            t, ids = scene.cast(origin, dirs)
            pts = origin + dirs * np.where(np.isfinite(t), t, 0.0)[:, None]
            rgb = scene.shade(pts, ids).reshape(self.height, self.width, 3)
            views.append((rgb, t.reshape(self.height, self.width)))
        (left_lin, z_left), (right_lin, _) = views  # dirs have unit z, so t is planar depth z
        disparity = np.where(np.isfinite(z_left), calib.fx * calib.baseline / z_left, np.nan)
        return StereoSample(
            left=linear_to_srgb(left_lin), right=linear_to_srgb(right_lin), disparity=disparity,
            calibration=calib, id=f"procedural-{index:06d}", source=self.spec,
            meta={"procedural_seed": [self.seed, index],
                  # the search bound a stereo method may use, as Middlebury's ndisp: exact here
                  "ndisp": float(np.ceil(np.nanmax(disparity)))},
        )
