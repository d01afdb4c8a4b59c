"""One latent noise field per stereo pair: the right view's is the left's, carried along the disparity.

Diffusion turns its initial noise into texture; if the two views start from
independent noise they grow independent textures and the pair stops matching.
So the left view draws a standard normal field and the right view takes, where
it sees what the left sees, the left's noise at the matching position.

The match of a right latent pixel falls between left latent pixels, and
interpolating noise correlates neighbours (a diffusion model turns correlated
noise into blur). The warp here keeps the right field i.i.d. N(0, 1), after
the integral noise of "How I Warped Your Noise" (Chang et al., ICLR 2024),
along the one axis a rectified pair needs:

1. Each left latent value ``x`` is refined into the ``f x f`` image pixels it
   covers (``f``: the VAE's downsampling) by conditional sampling,
   ``u = x / f + (z - mean(z))`` with ``z`` i.i.d. N(0, 1) over the block:
   every ``u`` is N(0, 1), independent of the others, and the block's sum over
   ``f`` gives ``x`` back exactly.
2. Every right image pixel with a match in the left takes the left sub-pixel
   at ``round(x + d)`` on its row; every other right pixel (disoccluded, out
   of frame, no disparity) draws a fresh N(0, 1). Occlusion is so decided per
   image pixel, not per latent block. A left sub-pixel is given to at most
   one right pixel (where the rounding of a slanted surface maps two right
   pixels to one left sub-pixel, the second draws fresh).
3. Each right latent value is its block's sum over ``f``: a sum of ``f^2``
   distinct unit normals, so N(0, 1), and independent of its neighbours,
   which hold other sub-pixels. An integer latent shift gives the left's
   values back unchanged.

The older warp (bilinear between the two nearest left latent values,
renormalised by ``sqrt(w0^2 + w1^2)``) keeps each value N(0, 1) but
correlates neighbours at fractional disparities; it stays as
``warp="bilinear"`` for the benchmark's comparison.

Shapes: noise ``B x C x h x w`` (latent), disparity ``H x W`` (image pixels,
``H = f h``, ``W = f w``).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from .settings import NOISE_WARPS

WARPS = NOISE_WARPS


def latent_disparity(disparity: np.ndarray, factor: int, shape: tuple[int, int], min_share: float = 0.5) -> np.ndarray:
    """Image-pixel disparity to latent pixels: the median of each ``factor x factor`` block, over ``factor``.

    A latent pixel whose block has a finite disparity at fewer than ``min_share`` of its pixels is NaN
    (no match: a disocclusion narrower than the block still counts where it covers most of it).
    ``shape`` is the latent (h, w).
    """
    h, w = shape
    d = np.asarray(disparity, dtype=np.float32)[: h * factor, : w * factor]
    pad_h, pad_w = h * factor - d.shape[0], w * factor - d.shape[1]
    if pad_h or pad_w:
        d = np.pad(d, ((0, pad_h), (0, pad_w)), constant_values=np.nan)
    blocks = d.reshape(h, factor, w, factor).transpose(0, 2, 1, 3).reshape(h, w, factor * factor)
    share = np.isfinite(blocks).mean(axis=2)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN blocks
        out = np.nanmedian(blocks, axis=2)
    out[share < min_share] = np.nan
    return (out / factor).astype(np.float32)


def refine_noise(noise: torch.Tensor, factor: int, generator: torch.Generator) -> torch.Tensor:
    """``B x C x h x w`` unit normals to ``B x C x fh x fw`` unit normals whose ``f x f`` block sums over ``f``
    give ``noise`` back (conditional sampling; step 1 of the module docstring)."""
    b, c, h, w = noise.shape
    z = torch.randn((b, c, h, factor, w, factor), generator=generator, dtype=noise.dtype).to(noise.device)
    z = z - z.mean(dim=(3, 5), keepdim=True)
    u = noise[:, :, :, None, :, None] / factor + z
    return u.reshape(b, c, h * factor, w * factor)


def _sources(disparity: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per right image pixel, the left column it takes (``round(x + d)``) and whether it takes one: matched,
    inside the frame, and the first right pixel of its row to claim that left column."""
    H, W = disparity.shape
    finite = np.isfinite(disparity)
    src = np.rint(np.arange(W, dtype=np.float64)[None, :] + np.where(finite, disparity, 0.0)).astype(np.int64)
    ok = finite & (src >= 0) & (src < width)
    # each left sub-pixel at most once: keep the first right pixel (in row order) that claims a column
    key = np.where(ok, np.arange(H)[:, None] * width + src, -1).ravel()
    order = np.flatnonzero(key >= 0)
    _, first = np.unique(key[order], return_index=True)
    keep = np.zeros(H * W, bool)
    keep[order[first]] = True
    return src, keep.reshape(H, W)


def warp_noise_integral(noise_left: torch.Tensor, right_disparity: np.ndarray, factor: int,
                        generator: torch.Generator) -> tuple[torch.Tensor, np.ndarray]:
    """The right view's noise from the left's, i.i.d. N(0, 1) (see the module docstring).

    ``right_disparity``: H x W in image pixels (NaN: no match), the left source at ``x + d``; H, W
    are the latent size times ``factor``. Returns (noise, the share of each latent pixel's image
    pixels that took the left's noise, h x w).
    """
    b, c, h, w = noise_left.shape
    d = np.asarray(right_disparity, dtype=np.float64)
    if d.shape != (h * factor, w * factor):
        raise ValueError(f"disparity {d.shape} does not match the latent {h}x{w} at factor {factor}")
    fine = refine_noise(noise_left, factor, generator)
    fresh = torch.randn(fine.shape, generator=generator, dtype=fine.dtype).to(fine.device)
    src, keep = _sources(d, w * factor)
    rows = torch.arange(h * factor, device=fine.device)[:, None].expand(h * factor, w * factor)
    cols = torch.from_numpy(np.clip(src, 0, w * factor - 1)).to(fine.device)
    taken = torch.where(torch.from_numpy(keep).to(fine.device)[None, None], fine[:, :, rows, cols], fresh)
    out = taken.reshape(b, c, h, factor, w, factor).sum(dim=(3, 5)) / factor
    share = keep.reshape(h, factor, w, factor).mean(axis=(1, 3))
    return out, share


def warp_noise_bilinear(noise_left: torch.Tensor, right_disparity_latent: np.ndarray,
                        generator: torch.Generator) -> tuple[torch.Tensor, np.ndarray]:
    """The older warp, kept for comparison: bilinear between the two nearest left values, renormalised.

    ``right_disparity_latent``: h x w in latent pixels (NaN: no match). Each value is N(0, 1) but
    neighbours correlate at fractional disparities. Returns (noise, matched mask h x w).
    """
    b, c, h, w = noise_left.shape
    d = torch.from_numpy(np.nan_to_num(right_disparity_latent, nan=-1e9)).to(noise_left.device)
    xs = torch.arange(w, device=noise_left.device, dtype=torch.float32)[None, :] + d
    x0 = torch.floor(xs)
    t = (xs - x0)
    matched = (xs >= 0) & (xs <= w - 1) & torch.from_numpy(np.isfinite(right_disparity_latent)).to(noise_left.device)
    x0i = x0.clamp(0, w - 1).long()
    x1i = (x0i + 1).clamp(max=w - 1)
    rows = torch.arange(h, device=noise_left.device)[:, None].expand(h, w)
    a = noise_left[:, :, rows, x0i]
    bb = noise_left[:, :, rows, x1i]
    w0, w1 = (1 - t), t
    same = x1i == x0i  # at the right edge both taps are one pixel: a copy
    w1 = torch.where(same, torch.zeros_like(w1), w1)
    w0 = torch.where(same, torch.ones_like(w0), w0)
    mixed = (w0 * a + w1 * bb) / torch.sqrt(w0 ** 2 + w1 ** 2)
    fresh = torch.randn(noise_left.shape, generator=generator, device=noise_left.device, dtype=noise_left.dtype)
    out = torch.where(matched[None, None], mixed.to(noise_left.dtype), fresh)
    return out, matched.cpu().numpy()


def warp_noise(noise_left: torch.Tensor, right_disparity: np.ndarray, factor: int, generator: torch.Generator,
               warp: str = "integral") -> tuple[torch.Tensor, np.ndarray]:
    """The right view's noise by ``warp`` (``integral`` or ``bilinear``) from image-pixel disparity; returns
    (noise, the share of each latent pixel that took the left's noise, h x w: 0 or 1 for bilinear)."""
    if warp not in WARPS:
        raise ValueError(f"warp must be one of {WARPS}, got {warp!r}")
    if warp == "integral":
        return warp_noise_integral(noise_left, right_disparity, factor, generator)
    right, matched = warp_noise_bilinear(noise_left, latent_disparity(right_disparity, factor, noise_left.shape[-2:]),
                                         generator)
    return right, matched.astype(np.float64)


def pair_noise(shape: tuple[int, int, int, int], right_disparity: np.ndarray | None, factor: int, seed: int,
               shared: bool = True, warp: str = "integral") -> tuple[torch.Tensor, torch.Tensor, float]:
    """(left noise, right noise, share of the right view's pixels that took the left's noise), seeded.

    ``right_disparity``: H x W image pixels. ``shared=False`` gives independent noise for the right
    view (the ablation); ``warp`` is ``integral`` (i.i.d.) or ``bilinear`` (the older warp).
    """
    if warp not in WARPS:
        raise ValueError(f"warp must be one of {WARPS}, got {warp!r}")
    gen = torch.Generator().manual_seed(int(seed))
    left = torch.randn(shape, generator=gen)
    if not shared or right_disparity is None:
        return left, torch.randn(shape, generator=gen), 0.0
    right, share = warp_noise(left, right_disparity, factor, gen, warp)
    return left, right, float(np.mean(share))
