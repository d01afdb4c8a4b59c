"""One latent noise field per stereo pair: the right view's is the left's, warped by the disparity.

Diffusion turns its initial noise into texture; if the two views start from
independent noise they grow independent textures and the pair stops matching.
So the left view draws a standard normal field and the right view takes, at
each latent pixel it shares with the left, the left's noise at the matching
position ``x_left = x_right + d_right / factor`` (``factor``: the VAE's
downsampling). The match falls between latent pixels; plain bilinear
interpolation would shrink the variance there (a mix of independent normals
has variance ``sum w^2 < 1``), so the interpolated value is renormalised by
``sqrt(sum w^2)``: every warped value is again exactly N(0, 1), and an integer
shift copies the left noise unchanged. Right pixels without a match
(disoccluded, or with no disparity) draw fresh noise.

Shapes: noise ``B x C x h x w`` (latent), disparity ``H x W`` (image pixels).
"""

from __future__ import annotations

import numpy as np
import torch


def latent_disparity(disparity: np.ndarray, factor: int, shape: tuple[int, int]) -> np.ndarray:
    """Image-pixel disparity to latent pixels: the median of each ``factor x factor`` block, over ``factor``.

    Blocks without any finite disparity are NaN. ``shape`` is the latent (h, w).
    """
    h, w = shape
    d = np.asarray(disparity, dtype=np.float32)[: h * factor, : w * factor]
    pad_h, pad_w = h * factor - d.shape[0], w * factor - d.shape[1]
    if pad_h or pad_w:
        d = np.pad(d, ((0, pad_h), (0, pad_w)), constant_values=np.nan)
    blocks = d.reshape(h, factor, w, factor).transpose(0, 2, 1, 3).reshape(h, w, factor * factor)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN blocks
            out = np.nanmedian(blocks, axis=2)
    return (out / factor).astype(np.float32)


def warp_noise_to_right(noise_left: torch.Tensor, right_disparity_latent: np.ndarray,
                        generator: torch.Generator) -> tuple[torch.Tensor, np.ndarray]:
    """The right view's noise from the left's (see the module docstring). Returns (noise, matched mask).

    ``right_disparity_latent``: h x w, the right view's disparity in latent pixels (NaN: no match),
    the left source at ``x + d``.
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


def pair_noise(shape: tuple[int, int, int, int], right_disparity_latent: np.ndarray | None, seed: int,
               shared: bool = True) -> tuple[torch.Tensor, torch.Tensor, float]:
    """(left noise, right noise, share of right latent pixels matched) for one pair, seeded.

    ``shared=False`` gives independent noise for the right view (the ablation).
    """
    gen = torch.Generator().manual_seed(int(seed))
    left = torch.randn(shape, generator=gen)
    if not shared or right_disparity_latent is None:
        return left, torch.randn(shape, generator=gen), 0.0
    right, matched = warp_noise_to_right(left, right_disparity_latent, gen)
    return left, right, float(matched.mean())
