"""Stereo geometry: disparity, depth and range; warping; occlusion; LR consistency.

All functions take NumPy arrays (H x W, or H x W x 3 images) unless they say
torch; disparity follows ``x_right = x_left - d`` and is NaN where unknown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .errors import InputError
from .sample import Calibration

#: A channel differing by more than this (sRGB, [0, 1]) is a broken pixel.
BREAK_THRESHOLD = 0.1


def _depth64(disparity: np.ndarray, calib: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """``z = fx b / (d + doffs)`` in float64, NaN where ``d + doffs`` is not positive; and that validity."""
    d = np.asarray(disparity, dtype=np.float64) + calib.doffs
    valid = np.isfinite(d) & (d > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(valid, calib.fx * calib.baseline / np.where(valid, d, 1.0), np.nan), valid


def disparity_to_depth(disparity: np.ndarray, calib: Calibration) -> np.ndarray:
    """Planar depth z (metres) from left disparity: ``z = fx * b / (d + doffs)``.

    Non-positive ``d + doffs`` and NaN give NaN.
    """
    return _depth64(disparity, calib)[0].astype(np.float32)


def disparity_to_points(disparity: np.ndarray, calib: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Points of the left camera frame for every pixel, and which are valid.

    Args:
        disparity: H x W left disparity (pixels), NaN unknown.
        calib: the pair's calibration (``doffs`` honoured).

    Returns:
        (points H x W x 3 float64, valid H x W bool); invalid points are NaN.
    """
    disp = np.asarray(disparity, dtype=np.float64)
    if disp.ndim != 2:
        raise InputError(f"disparity must be H x W, got shape {disp.shape}")
    h, w = disp.shape
    z, valid = _depth64(disp, calib)
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    x = (u - calib.cx) / calib.fx * z
    y = (v - calib.cy) / calib.fy * z
    return np.stack([x, y, z], axis=-1), valid


def depth_to_disparity(depth: np.ndarray, calib: Calibration) -> np.ndarray:
    """Left disparity (pixels) from planar depth z (metres); NaN where z <= 0."""
    z = np.asarray(depth, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(z > 0, calib.fx * calib.baseline / z - calib.doffs, np.nan)
    return d.astype(np.float32)


def check_sign(disparity: np.ndarray, where: str) -> None:
    """Refuse disparity that is mostly negative: the other sign convention (x_right = x_left + d).

    Raises :class:`~aquastereo.errors.InputError` naming ``where``.
    """
    d = np.asarray(disparity)[np.isfinite(disparity)]
    if d.size and np.count_nonzero(d < 0) > d.size / 2:
        raise InputError(f"{where}: disparity is mostly negative: wrong sign convention? "
                         "expected x_right = x_left - d with d >= 0")


def clean_ground_truth(disparity: np.ndarray, where: str) -> tuple[np.ndarray, dict[str, int]]:
    """Mask unusable ground truth and count it, per kind; never fatal for a few pixels.

    Mostly-negative disparity is refused (the other sign convention, see ``check_sign``);
    otherwise negative and infinite values become NaN (not counted by any protocol).
    Matches that fall outside the right image are kept: benchmarks count them.
    Returns the cleaned disparity and the counts.
    """
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim == 3:
        d = d[..., 0]
    check_sign(d, where)
    finite = np.isfinite(d)
    counts = {"inf": int(np.count_nonzero(np.isinf(d))), "negative": int(np.count_nonzero(finite & (d < 0)))}
    return np.where(finite & (d >= 0), d, np.nan).astype(np.float32), counts


def ray_norm(height: int, width: int, calib: Calibration) -> np.ndarray:
    """Per-pixel ``sqrt(1 + ((u-cx)/fx)^2 + ((v-cy)/fy)^2)``: range over depth. H x W."""
    u = (np.arange(width, dtype=np.float64) - calib.cx) / calib.fx
    v = (np.arange(height, dtype=np.float64) - calib.cy) / calib.fy
    return np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)


def pixel_rays(height: int, width: int, calib: Calibration) -> np.ndarray:
    """Each pixel centre's ray ``((u - cx) / fx, (v - cy) / fy, 1)`` (unit depth, not unit length). H x W x 3."""
    u = (np.arange(width, dtype=np.float64) - calib.cx) / calib.fx
    v = (np.arange(height, dtype=np.float64) - calib.cy) / calib.fy
    d = np.empty((height, width, 3))
    d[..., 0], d[..., 1], d[..., 2] = u[None, :], v[:, None], 1.0
    return d


def ray_directions(height: int, width: int, calib: Calibration) -> np.ndarray:
    """Unit view direction of each pixel centre in the camera frame (x right, y down, z forward). H x W x 3."""
    d = pixel_rays(height, width, calib)
    d /= np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + 1.0)[..., None]
    return d


def depth_to_range(depth: np.ndarray, calib: Calibration) -> np.ndarray:
    """Distance along each pixel's ray from planar depth. H x W -> H x W."""
    depth = np.asarray(depth, dtype=np.float32)
    return depth * ray_norm(depth.shape[0], depth.shape[1], calib)


def range_to_depth(rng: np.ndarray, calib: Calibration) -> np.ndarray:
    """Planar depth from the distance along each pixel's ray. H x W -> H x W."""
    rng = np.asarray(rng, dtype=np.float32)
    return rng / ray_norm(rng.shape[0], rng.shape[1], calib)


def backward_warp(image: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """Sample the right view at ``x - d``: the right image seen from the left.

    Args:
        image: B x C x H x W right-view tensor.
        disparity: B x 1 x H x W left disparity (NaN allowed; gives NaN out).

    Returns:
        B x C x H x W; pixels sampled outside the image are NaN.
    """
    b, _, h, w = image.shape
    xs = torch.arange(w, dtype=image.dtype, device=image.device).view(1, 1, 1, w)
    ys = torch.arange(h, dtype=image.dtype, device=image.device).view(1, 1, h, 1)
    x_src = xs - disparity
    grid_x = 2.0 * (x_src + 0.5) / w - 1.0
    grid_y = (2.0 * (ys + 0.5) / h - 1.0).expand_as(grid_x)
    grid = torch.stack([grid_x[:, 0], grid_y[:, 0]], dim=-1)
    finite = torch.isfinite(grid).all(dim=-1, keepdim=True)
    out = F.grid_sample(
        image, torch.where(finite, grid, torch.zeros_like(grid)),
        mode="bilinear", padding_mode="border", align_corners=False,
    )
    inside = finite[..., 0] & (x_src[:, 0] >= -0.5) & (x_src[:, 0] <= w - 0.5)
    return torch.where(inside[:, None], out, torch.full_like(out, float("nan")))


def warp_right_to_left(right: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`backward_warp` for one H x W x C image."""
    img = torch.from_numpy(np.ascontiguousarray(right, dtype=np.float32)).permute(2, 0, 1)[None]
    disp = torch.from_numpy(np.ascontiguousarray(disparity, dtype=np.float32))[None, None]
    return backward_warp(img, disp)[0].permute(1, 2, 0).numpy()


def occlusion_mask(disparity: np.ndarray) -> np.ndarray:
    """Left pixels hidden in the right view, found from the left disparity alone.

    A left pixel at x lands at ``x - d`` in the right view; it is occluded when
    another left pixel further right (x' > x) lands within half a pixel of it
    and is nearer the camera (larger disparity). Scanning each row from the
    right with a running minimum of the landing position finds exactly those.

    Returns an H x W bool mask, True where occluded. NaN disparity is neither
    occluded nor occluding.
    """
    disp = np.asarray(disparity, dtype=np.float64)
    h, w = disp.shape
    x = np.arange(w, dtype=np.float64)[None, :]
    land = np.where(np.isfinite(disp), x - disp, np.inf)
    # Minimum landing position over strictly-right pixels, via a reversed cumulative min.
    rev = np.minimum.accumulate(land[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([rev[:, 1:], np.full((h, 1), np.inf)], axis=1)
    return np.isfinite(disp) & (right_min < land + 0.5)


@dataclass(frozen=True)
class LRConsistency:
    """How well the right view, warped by the disparity, reproduces the left.

    ``warp_error``: mean absolute difference over the pixels counted (sRGB [0, 1]).
    ``break_px``: per 100 counted pixels, how many differ by more than
    :data:`BREAK_THRESHOLD` in any channel. ``n``: pixels counted.
    """

    warp_error: float
    break_px: float
    n: int

    def to_dict(self) -> dict[str, float]:
        return {"warp_error": self.warp_error, "break_px": self.break_px, "n": self.n}


def lr_consistency(
    left: np.ndarray,
    right: np.ndarray,
    disparity: np.ndarray,
    valid: np.ndarray | None = None,
) -> LRConsistency:
    """Warp error and Break px of a pair (see :class:`LRConsistency`).

    Counts pixels with finite disparity, inside ``valid`` when given (use it
    for disocclusions found by the renderer), not occluded according to
    :func:`occlusion_mask`, and whose warp lands inside the right image.

    Args:
        left, right: H x W x 3 sRGB in [0, 1].
        disparity: H x W left disparity.
        valid: optional H x W bool.
    """
    warped = warp_right_to_left(right, disparity)
    mask = np.isfinite(disparity) & ~occlusion_mask(disparity) & np.isfinite(warped).all(axis=2)
    if valid is not None:
        mask &= np.asarray(valid, dtype=bool)
    n = int(mask.sum())
    if n == 0:
        return LRConsistency(float("nan"), float("nan"), 0)
    diff = np.abs(warped[mask] - np.asarray(left, dtype=np.float32)[mask])
    return LRConsistency(
        warp_error=float(diff.mean()),
        break_px=float(100.0 * np.mean((diff > BREAK_THRESHOLD).any(axis=1))),
        n=n,
    )


def right_view_disparity(
    disparity: np.ndarray, max_ratio: float = 1.1, max_span: float = 4.0, doffs: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The right view's disparity, by rasterising the left disparity row by row.

    Neighbouring left pixels on one surface (depth ratio below ``max_ratio``:
    the ratio of ``d + doffs``, which is inverse depth, exactly as the
    mesh's cut test) form a segment that lands at ``x - d`` in the
    right view; segments are scanned into right pixel centres with linear
    interpolation and a z-buffer (the largest disparity, the nearest surface,
    wins). Segments longer than ``max_span`` right pixels are grazing and cut.
    Right pixels no segment covers are disoccluded.

    Args:
        disparity: H x W left disparity (NaN unknown).
        doffs: the calibration's principal-point offset (px): ``z = fx b / (d + doffs)``.

    Returns:
        ``(d_right, x_left)``: H x W right disparity (NaN where disoccluded) and,
        per right pixel, the sub-pixel left column it sees (NaN where none);
        a right pixel at ``u`` sees left column ``u + d_right``.
    """
    d = np.asarray(disparity, dtype=np.float64)
    h, w = d.shape
    d_right = np.empty((h, w), np.float32)
    x_left = np.empty((h, w), np.float32)
    rows = max(1, BAND_PIXELS // max(w, 1))  # rows are independent: bands keep the temporaries small
    for y in range(0, h, rows):
        band = slice(y, y + rows)
        d_right[band], x_left[band] = _right_view_band(d[band], max_ratio, max_span, doffs)
    return d_right, x_left


#: Row-independent image work (:func:`right_view_disparity`) is done in bands of about this many pixels.
BAND_PIXELS = 1 << 18


def _right_view_band(d: np.ndarray, max_ratio: float, max_span: float, doffs: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`right_view_disparity` of a band of rows (float64 disparity in)."""
    h, w = d.shape
    d0, d1 = d[:, :-1], d[:, 1:]
    x0 = np.arange(w - 1, dtype=np.float64)[None, :]
    xr0, xr1 = x0 - d0, x0 + 1 - d1
    with np.errstate(invalid="ignore", divide="ignore"):
        i0, i1 = d0 + doffs, d1 + doffs  # inverse depth, up to fx b
        same = np.isfinite(d0) & np.isfinite(d1) & (np.maximum(i0, i1) <= max_ratio * np.minimum(i0, i1))
    span = xr1 - xr0
    ok = same & (span > 0) & (span <= max_span)
    rows, cols = np.nonzero(ok)
    a, b = xr0[rows, cols], xr1[rows, cols]
    da, db = d0[rows, cols], d1[rows, cols]
    # Candidate right pixels of every segment: integer u in [a, b], at most max_span + 1 of them.
    flats, ds, xs = [], [], []
    for k in range(int(np.ceil(max_span)) + 1):
        u = np.ceil(a) + k
        sel = np.flatnonzero((u <= b) & (u >= 0) & (u <= w - 1))
        t = (u[sel] - a[sel]) / (b[sel] - a[sel])
        flats.append(rows[sel] * w + u[sel].astype(np.int64))
        ds.append(da[sel] + t * (db[sel] - da[sel]))
        xs.append(cols[sel] + t)
    flat, du, xl = np.concatenate(flats), np.concatenate(ds), np.concatenate(xs)
    best = np.full(h * w, -np.inf)
    np.maximum.at(best, flat, du)  # z-buffer: the nearest surface wins
    xsrc = np.full(h * w, np.nan)
    win = du >= best[flat]
    xsrc[flat[win]] = xl[win]
    d_right = np.where(np.isfinite(best), best, np.nan).reshape(h, w).astype(np.float32)
    return d_right, xsrc.reshape(h, w).astype(np.float32)


def seen_by_both(disparity: np.ndarray, right_valid: np.ndarray) -> np.ndarray:
    """Left pixels with ground truth that the right camera sees, H x W bool.

    Known, not occluded (:func:`occlusion_mask`), and landing (at ``x - d``,
    rounded) on a right pixel that ``right_valid`` marks as covered.
    """
    d = np.asarray(disparity)
    h, w = d.shape
    valid = np.isfinite(d) & ~occlusion_mask(d)
    xr = np.round(np.arange(w)[None, :] - np.nan_to_num(d, nan=-1e9)).astype(np.int64)
    inside = (xr >= 0) & (xr < w)
    rows = np.broadcast_to(np.arange(h)[:, None], d.shape)
    lands = np.zeros_like(valid)
    lands[inside] = np.asarray(right_valid)[rows[inside], xr[inside]]
    return valid & lands


def fill_background(disparity: np.ndarray, holes: np.ndarray | None = None,
                    empty_rows: str = "nearest") -> tuple[np.ndarray, int]:
    """Fill holes along each row with the farther (smaller) of the two nearest known values.

    The KITTI devkit's rule for predictions, and the right guess for holes in
    ground truth, which are mostly occluded background: gaps between known
    pixels take the smaller bounding value, gaps at a row's ends the nearest
    value. ``holes`` defaults to non-finite or negative values. Rows with no
    known pixel copy the nearest row that has one (``empty_rows="nearest"``,
    the devkit's vertical extrapolation) or take the map's smallest known
    value (``"min"``); a map with no known pixel becomes zeros.
    Returns the filled H x W float32 map and how many pixels were filled.
    """
    d = np.asarray(disparity, dtype=np.float32)
    if holes is None:
        holes = ~np.isfinite(d) | (d < 0)
    n = int(holes.sum())
    if n == 0:
        return d.copy(), 0
    if n == d.size:
        return np.zeros_like(d), n
    h, w = d.shape
    idx = np.arange(w)[None, :].repeat(h, 0)
    prev = np.maximum.accumulate(np.where(holes, -1, idx), axis=1)
    nxt = np.minimum.accumulate(np.where(holes, w, idx)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    left = np.where(prev >= 0, d[rows, np.clip(prev, 0, w - 1)], np.inf)
    right = np.where(nxt < w, d[rows, np.clip(nxt, 0, w - 1)], np.inf)
    out = np.where(holes, np.minimum(left, right), d)
    empty = ~np.isfinite(out).any(axis=1) if empty_rows == "nearest" else ~np.isfinite(out)
    if empty.any():
        if empty_rows == "nearest":
            good = np.flatnonzero(~empty)
            out = out[good[np.abs(np.arange(h)[:, None] - good[None, :]).argmin(axis=1)]]
        else:
            out = np.where(empty, np.min(d[~holes]), out)
    return out.astype(np.float32), n


def fill_disparity_holes(disparity: np.ndarray) -> np.ndarray:
    """NaN ground truth filled by :func:`fill_background` (rows without a value take the smallest disparity).

    Used only to give a renderer a closed surface; the ground truth keeps its NaN.
    """
    d = np.asarray(disparity, dtype=np.float32)
    return fill_background(d, holes=~np.isfinite(d), empty_rows="min")[0]


def surface_normals(disparity: np.ndarray, calib: Calibration, jump: float = 0.02, smooth_px: float = 1.0) -> np.ndarray:
    """Unit surface normals (H x W x 3, camera frame: x right, y down, z forward), facing the camera.

    The disparity (holes filled from the farther side) is lifted to points, smoothed over
    ``smooth_px``, and each normal is the cross product of the points' gradients along the rows and
    columns. Where the surface breaks (disparity, linear on any plane, bends by more than
    ``jump`` of itself plus half a pixel between neighbours) the normal is the one facing the camera
    along the pixel's ray: the pixel belongs to one side of a depth edge, not to a surface seen
    edge-on.
    """
    from scipy.ndimage import gaussian_filter, maximum_filter

    d = fill_disparity_holes(np.asarray(disparity, dtype=np.float32))
    points, finite = disparity_to_points(d, calib)
    h, w = d.shape
    facing = -ray_directions(h, w, calib)
    if not finite.all():  # what the filled disparity still lacks: far along its ray
        far = float(points[..., 2][finite].max()) if finite.any() else 1.0
        points = np.where(finite[..., None], points, pixel_rays(h, w, calib) * far)
    if smooth_px > 0:
        points = np.stack([gaussian_filter(points[..., k], smooth_px, mode="nearest") for k in range(3)], axis=-1)
    du = np.gradient(points, axis=1)
    dv = np.gradient(points, axis=0)
    n = np.cross(dv, du)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
    n = np.where((np.einsum("hwk,hwk->hw", n, points) > 0)[..., None], -n, n)   # facing the camera
    bend = np.zeros(d.shape)
    bend[1:-1, :] = np.abs(d[2:, :] - 2 * d[1:-1, :] + d[:-2, :])
    bend[:, 1:-1] = np.maximum(bend[:, 1:-1], np.abs(d[:, 2:] - 2 * d[:, 1:-1] + d[:, :-2]))
    edge = maximum_filter(bend > jump * np.abs(d) + 0.5, size=3)
    bad = edge | ~finite | ~np.isfinite(n).all(axis=-1)
    return np.where(bad[..., None], facing, n).astype(np.float32)
