"""Cross-view attention: the right view's self-attention also looks at the left view's tokens.

Installed on the UNet's self-attention layers (``attn1``) only. The batch
holds pairs, left at even and right at odd positions; a left token attends
to its own view (the left is generated as a single image would be), a right
token attends to its own view and to the left's tokens, so it can copy the
left's texture where the two show the same surface. The layer's own
projections are used, so no weights are added.

For a rectified pair a right pixel's match lies on its own row, so by
default (``band`` a number of rows) a right token sees only the left tokens
within ``band`` rows of its own at that level of the UNet: the epipolar
form, with weight exactly zero on every other left token. ``band=None`` is
the global form (every left token). Both are one fused attention call; the
epipolar form passes a boolean mask, so it saves no arithmetic on a dense
kernel (the mask is what changes the result, not the cost).

The tokens of a transformer block carry no shape, so the processors are
told the latent size of the pair being refined (:func:`latent_shape`),
and each level's grid follows from its token count (the UNet halves each
side, rounding up, at every down block).
"""

from __future__ import annotations

from contextlib import contextmanager

from functools import lru_cache

import torch
import torch.nn.functional as F


def level_grid(latent_shape: tuple[int, int], tokens: int) -> tuple[int, int]:
    """The (rows, columns) of the UNet level that has ``tokens`` tokens for a latent of ``latent_shape``."""
    h, w = latent_shape
    while h * w > tokens and h > 1:
        h, w = -(-h // 2), -(-w // 2)
    if h * w != tokens:
        raise ValueError(f"{tokens} tokens are no level of a {latent_shape[0]}x{latent_shape[1]} latent")
    return h, w


@lru_cache(maxsize=16)
def epipolar_mask(rows: int, cols: int, band: int, device: torch.device | str | None = None) -> torch.Tensor:
    """Which keys a right token may attend to: ``N x 2N`` booleans (N = rows x cols), its own view's N
    tokens (all) and then the left's, those within ``band`` rows of the query's row (made on ``device``
    and kept there: every step of every pair at that level uses it)."""
    row = torch.arange(rows, device=device).repeat_interleave(cols)
    near = (row[:, None] - row[None, :]).abs() <= band
    return torch.cat([torch.ones_like(near), near], 1)


class CrossViewAttnProcessor:
    """An ``attn1`` processor for batches of [left, right] pairs (see the module docstring)."""

    def __init__(self, band: int | None = None) -> None:
        if band is not None and band < 0:
            raise ValueError(f"the epipolar band must be >= 0 rows, got {band}")
        self.band = band
        self.latent_shape: tuple[int, int] | None = None

    def __call__(self, attn, hidden_states, encoder_hidden_states=None, attention_mask=None, temb=None,
                 *args, **kwargs):
        residual = hidden_states
        if attn.spatial_norm is not None:
            hidden_states = attn.spatial_norm(hidden_states, temb)
        four_d = hidden_states.ndim == 4
        grid = None
        if four_d:
            b, c, h, w = hidden_states.shape
            grid = (h, w)
            hidden_states = hidden_states.view(b, c, h * w).transpose(1, 2)
        if attn.group_norm is not None:
            hidden_states = attn.group_norm(hidden_states.transpose(1, 2)).transpose(1, 2)
        batch, tokens = hidden_states.shape[:2]
        if batch % 2 or encoder_hidden_states is not None:
            raise ValueError("cross-view attention needs self-attention over [left, right] pairs")
        query = attn.to_q(hidden_states)
        key, value = attn.to_k(hidden_states), attn.to_v(hidden_states)
        heads = attn.heads
        dim = key.shape[-1] // heads

        def split(x):
            return x.view(x.shape[0], -1, heads, dim).transpose(1, 2)

        q, k, v = split(query), split(key), split(value)
        if attn.norm_q is not None:
            q = attn.norm_q(q)
        if attn.norm_k is not None:
            k = attn.norm_k(k)
        mask = None
        if self.band is not None:
            if grid is None:
                if self.latent_shape is None:
                    raise ValueError("epipolar cross-view attention needs the latent shape: refine inside latent_shape()")
                grid = level_grid(self.latent_shape, tokens)
            if self.band < grid[0] - 1:  # a band as tall as the level is the global form
                mask = epipolar_mask(grid[0], grid[1], self.band, q.device)
        left = F.scaled_dot_product_attention(q[0::2], k[0::2], v[0::2])
        right = F.scaled_dot_product_attention(q[1::2], torch.cat([k[1::2], k[0::2]], 2),
                                               torch.cat([v[1::2], v[0::2]], 2), attn_mask=mask)
        out = torch.stack([left, right], 1).flatten(0, 1)  # back to [l0, r0, l1, r1, ...]
        out = out.transpose(1, 2).reshape(batch, -1, heads * dim).to(query.dtype)
        out = attn.to_out[1](attn.to_out[0](out))
        if four_d:
            out = out.transpose(-1, -2).reshape(b, c, h, w)
        if attn.residual_connection:
            out = out + residual
        return out / attn.rescale_output_factor


def install_cross_view(unet, band: int | None = None) -> list[CrossViewAttnProcessor]:
    """Put a :class:`CrossViewAttnProcessor` (``band`` rows, None: global) on every ``attn1`` of ``unet``."""
    procs = dict(unet.attn_processors)
    mine = []
    for name in procs:
        if name.endswith("attn1.processor"):
            procs[name] = CrossViewAttnProcessor(band)
            mine.append(procs[name])
    unet.set_attn_processor(procs)
    return mine


def set_latent_shape(processors: list[CrossViewAttnProcessor], shape: tuple[int, int] | None) -> None:
    """Tell the processors the latent (h, w) of the pair about to be refined (None: no pair)."""
    for p in processors:
        p.latent_shape = None if shape is None else (int(shape[0]), int(shape[1]))


@contextmanager
def latent_shape(processors: list[CrossViewAttnProcessor], shape: tuple[int, int]):
    """The processors know the latent (h, w) of one pair inside, and none after (no state outlives it)."""
    set_latent_shape(processors, shape)
    try:
        yield
    finally:
        set_latent_shape(processors, None)
