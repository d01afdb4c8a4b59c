"""The multiple-scattering veil, tabulated: path radiance of orders >= 2 along view rays that end on a
black rectangle at each tabulated range, and in open water (:class:`VeilTable`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from .common import one_cpu_thread
from .open_water import OpenWaterField
from .phase import MAX_STEPS, ROULETTE_SURVIVAL, ROULETTE_WEIGHT, _kept, _rotate, sample_hg_cos



#: Backward paths per tabulated view direction and band of the multiple-scattering veil.
VEIL_PATHS = 1 << 10


#: View-direction grid of a veil table: points per axis over the block of
#: directions asked for (in tan(x/z) and tan(y/z), camera frame).
VEIL_GRID = (5, 5)

#: The scene past the frame, when a renderer has one, goes on this many times the view's width and
#: height past each border (at a 40 deg view, ~80 deg off the axis): to the horizon, for the veil's
#: shading as for the Mitsuba mesh's strip (``render.mesh.with_margin``).
SCENE_HORIZON = 8.0


def scene_extent(tan_x_max: float, tan_y_min: float, tan_y_max: float, margin: float) -> tuple[float, float, float]:
    """The scene's extent in tangents for a view block: the block itself (margin 0: the scene ends with
    the picture), or the block widened by :data:`SCENE_HORIZON` of its width and height past each side."""
    if not margin > 0:
        return tan_x_max, tan_y_min, tan_y_max
    tall = tan_y_max - tan_y_min
    return (tan_x_max * (1.0 + 2.0 * SCENE_HORIZON), tan_y_min - SCENE_HORIZON * tall,
            tan_y_max + SCENE_HORIZON * tall)


#: Ranges (m) of a veil table; the table also holds open water (inf).
VEIL_RANGES_M = np.array([0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 64.0])


def _hits_rectangle(origin: np.ndarray, direction: np.ndarray, z: np.ndarray, half_x: np.ndarray,
                    y_lo: np.ndarray, y_hi: np.ndarray, max_t: np.ndarray | None = None) -> np.ndarray:
    """Whether rays (N x 3) meet the rectangle ``|x| <= half_x, y_lo <= y <= y_hi`` of the plane ``z`` (within max_t)."""
    uz = direction[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - origin[:, 2]) / uz
    ok = (np.abs(uz) > 1e-12) & (t > 0)
    if max_t is not None:
        ok &= t <= max_t
    t = np.where(ok, t, 0.0)
    x = origin[:, 0] + t * direction[:, 0]
    y = origin[:, 1] + t * direction[:, 1]
    return ok & (np.abs(x) <= half_x) & (y >= y_lo) & (y <= y_hi)


def multiple_scattering_veil(
    view_dirs: np.ndarray, ranges: np.ndarray, paths: int, rng: np.random.Generator, field_: OpenWaterField,
    frustum: tuple[float, float, float],
) -> np.ndarray:
    """Path radiance of scattering orders >= 2 along view rays, for unit horizontal irradiance at the surface.

    The scene a ray meets at range ``r`` is taken to be a black rectangle
    normal to the optical axis at the ray's depth there, as wide as the view
    (``frustum``: ``|tan x| <= frustum[0]``, ``frustum[1] <= tan y <=
    frustum[2]``): what a surface lifted from the picture is. Without it the
    veil is ``int_0^inf e^{-ct} J_ms dt`` with the open-water source. With
    it, the light reaching a point of the ray from the rectangle's side is
    not the open water's: the source there is
    ``J_open - b int_{w' to the rectangle} p (L_open - L) dw'``, and ``L``
    along those directions is the same problem again, one scattering
    further. A backward walk estimates this: free flights ``Exp(c)`` along
    the ray (into the rectangle: the path ends), at each collision the
    open-water source (the exact single scattering included from the second
    collision on; the first is the camera ray's own, added in closed form),
    then a direction drawn from the HG phase function; if it meets the
    rectangle, the open-water radiance along it is taken off and the walk
    goes on along it with weight ``albedo``, else it stops. The sun lies
    behind the cameras, so the rectangle never shadows its beam. Paths draw
    common random numbers across ranges (smooth in range); a flight through
    the sea surface ends the path.

    Returns (K, len(ranges) + 1): the veil in front of the scene at each
    range, and in open water (last column).
    """
    view_dirs = np.asarray(view_dirs, dtype=np.float64)
    n_dirs, n_cols = len(view_dirs), len(ranges) + 1
    c, albedo = field_.c, (field_.b / field_.c if field_.c > 0 else 0.0)
    if c <= 0 or albedo <= 0:
        return np.zeros((n_dirs, n_cols))
    # Widened by a hair, so that the rays along the block's edges meet their rectangle.
    tx, ty_lo, ty_hi = frustum[0] + 1e-9, frustum[1] - 1e-9, frustum[2] + 1e-9
    rr = np.concatenate([np.asarray(ranges, dtype=np.float64), [np.inf]])
    cfg = np.arange(n_dirs * n_cols)
    k_of, j_of = cfg // n_cols, cfg % n_cols
    zs = rr[j_of] * view_dirs[k_of, 2]
    zs = np.where(np.isfinite(zs), zs, 1e30)
    which = np.repeat(cfg, paths)
    pid = (k_of[which] * paths + np.tile(np.arange(paths), len(cfg))).astype(np.int64)
    pos = np.zeros((len(which), 3))
    dirs = view_dirs[k_of[which]].copy()
    w = np.ones(len(which))
    acc = np.zeros(len(cfg))
    n_streams = n_dirs * paths
    step = 0
    while len(w) and step < MAX_STEPS:
        draws = rng.random((4, n_streams))[:, pid]
        z = zs[which]
        t = -np.log1p(-draws[0]) / c
        blocked = _hits_rectangle(pos, dirs, z, tx * z, ty_lo * z, ty_hi * z, max_t=t)
        pos = pos + dirs * t[:, None]
        depth = field_.depth_m + pos[:, 1]
        keep = (depth >= 0.0) & ~blocked  # into the scene, or out through the sea surface: dark
        pos, dirs, w, which, depth, pid = _kept(keep, pos, dirs, w, which, depth, pid)
        draws = draws[:, keep]
        z = zs[which]
        # The source at the collision, for light travelling back along the path; /c for the flight's pdf.
        j = field_.ms(-dirs, depth) + (field_.ss(-dirs, depth) if step > 0 else 0.0)
        acc += np.bincount(which, weights=w * j / c, minlength=len(cfg))
        new_dirs = _rotate(dirs, sample_hg_cos(field_.g, draws[1]), 2 * math.pi * draws[2])
        towards = _hits_rectangle(pos, new_dirs, z, tx * z, ty_lo * z, ty_hi * z)
        w = w * albedo
        lost = field_.radiance(-new_dirs, depth)
        acc -= np.bincount(which, weights=np.where(towards, w * lost, 0.0), minlength=len(cfg))
        dirs = new_dirs
        low = w < ROULETTE_WEIGHT
        w = np.where(low, np.where(draws[3] < ROULETTE_SURVIVAL, w / ROULETTE_SURVIVAL, 0.0), w)
        keep = (w > 0) & towards
        pos, dirs, w, which, pid = _kept(keep, pos, dirs, w, which, pid)
        step += 1
    return np.maximum(acc.reshape(n_dirs, n_cols) / paths, 0.0)


@dataclass(frozen=True, eq=False)
class VeilTable:
    """Multiple-scattering veil on a grid of view directions and ranges, image units.

    ``values[i, j, k, band]``: direction ``(tan_x[j], tan_y[i])`` (``tan_x`` is
    ``|x| / z``, the scene being symmetric in x), range ``ranges[k]`` (the last
    entry inf: open water).

    Read with :meth:`lookup` (torch tensors, any dtype and device) or by
    calling it (NumPy, float64): bilinear in direction, linear in range from
    ``V(0) = 0`` up to the last finite range, then linear in ``1/r`` out to
    open water. One trilinear ``grid_sample`` does it, on the table with a
    zero column for ``r = 0`` put in front and the range turned into a
    fractional column.
    """

    tan_x: np.ndarray
    tan_y: np.ndarray
    ranges: np.ndarray
    values: np.ndarray
    _volumes: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        for name in ("tan_x", "tan_y"):
            grid = getattr(self, name)
            if len(grid) > 2 and not np.allclose(np.diff(grid), grid[1] - grid[0], rtol=1e-9, atol=0.0):
                raise ValueError(f"VeilTable.{name} must be evenly spaced")

    def __call__(self, dirs: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """The veil for view directions (..., 3) and ranges (...), NumPy in and out (float64)."""
        dirs_t = torch.as_tensor(np.asarray(dirs, dtype=np.float64))
        with one_cpu_thread():
            return self.lookup(dirs_t, torch.as_tensor(np.asarray(ranges, dtype=np.float64)))[0].numpy()

    def lookup(self, dirs: torch.Tensor, *ranges: torch.Tensor) -> list[torch.Tensor]:
        """The veil along view directions ``dirs`` (..., 3) at each of ``ranges`` (...), each (..., 3).

        Several ranges along the same rays share one lookup. Non-finite or
        negative ranges read open water.
        """
        shape = dirs.shape[:-1]
        d = dirs.reshape(-1, 3)
        volume = self._volume(dirs.dtype, dirs.device)
        n_cols = volume.shape[2]
        gx = _uniform_coordinate(self.tan_x, d[:, 0].abs() / d[:, 2])
        gy = _uniform_coordinate(self.tan_y, d[:, 1] / d[:, 2])
        gz = torch.stack([_normalised(self._column(torch.broadcast_to(r, shape).reshape(-1)), n_cols) for r in ranges])
        grid = torch.stack(torch.broadcast_tensors(gx[None], gy[None], gz), dim=-1)  # (R, P, 3): x, y, z
        out = torch.nn.functional.grid_sample(volume, grid[None, :, :, None, :], mode="bilinear",
                                              padding_mode="border", align_corners=True)  # (1, 3, R, P, 1)
        return [v.T.reshape(*shape, 3) for v in out[0, :, :, :, 0].permute(1, 0, 2)]

    def _column(self, r: torch.Tensor) -> torch.Tensor:
        """Fractional column of ranges in the table with the zero column in front (0: r = 0; last: inf)."""
        finite = self.ranges[:-1]
        n = len(finite)
        r = torch.where(torch.isfinite(r) & (r >= 0), r, torch.inf)
        inside = r <= float(finite[-1])
        near = _grid_index(np.concatenate([[0.0], finite]), torch.where(inside, r, 0.0))
        far = n + 1.0 - float(finite[-1]) / torch.where(inside, float(finite[-1]), r)
        return torch.where(inside, near, far)

    def _volume(self, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """The table as a (1, 3, columns, ny, nx) tensor, the zero column first (cached per dtype and device)."""
        key = (dtype, str(device))
        if key not in self._volumes:
            v = np.concatenate([np.zeros_like(self.values[:, :, :1]), self.values], axis=2)
            self._volumes[key] = torch.as_tensor(v, dtype=dtype, device=device).permute(3, 2, 0, 1)[None].contiguous()
        return self._volumes[key]


def _grid_index(grid: np.ndarray, x: torch.Tensor) -> torch.Tensor:
    """Fractional index of ``x`` in the ascending ``grid``, clamped to its ends."""
    if len(grid) == 1:
        return torch.zeros_like(x)
    g = torch.as_tensor(grid, dtype=x.dtype, device=x.device)
    i = (torch.searchsorted(g, x.contiguous(), right=True) - 1).clamp(0, len(grid) - 2)
    lo, hi = g[i], g[i + 1]
    return i + ((x - lo) / (hi - lo)).clamp(0.0, 1.0)


def _uniform_coordinate(grid: np.ndarray, x: torch.Tensor) -> torch.Tensor:
    """``x`` on the evenly spaced ``grid`` as ``grid_sample``'s coordinate (align_corners), clamped to its ends."""
    if len(grid) == 1:
        return torch.zeros_like(x)
    return ((x - float(grid[0])) * (2.0 / float(grid[-1] - grid[0])) - 1.0).clamp(-1.0, 1.0)


def _normalised(index: torch.Tensor, size: int) -> torch.Tensor:
    """A fractional index on an axis of ``size`` points as ``grid_sample``'s coordinate (align_corners)."""
    return index * (2.0 / (size - 1)) - 1.0 if size > 1 else torch.zeros_like(index)
