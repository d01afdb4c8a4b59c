"""Training augmentation for stereo pairs, after IGEV++'s reference augmentor, with kornia and torch.

One sample at a time, on ``3 x H x W`` tensors in [0, 1] and a ``1 x H x W``
disparity (NaN unknown):

- colour: kornia ``ColorJitter`` (brightness 0.4, contrast 0.4, saturation
  0-1.4, hue 0.5/pi), the same for both views, or different ones with
  probability ``asymmetric_prob``;
- occlusion eraser: with probability ``eraser_prob``, 1-2 boxes of 50-100 px
  in the right view filled with its mean colour;
- spatial: a random scale ``2^U(min_scale, max_scale)`` (stretched in x vs y
  with probability ``stretch_prob``), disparity multiplied by the x scale;
  a random crop of ``crop`` (padding with unknown disparity when smaller).

Randomness comes from the given ``torch.Generator`` (seeded from
``(seed, epoch, index)`` by the trainer), so runs repeat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass
class AugmentConfig:
    enabled: bool = True
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: tuple[float, float] = (0.0, 1.4)
    hue: float = 0.5 / 3.14
    asymmetric_prob: float = 0.2
    eraser_prob: float = 0.5
    eraser_size: tuple[int, int] = (50, 100)
    min_scale: float = -0.2
    max_scale: float = 0.4
    stretch_prob: float = 0.8
    max_stretch: float = 0.2
    spatial_prob: float = 1.0

    def __post_init__(self) -> None:
        self.saturation = tuple(self.saturation)
        self.eraser_size = tuple(self.eraser_size)


def _u(g: torch.Generator, lo: float = 0.0, hi: float = 1.0) -> float:
    return lo + (hi - lo) * float(torch.rand((), generator=g))


def color_jitter(cfg: AugmentConfig, left: torch.Tensor, right: torch.Tensor, g: torch.Generator):
    """Photometric jitter (kornia), symmetric or per view. Shapes: ``3 x H x W`` each."""
    import kornia.augmentation as K

    seed = int(torch.randint(0, 2**31 - 1, (), generator=g))
    jitter = K.ColorJitter(cfg.brightness, cfg.contrast, cfg.saturation, cfg.hue, p=1.0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if _u(g) < cfg.asymmetric_prob:
            return jitter(left[None])[0], jitter(right[None])[0]
        both = jitter(torch.cat([left, right], 2)[None])[0]  # one draw for the pair
    w = left.shape[-1]
    return both[..., :w], both[..., w:]


def erase(cfg: AugmentConfig, right: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Occlusion eraser on the right view. Shape: ``3 x H x W``."""
    if _u(g) >= cfg.eraser_prob:
        return right
    right = right.clone()
    mean = right.reshape(3, -1).mean(1)
    _, h, w = right.shape
    for _ in range(int(torch.randint(1, 3, (), generator=g))):
        dx, dy = (int(_u(g, *cfg.eraser_size)) for _ in range(2))
        x0, y0 = int(_u(g, 0, max(w - 1, 1))), int(_u(g, 0, max(h - 1, 1)))
        right[:, y0:y0 + dy, x0:x0 + dx] = mean[:, None, None]
    return right


def rescale(cfg: AugmentConfig, left, right, disp, crop: tuple[int, int], g: torch.Generator):
    """Random scale (never below the crop), disparity scaled with x. Shapes as the module says."""
    _, h, w = left.shape
    floor = max((crop[0] + 8) / h, (crop[1] + 8) / w)
    sx = sy = 1.0
    if _u(g) < cfg.spatial_prob:
        s = 2 ** _u(g, cfg.min_scale, cfg.max_scale)
        sx = sy = s
        if _u(g) < cfg.stretch_prob:
            sx *= 2 ** _u(g, -cfg.max_stretch, cfg.max_stretch)
            sy *= 2 ** _u(g, -cfg.max_stretch, cfg.max_stretch)
    sx, sy = max(sx, floor), max(sy, floor)
    if abs(sx - 1) < 1e-6 and abs(sy - 1) < 1e-6:
        return left, right, disp
    size = (int(math.ceil(h * sy)), int(math.ceil(w * sx)))
    resize = lambda t: F.interpolate(t[None], size=size, mode="bilinear", align_corners=False)[0]
    valid = torch.isfinite(disp).float()
    d = torch.nan_to_num(disp, nan=0.0)
    # disparity: average over valid neighbours only, unknown where none was valid
    num, den = resize(d * valid), resize(valid)
    disp = torch.where(den > 0.99, num / den.clamp_min(1e-6), torch.full_like(num, float("nan"))) * sx
    return resize(left), resize(right), disp


def random_crop(left, right, disp, crop: tuple[int, int], g: torch.Generator):
    """Crop ``crop`` (H, W) at a random place; pad (unknown disparity) where the image is smaller."""
    ch, cw = crop
    _, h, w = left.shape
    if h < ch or w < cw:
        ph, pw = max(ch - h, 0), max(cw - w, 0)
        left, right = (F.pad(t, (0, pw, 0, ph)) for t in (left, right))
        disp = F.pad(disp, (0, pw, 0, ph), value=float("nan"))
        _, h, w = left.shape
    y0 = int(torch.randint(0, h - ch + 1, (), generator=g))
    x0 = int(torch.randint(0, w - cw + 1, (), generator=g))
    sl = (slice(None), slice(y0, y0 + ch), slice(x0, x0 + cw))
    return left[sl], right[sl], disp[sl]


def augment(cfg: AugmentConfig, left, right, disp, crop: tuple[int, int], g: torch.Generator):
    """The full chain: colour, eraser, scale, crop. Returns ``(left, right, disp)``."""
    if cfg.enabled:
        left, right = color_jitter(cfg, left, right, g)
        right = erase(cfg, right, g)
        left, right, disp = rescale(cfg, left, right, disp, crop, g)
    left, right, disp = random_crop(left, right, disp, crop, g)
    return left.clamp(0, 1).contiguous(), right.clamp(0, 1).contiguous(), disp.contiguous()
