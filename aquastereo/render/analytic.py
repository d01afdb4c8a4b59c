"""The analytic renderer: the revised underwater image formation model, per pixel, in torch.

Akkaynak & Treibitz (2018)::

    I = J * exp(-beta_D * r) + B_inf * (1 - exp(-beta_B * r))

with r the range along each pixel's ray. It is the fast path and the
cross-check for the volumetric renderer. Lighting follows the same treatment
as the Mitsuba scene (see :mod:`aquastereo.render`): the clean linear image is
the surface radiance under daylight, scaled by the daylight left at the
camera depth; artificial lights on the rig add ``albedo * spot_power *
exp(-c r) / r^2`` times a cosine-power beam, their light travelling out and
back through the water. Backscatter of the artificial lights is not modelled
here (it needs the volume integral; use the Mitsuba renderer).

The right view is the left view's surface seen from the right camera: its
range comes from the right-view disparity found by
:func:`aquastereo.geometry.right_view_disparity`, its radiance is the left
texture at the matching left column, so the pair agrees with the disparity
by construction. Disoccluded right pixels take the clean right photo's
colour at the farther neighbouring range, and are flagged in ``right_valid``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import depth_to_range, disparity_to_depth, fill_disparity_holes, right_view_disparity
from ..media.optics import WaterOptics
from ..sample import Calibration


def backscatter(rng: torch.Tensor, beta_b: torch.Tensor, b_inf: torch.Tensor) -> torch.Tensor:
    """Veiling light ``B_inf * (1 - exp(-beta_B r))``.

    Args:
        rng: B x 1 x H x W range in metres (inf = open water).
        beta_b, b_inf: B x 3 per-band coefficients.

    Returns:
        B x 3 x H x W.
    """
    return b_inf[:, :, None, None] * -torch.expm1(-beta_b[:, :, None, None] * rng)


def revised_model(
    radiance: torch.Tensor, rng: torch.Tensor, beta_d: torch.Tensor, beta_b: torch.Tensor, b_inf: torch.Tensor
) -> torch.Tensor:
    """Apply the revised model to surface radiance J.

    Args:
        radiance: B x 3 x H x W scene-linear J.
        rng: B x 1 x H x W range (metres); inf where the ray meets no surface.
        beta_d, beta_b, b_inf: B x 3.

    Returns:
        B x 3 x H x W linear radiance at the camera.
    """
    direct = radiance * torch.exp(-beta_d[:, :, None, None] * rng)
    direct = torch.where(torch.isfinite(rng), direct, torch.zeros_like(direct))
    return direct + backscatter(rng, beta_b, b_inf)


def surface_radiance(
    albedo: torch.Tensor, rng: torch.Tensor, beam_cos: torch.Tensor, optics: WaterOptics,
    lights: str, spot_power: float,
) -> torch.Tensor:
    """J for each pixel under the chosen lights. Shapes: B x 3 x H x W, B x 1 x H x W twice -> B x 3 x H x W."""
    out = torch.zeros_like(albedo)
    if "sun" in lights:
        out = out + albedo * torch.tensor(optics.sun_at_depth, dtype=albedo.dtype).view(1, 3, 1, 1)
    if "spot" in lights:
        c = torch.tensor(optics.c, dtype=albedo.dtype).view(1, 3, 1, 1)
        r = torch.clamp(rng, min=0.05)
        # Out through the water (the camera-side leg is beta_D in the model): exp(-c r) / r^2, beam cos^4.
        out = out + albedo * spot_power * torch.exp(-c * r) / r**2 * beam_cos.clamp(min=0) ** 4
    return out


@dataclass
class AnalyticRender:
    """Linear left/right images (H x W x 3), ranges (H x W, metres) and the right view's coverage."""

    left: np.ndarray
    right: np.ndarray
    left_range: np.ndarray
    right_range: np.ndarray
    right_valid: np.ndarray


def _beam_cos(h: int, w: int, calib: Calibration) -> np.ndarray:
    u = (np.arange(w) - calib.cx) / calib.fx
    v = (np.arange(h) - calib.cy) / calib.fy
    return (1.0 / np.sqrt(1 + u[None, :] ** 2 + v[:, None] ** 2)).astype(np.float32)


def render_pair_analytic(
    left_linear: np.ndarray, right_linear: np.ndarray, disparity: np.ndarray, calib: Calibration,
    optics: WaterOptics, lights: str = "sun", spot_power: float = 1.0,
) -> AnalyticRender:
    """Render a pair through the water with the revised model.

    Args:
        left_linear, right_linear: H x W x 3 scene-linear clean images.
        disparity: H x W left disparity (NaN holes are filled from the farther side for rendering).
        calib: the pair's calibration.
    """
    h, w = disparity.shape
    d_fill = fill_disparity_holes(disparity)
    z_left = disparity_to_depth(d_fill, calib)
    r_left = depth_to_range(z_left, calib)
    d_right, x_src = right_view_disparity(d_fill)
    right_valid = np.isfinite(d_right)
    # Disoccluded right pixels: range of the farther neighbouring surface along the row.
    d_right_filled = fill_disparity_holes(d_right) if right_valid.any() else d_fill
    # The right camera's rays: same intrinsics, shifted by doffs in x (Middlebury geometry).
    z_right = disparity_to_depth(d_right_filled, calib)
    right_calib = Calibration(calib.fx, calib.fy, calib.cx + calib.doffs, calib.cy, calib.baseline, 0.0)
    r_right = depth_to_range(z_right, right_calib)
    # Right radiance: the left texture at the source column (bilinear along the row).
    xs = np.where(right_valid, x_src, 0.0)
    x0 = np.clip(np.floor(xs).astype(int), 0, w - 1)
    x1 = np.clip(x0 + 1, 0, w - 1)
    t = (xs - x0)[..., None]
    rows = np.arange(h)[:, None]
    tex_right = (1 - t) * left_linear[rows, x0] + t * left_linear[rows, x1]
    tex_right = np.where(right_valid[..., None], tex_right, right_linear)

    to_t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    albedo = torch.stack([to_t(left_linear).permute(2, 0, 1), to_t(tex_right).permute(2, 0, 1)])
    rng = torch.stack([to_t(r_left)[None], to_t(r_right)[None]])
    beam = torch.stack([to_t(_beam_cos(h, w, calib))[None], to_t(_beam_cos(h, w, right_calib))[None]])
    coeff = lambda v: torch.tensor([v, v], dtype=torch.float32)  # noqa: E731
    j = surface_radiance(albedo, rng, beam, optics, lights, spot_power)
    # Veiling light is daylight scattered by the water: none without the sun.
    b_inf = coeff(optics.b_inf) if "sun" in lights else torch.zeros(2, 3)
    out = revised_model(j, rng, coeff(optics.beta_d), coeff(optics.beta_b), b_inf)
    out = out.permute(0, 2, 3, 1).numpy()
    return AnalyticRender(out[0], out[1], r_left, r_right, right_valid)
