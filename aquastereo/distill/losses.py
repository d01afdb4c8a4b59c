"""The self-distillation losses (the paper's Sec. 3.3).

- :func:`feature_loss`: ``L_feat = sum_k sum_s w_s * mean |F_S^s(perturbed_k) - F_T^s(clean)|``
  over both views' multi-scale features, masked to the cells of each view
  that still show the sample's own scene (a patch-replaced region carries
  no target), averaged over the batch and summed over the K counterparts.
- the supervised term is the matcher's own sequence loss
  (:func:`aquastereo.stereo.train.sequence_loss`) on the unperturbed
  underwater pair against the shared D_GT; the paper sums it over k with an
  input that does not depend on k, so it is computed once and scaled by K.
- :func:`l2_to_teacher`: ``sum (theta_S - theta_T)^2`` over the parameters the
  two networks have in common (the Table 5 "L2 regularisation" variant).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..stereo.models.igev import pad_to


def cell_mask(keep: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``keep`` (``N x 1 x H x W`` bool, at the input size) as the share of each feature cell that is kept.

    Padded like the matcher pads its input, then area-averaged to ``size``;
    a cell counts fully only where every pixel under it is kept.
    """
    m, _ = pad_to(keep.float())
    share = F.adaptive_avg_pool2d(m, size)
    return (share > 0.999).float()


def feature_loss(student: tuple[list[torch.Tensor], list[torch.Tensor]],
                 teacher: tuple[list[torch.Tensor], list[torch.Tensor]], k: int,
                 weights: tuple[float, ...], keep: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """L_feat. ``student``: (left, right) lists of ``(K*B) x C_s x h_s x w_s`` maps, the K
    counterparts stacked along the batch (counterpart-major: rows ``k*B .. k*B + B - 1``);
    ``teacher``: the same lists at batch B, from the clean pair; ``keep``: per view
    ``(K*B) x 1 x H x W`` bool masks of unreplaced pixels (None: all kept).
    """
    if k < 1:
        raise ValueError(f"K must be at least 1, got {k}")
    total = None
    for view in (0, 1):
        s_maps, t_maps = student[view], teacher[view]
        if len(weights) != len(s_maps):
            raise ValueError(f"{len(weights)} stage weights for {len(s_maps)} feature scales")
        for w, fs, ft in zip(weights, s_maps, t_maps):
            if w == 0:
                continue
            ft = ft.detach().float().repeat(k, 1, 1, 1)
            diff = (fs.float() - ft).abs().mean(1, keepdim=True)  # per cell, mean over channels
            if keep is not None:
                m = cell_mask(keep[view], tuple(fs.shape[-2:]))
                per = (diff * m).flatten(1).sum(1) / m.flatten(1).sum(1).clamp_min(1.0)
            else:
                per = diff.flatten(1).mean(1)
            term = w * per.sum() / (per.shape[0] / k)  # mean over the batch, summed over K
            total = term if total is None else total + term
    return total if total is not None else student[0][0].new_zeros(())


def l2_to_teacher(student: torch.nn.Module, teacher: torch.nn.Module) -> torch.Tensor:
    """Sum of squared differences between the student's trainable parameters and the teacher's of the same name."""
    own = dict(teacher.named_parameters())
    total = None
    for name, p in student.named_parameters():
        q = own.get(name)
        if q is None or q is p or not p.requires_grad or q.shape != p.shape:
            continue
        term = (p.float() - q.detach().float()).pow(2).sum()
        total = term if total is None else total + term
    return total if total is not None else torch.zeros(())
