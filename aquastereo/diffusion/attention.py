"""Cross-view attention: the right view's self-attention also looks at the left view's tokens.

Installed on the UNet's self-attention layers (``attn1``) only. The batch
holds pairs, left at even and right at odd positions; a left token attends
to its own view (the left is generated as a single image would be), a right
token attends to the concatenation of both views' tokens, so it can copy the
left's texture where the two show the same surface. The layer's own
projections are used, so no weights are added.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


class CrossViewAttnProcessor:
    """An ``attn1`` processor for batches of [left, right] pairs (see the module docstring)."""

    def __call__(self, attn, hidden_states, encoder_hidden_states=None, attention_mask=None, temb=None,
                 *args, **kwargs):
        residual = hidden_states
        if attn.spatial_norm is not None:
            hidden_states = attn.spatial_norm(hidden_states, temb)
        four_d = hidden_states.ndim == 4
        if four_d:
            b, c, h, w = hidden_states.shape
            hidden_states = hidden_states.view(b, c, h * w).transpose(1, 2)
        if attn.group_norm is not None:
            hidden_states = attn.group_norm(hidden_states.transpose(1, 2)).transpose(1, 2)
        batch = hidden_states.shape[0]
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
        left = F.scaled_dot_product_attention(q[0::2], k[0::2], v[0::2])
        right = F.scaled_dot_product_attention(q[1::2], torch.cat([k[1::2], k[0::2]], 2),
                                               torch.cat([v[1::2], v[0::2]], 2))
        out = torch.stack([left, right], 1).flatten(0, 1)  # back to [l0, r0, l1, r1, ...]
        out = out.transpose(1, 2).reshape(batch, -1, heads * dim).to(query.dtype)
        out = attn.to_out[1](attn.to_out[0](out))
        if four_d:
            out = out.transpose(-1, -2).reshape(b, c, h, w)
        if attn.residual_connection:
            out = out + residual
        return out / attn.rescale_output_factor


def install_cross_view(unet) -> int:
    """Put :class:`CrossViewAttnProcessor` on every ``attn1`` of ``unet``; returns how many."""
    procs = dict(unet.attn_processors)
    n = 0
    for name in procs:
        if name.endswith("attn1.processor"):
            procs[name] = CrossViewAttnProcessor()
            n += 1
    unet.set_attn_processor(procs)
    return n
