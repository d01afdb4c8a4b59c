"""The LR-consistency module (the paper's Sec. 3, "Coherence-Enhanced Consistency").

The ControlNet sees both views' control images, which agree by construction,
but it turns them into residuals independently per view, so the guidance each
view's UNet gets can differ at the same surface. The module ties the right
view's residuals to the left's (the left is the reference view, as for the
shared noise and the cross-view attention).

For each right position ``i`` it samples candidate left positions along the
epipolar line (the same row) around the coarse disparity prior,
``j = x_i + d_i + o`` for offsets ``o`` in ``-K..K``: the prior's match
(o = 0) is the positive, the others are negatives. Each candidate is scored
with the paper's disparity-aware similarity of patch features::

    s_ij = lambda * cos(f_i^R, f_j^L) + (1 - lambda) * exp(-|d_i - d_j| / tau)

(``d_j``: the left view's prior at ``j``). ``tau`` and the search range are
settings in image pixels (``tau_px``, ``search_px``), the same at every
residual level: a level with factor ``f`` (image pixels per residual pixel)
measures ``|d_i - d_j|`` in image pixels and searches ``K = max(1,
round(search_px / f))`` of its own pixels each side. One attention pass over
the candidates, ``a_ij = softmax_j(s_ij / T)``, gives the share ``a_i+`` of
attention on the positive; the mask is that share above chance,
``m_i = clip((a_i+ - 1/n) / (1 - 1/n), 0, 1)`` with ``n`` the candidates
inside the frame (``2K + 1`` away from its edges; 0 where only the match
is): an absolute confidence (0 when the candidates cannot be told
apart, 1 when all attention is on the match), not scaled by the image's
best location. The right residual becomes
``(1 - m_i) r_i^R + m_i r^L(x_i + d_i)`` (the left residual at the prior's
match, read linearly between columns): where the geometry and the features
agree, the right view is guided as the left is at the same surface.
Positions without a prior keep their residual. The module has no learned
weights (the paper gives none); ``lam``, ``tau_px``, ``temperature`` and
``search_px`` are settings, recorded with every sample.

Features are the residuals averaged over 3 x 3 patches. Shapes: residuals
``B x C x h x w`` with B = [left, right] pairs; disparity maps in image pixels,
H x W.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .noise import latent_disparity
from .settings import LRSettings


def search_offsets(search_px: float, factor: int) -> int:
    """K, the candidates each side at a residual level of ``factor`` image pixels per pixel."""
    return max(1, int(round(search_px / factor)))


def _attend(f_ref: torch.Tensor, f_other: torch.Tensor, r_other: torch.Tensor, d_ref: torch.Tensor,
            d_other: torch.Tensor, s: LRSettings, factor: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(confidence h x w, attended residual C x h x w) of the reference (right) view's positions.

    ``d_ref``/``d_other`` are in this level's pixels; ``factor`` converts them to image pixels."""
    c, h, w = f_ref.shape
    known = torch.isfinite(d_ref)
    dref = torch.nan_to_num(d_ref, nan=0.0)
    base = torch.arange(w, dtype=torch.float32, device=dref.device)[None, :] + dref
    fr = F.normalize(f_ref, dim=0)
    fo = F.normalize(f_other, dim=0)
    rows = torch.arange(h, device=dref.device)[:, None].expand(h, w)
    scores, inside_all = [], []
    k_side = search_offsets(s.search_px, factor)
    tau = s.tau_px / factor  # in this level's pixels: exp(-|d_i - d_j| / tau) with both in image pixels
    for o in range(-k_side, k_side + 1):
        j = torch.round(base + o).long()
        inside = (j >= 0) & (j < w)
        jc = j.clamp(0, w - 1)
        cos = (fr * fo[:, rows, jc]).sum(0)
        geo = torch.exp(-torch.abs(dref - torch.nan_to_num(d_other[rows, jc], nan=1e6)) / tau)
        score = s.lam * cos + (1 - s.lam) * geo
        scores.append(torch.where(inside, score, torch.full_like(score, -1e4)))
        inside_all.append(inside)
    attn = torch.softmax(torch.stack(scores) / s.temperature, 0)  # (2K+1) x h x w
    # the left residual at the prior's match itself (linear between columns): the neighbours on the
    # same surface score as high as the match, so an attention-weighted mix would blur it
    x0 = torch.floor(base).clamp(0, w - 1)
    t = (base - x0).clamp(0, 1)
    x0i = x0.long()
    x1i = (x0i + 1).clamp(max=w - 1)
    attended = (1 - t) * r_other[:, rows, x0i] + t * r_other[:, rows, x1i]
    known = known & (base >= 0) & (base <= w - 1)
    n = torch.stack(inside_all).sum(0).float()  # the candidates inside the frame
    chance = 1.0 / n.clamp_min(1)
    conf = torch.where(n > 1, (attn[k_side] - chance) / (1.0 - chance).clamp_min(1e-6), torch.zeros_like(n))
    conf = conf.clamp(0, 1)  # above chance: absolute, not scaled per image
    return torch.where(known, conf, torch.zeros_like(conf)), attended


def modulate_residuals(residuals: list[torch.Tensor], left_disparity: np.ndarray, right_disparity: np.ndarray,
                       image_size: tuple[int, int], settings: LRSettings,
                       cache: dict | None = None) -> tuple[list[torch.Tensor], float]:
    """Tie each pair's right residual to the left's (see the module docstring); returns them and the mean mask.

    ``cache``: a dict the caller keeps for one pair's denoising steps, holding each level's latent
    disparities (they depend on the pair and the level, not on the step); None: made for this call.
    """
    out, means = [], []
    cache = {} if cache is None else cache
    for r in residuals:
        h, w = r.shape[-2:]
        factor = image_size[0] // h
        key = (h, w, str(r.device))
        if key not in cache:
            cache[key] = (torch.from_numpy(latent_disparity(left_disparity, factor, (h, w))).to(r.device),
                          torch.from_numpy(latent_disparity(right_disparity, factor, (h, w))).to(r.device))
        d_l, d_r = cache[key]
        rf = r.float()
        feats = F.avg_pool2d(rf, 3, stride=1, padding=1, count_include_pad=False)
        new = rf.clone()
        for k in range(0, r.shape[0], 2):
            m, attended = _attend(feats[k + 1], feats[k], rf[k], d_r, d_l, settings, factor)
            new[k + 1] = (1 - m) * rf[k + 1] + m * attended
            means.append(float(m.mean()))
        out.append(new.to(r.dtype))
    return out, float(np.mean(means)) if means else 0.0
