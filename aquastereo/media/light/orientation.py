"""The in-water irradiance on a surface by its orientation, relative to a horizontal plate facing up.

A surface with unit normal ``n`` (camera frame: x right, y down, z forward)
at the camera depth receives the refracted sun's beam, ``E_beam max(0, -n.s)``
with ``s`` the beam's travel direction, and the scattered light arriving
from every direction, ``int L(w) max(0, -n.w) dw`` (``L`` the open-water
field's diffuse radiance travelling along ``w``: downwelling, sideways and
upwelling alike). Its ratio to the same for ``n`` straight up is the factor
by which the surface's light differs from a horizontal plate's under water,
per band. The beam is exact; the scattered part is integrated over
:data:`DIRECTIONS` travel directions for the normals of a latitude-longitude
grid (:data:`GRID`, about the vertical) and looked up bilinearly per pixel
(the cosine-weighted integral of the radiance is smooth in ``n``).

The photo itself is taken to have been lit alike from every side in air
(the in-air model: an isotropic light field, which a studio-lit scene such as
Middlebury's approaches and which leaves the photo's own shading as it is),
so the factor is the whole change the water makes to a surface's light by
its orientation.
"""

from __future__ import annotations

import math

import numpy as np

#: Travel directions of the scattered light's integral (a Fibonacci sphere).
DIRECTIONS = 8192


#: The normals' grid: polar angle from straight down (+y) in GRID[0] steps over [0, 180] deg, azimuth
#: about the vertical in GRID[1] steps over [-180, 180] deg.
GRID = (49, 97)


#: The surface normal of a horizontal plate facing up (camera frame, y down).
UP = np.array([0.0, -1.0, 0.0])


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (n x 3)."""
    k = np.arange(n) + 0.5
    y = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(0.0, 1.0 - y * y))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def _grid_normals() -> np.ndarray:
    theta = np.linspace(0.0, math.pi, GRID[0])[:, None]
    phi = np.linspace(-math.pi, math.pi, GRID[1])[None, :]
    return np.stack(np.broadcast_arrays(np.sin(theta) * np.cos(phi), np.cos(theta), np.sin(theta) * np.sin(phi)),
                    axis=-1)


def table(light) -> dict[str, np.ndarray]:
    """The orientation model of an :class:`~aquastereo.media.light.InWaterLight` (cached on it): the
    beam's irradiance on a plane normal to it, and the scattered light's irradiance on the grid's
    normals (GRID x 3), for unit horizontal irradiance just below the surface."""
    cached = light._tables.get("orientation")
    if cached is not None:
        return cached
    travel = fibonacci_sphere(DIRECTIONS)
    depth = np.full(len(travel), float(light.depth_m))
    radiance = np.stack([f.radiance(travel, depth) for f in light.fields], axis=-1)        # (D, 3)
    normals = _grid_normals().reshape(-1, 3)
    cosine = np.maximum(0.0, -(normals @ travel.T)) * (4.0 * math.pi / DIRECTIONS)         # (N, D)
    diffuse = (cosine @ radiance).reshape(*GRID, 3)
    mu = float(light.sun_direction[1])
    beam = np.exp(-np.asarray(light.c) * float(light.depth_m) / mu) / mu
    out = {"diffuse": diffuse, "beam": beam}
    light._tables["orientation"] = out
    return out


def irradiance(light, normals: np.ndarray) -> np.ndarray:
    """In-water irradiance on surfaces of unit ``normals`` (..., 3) at the camera depth, per band
    (..., 3), for unit horizontal irradiance just below the sea surface (float32 for float32 normals)."""
    model = table(light)
    n = np.asarray(normals)
    dtype = np.float32 if n.dtype == np.float32 else np.float64
    flat = n.reshape(-1, 3).astype(dtype, copy=False)
    beam = np.maximum(0.0, -(flat @ light.sun_direction.astype(dtype)))[:, None] * model["beam"].astype(dtype)
    t = np.arccos(np.clip(flat[:, 1], -1.0, 1.0)) * dtype(GRID[0] - 1) / dtype(math.pi)
    p = (np.arctan2(flat[:, 2], flat[:, 0]) + dtype(math.pi)) * dtype(GRID[1] - 1) / dtype(2.0 * math.pi)
    t0 = np.minimum(t.astype(np.int64), GRID[0] - 2)
    p0 = np.minimum(p.astype(np.int64), GRID[1] - 2)
    wt, wp = (t - t0.astype(dtype))[:, None], (p - p0.astype(dtype))[:, None]
    d = model["diffuse"].reshape(-1, 3).astype(dtype)
    k = t0 * GRID[1] + p0                                  # the cell's corner in the flattened grid
    diffuse = ((1 - wt) * ((1 - wp) * d[k] + wp * d[k + 1])
               + wt * ((1 - wp) * d[k + GRID[1]] + wp * d[k + GRID[1] + 1]))
    return (beam + diffuse).reshape(n.shape[:-1] + (3,))


def orientation_factor(light, normals: np.ndarray) -> np.ndarray:
    """``E(n) / E(up)`` per band (..., 3): a surface's light under water relative to a horizontal plate
    facing up (1 for that plate; a camera-facing wall with the sun behind the camera, about 0.6-0.8)."""
    up = irradiance(light, UP)
    out = irradiance(light, normals)
    return out / np.maximum(up, 1e-300).astype(out.dtype)


def pair_shading(light, disparity: np.ndarray, calib, right_disparity: np.ndarray | None = None):
    """:func:`shading` of both views of a rectified pair: the left from its disparity, the right from
    the right view's own (``right_disparity`` in the right view's pixels, holes filled; found from the
    left one when omitted), with the right camera's principal point and the pair's ``doffs``."""
    from aquastereo.geometry import fill_disparity_holes, right_view_disparity
    from aquastereo.sample import Calibration

    if right_disparity is None:
        right_disparity = fill_disparity_holes(right_view_disparity(disparity, doffs=calib.doffs)[0])
    right_rays = Calibration(calib.fx, calib.fy, calib.cx + calib.doffs, calib.cy, calib.baseline, calib.doffs)
    return shading(light, disparity, calib), shading(light, right_disparity, right_rays)


def shading(light, disparity: np.ndarray, calib) -> np.ndarray:
    """Per pixel of a view, :func:`orientation_factor` for its surface normal
    (:func:`aquastereo.geometry.surface_normals` of its disparity), H x W x 3 float32."""
    from aquastereo.geometry import surface_normals

    return orientation_factor(light, surface_normals(disparity, calib)).astype(np.float32, copy=False)
