"""A seeded state dict with the official IGEV++ key names and shapes, and a seeded input pair.

``fixtures/igev_official_keys.json`` lists the 737 keys (and shapes) of the official
model's state dict (gangweix/IGEV-plusplus at commit 099dec9, ``core/igev_stereo.py``
with the evaluation defaults). ``fixtures/igev_official_out.npy`` is the official
model's final disparity for :func:`official_state` loaded into it and :func:`pair`
(times 255, its input range), ``iters=4``, ``test_mode=True``, after the official
32-multiple padding was removed: computed once with the official code outside this
repository (which does not ship it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

FIXTURES = Path(__file__).parent / "fixtures"
SIZE = (64, 128)
ITERS = 4


def official_shapes(name: str = "igev_official_keys.json") -> dict[str, list[int]]:
    return json.loads((FIXTURES / name).read_text())


def official_state(seed: int = 0, name: str = "igev_official_keys.json") -> dict[str, torch.Tensor]:
    """Weights for every key of ``fixtures/NAME``, drawn in its order; the norm3 aliases equal downsample.1."""
    rng = np.random.default_rng(seed)
    out: dict[str, torch.Tensor] = {}
    shapes = official_shapes(name)
    for key, shape in shapes.items():
        if ".norm3." in key:
            continue
        if key.endswith("num_batches_tracked"):
            out[key] = torch.tensor(1000, dtype=torch.int64)
            continue
        if key.endswith("running_mean"):
            arr = rng.normal(0.0, 0.1, shape)
        elif key.endswith("running_var"):
            arr = rng.uniform(0.5, 1.5, shape)
        elif len(shape) >= 2:
            arr = rng.normal(0.0, 1.0 / np.sqrt(np.prod(shape[1:])), shape)  # fan-in scaled
        elif key.endswith("weight"):
            arr = 1.0 + 0.1 * rng.normal(size=shape)
        else:
            arr = rng.normal(0.0, 0.05, shape)
        out[key] = torch.from_numpy(np.asarray(arr, dtype=np.float32))
    for key in shapes:
        if ".norm3." in key:
            out[key] = out[key.replace(".norm3.", ".downsample.1.")].clone()
    return {"module." + k: v for k, v in sorted(out.items())}  # as released: a DataParallel state dict


def pair(seed: int = 1, shift: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
    """A textured 0..1 pair, the right view shifted by ``shift`` px (x_right = x_left - shift)."""
    h, w = SIZE
    rng = np.random.default_rng(seed)
    base = torch.from_numpy(rng.random((1, 3, h // 8 + 2, w // 8 + 2), dtype=np.float32))
    img = F.interpolate(base, size=(h, w + shift), mode="bicubic", align_corners=False).clamp(0, 1)
    img = (img + 0.05 * torch.from_numpy(rng.random(img.shape, dtype=np.float32))).clamp(0, 1)
    return img[..., shift:].contiguous(), img[..., :w].contiguous()
