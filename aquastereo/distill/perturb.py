"""Underwater perturbations for the student's branch, batched on any torch device (kornia).

``perturb(config, left, right, disparity, range_left, range_right, generator)``
takes a batch of underwater pairs ``B x 3 x H x W`` (display sRGB in [0, 1]),
the left disparity ``B x 1 x H x W`` (px) and each view's range ``B x 1 x H x W``
(metres), and returns a :class:`Perturbed`: the new pair, per-view masks of the
pixels that still show the sample's own scene, the left-view supervision mask
and, per op, the parameters drawn for every sample.

The ops, in the order they run (each can be switched off; ``p`` is the chance
that a sample gets it):

- ``turbidity``: more water between camera and scene. In linear RGB,
  ``I' = I e^{-db r} + A' (1 - e^{-db r})`` with ``db = beta * spectral``: the
  revised image formation model with beta_D and beta_B both raised by ``db``
  and the veiling light B_inf taken as the image's own (the mean colour of
  the farthest tenth of the left view), brightened by ``veil_gain`` for the
  added water. Needs the range; the same for both views.
- ``colour``: channel-wise attenuation of the direct signal,
  ``A + (I - A) e^{-k_c r}`` (``k = attenuation * spectral``, red first; the
  veil A stays, so no detail the water hid comes back), then white balance
  (per-channel gains) and a hue turn (a rotation of the chroma plane in YIQ),
  in linear RGB. The same for both views.
- ``blur``: Gaussian blur (kornia), one sigma for both views.
- ``patch``: mixed or mismatched patches. ``mismatch`` replaces a box of the
  right view with another sample's (or, alone in a batch, a shifted box of its
  own); ``mix`` pastes another sample's box into both views at one place. The
  replaced pixels leave the view masks, and left pixels whose match falls in a
  replaced box (or that lie in one) leave the supervision mask.
- ``noise``: sensor noise, independent per view: ``N(0, sigma^2 + shot I)``.
- ``jpeg``: JPEG encode and decode at a random quality (kornia's codec), the
  same quality for both views.

The two physical ops run in linear RGB (kornia's sRGB conversions, once each
way); the rest on display values. Every random number comes from ``generator`` (CPU), so the same seed gives
the same output on every device; outputs are clamped to [0, 1]. Geometry-
preserving ops (all but ``patch``) leave disparity and masks untouched.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import torch

from ..errors import InputError

RED_FIRST = (1.25, 1.0, 0.8)  # relative per-channel strength (R, G, B) of added attenuation


@dataclass
class Turbidity:
    p: float = 0.5
    beta: tuple[float, float] = (0.05, 0.4)  # added attenuation, 1/m (green)
    veil_gain: tuple[float, float] = (1.0, 1.5)
    spectral: tuple[float, float, float] = RED_FIRST


@dataclass
class Colour:
    p: float = 0.8
    gains: tuple[float, float] = (0.8, 1.2)
    attenuation: tuple[float, float] = (0.0, 0.15)  # 1/m (green)
    spectral: tuple[float, float, float] = (1.6, 1.0, 0.7)
    hue: float = 0.05  # radians, either way


@dataclass
class Blur:
    p: float = 0.3
    sigma: tuple[float, float] = (0.3, 1.5)  # px


@dataclass
class Patch:
    p: float = 0.3
    size: tuple[float, float] = (0.1, 0.25)  # box side as a fraction of H and W
    modes: tuple[str, ...] = ("mismatch", "mix")


@dataclass
class Noise:
    p: float = 0.5
    sigma: tuple[float, float] = (0.0, 0.02)
    shot: tuple[float, float] = (0.0, 0.01)


@dataclass
class Jpeg:
    p: float = 0.5
    quality: tuple[float, float] = (30.0, 90.0)


OPS: dict[str, type] = {"turbidity": Turbidity, "colour": Colour, "blur": Blur, "patch": Patch,
                        "noise": Noise, "jpeg": Jpeg}
_RANGES = {"beta": (0.0, 5.0), "veil_gain": (0.0, 10.0), "gains": (0.0, 5.0), "attenuation": (0.0, 5.0),
           "sigma": (0.0, 10.0), "shot": (0.0, 1.0), "size": (0.0, 1.0), "quality": (1.0, 100.0)}


@dataclass
class PerturbConfig:
    """Which ops run, with their parameters; an op set to ``None`` (``false`` in YAML) is off."""

    turbidity: Turbidity | None = field(default_factory=Turbidity)
    colour: Colour | None = field(default_factory=Colour)
    blur: Blur | None = field(default_factory=Blur)
    patch: Patch | None = field(default_factory=Patch)
    noise: Noise | None = field(default_factory=Noise)
    jpeg: Jpeg | None = field(default_factory=Jpeg)

    @classmethod
    def from_dict(cls, data: Any, where: str = "perturb") -> "PerturbConfig":
        """From YAML: ``{op: {field: value} | false}``; ops left out keep their defaults."""
        if data is None:
            return cls()
        if isinstance(data, PerturbConfig):
            return data
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping of ops ({', '.join(OPS)})")
        unknown = sorted(set(data) - set(OPS))
        if unknown:
            raise InputError(f"{where}: unknown perturbation {', '.join(map(repr, unknown))} (known: {', '.join(OPS)})")
        ops = {}
        for name, value in data.items():
            if value is False or value is None:
                ops[name] = None
                continue
            if value is True:
                value = {}
            if not isinstance(value, dict):
                raise InputError(f"{where}.{name}: expected a mapping of parameters, or false")
            known = {f.name for f in dataclasses.fields(OPS[name])}
            bad = sorted(set(value) - known)
            if bad:
                raise InputError(f"{where}.{name}: unknown parameters {', '.join(bad)} (known: {', '.join(sorted(known))})")
            op = OPS[name](**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
            _validate(op, f"{where}.{name}")
            ops[name] = op
        return cls(**ops)

    def to_dict(self) -> dict[str, Any]:
        plain = lambda v: list(v) if isinstance(v, tuple) else v
        return {name: ({k: plain(v) for k, v in dataclasses.asdict(op).items()} if op is not None else False)
                for name, op in self.enabled_items(True)}

    def enabled_items(self, all_ops: bool = False):
        for name in OPS:
            op = getattr(self, name)
            if all_ops or op is not None:
                yield name, op


def _validate(op: Any, where: str) -> None:
    if not 0.0 <= float(op.p) <= 1.0:
        raise InputError(f"{where}.p must lie in [0, 1], got {op.p}")
    for f in dataclasses.fields(op):
        value = getattr(op, f.name)
        if f.name in _RANGES:
            lo, hi = _RANGES[f.name]
            vals = value if isinstance(value, tuple) else (value,)
            if len(vals) != 2 or not all(lo <= float(v) <= hi for v in vals) or float(vals[0]) > float(vals[1]):
                raise InputError(f"{where}.{f.name} must be [low, high] within [{lo}, {hi}], got {list(vals)}")
    if isinstance(op, Colour) and not 0.0 <= op.hue <= 3.1416:
        raise InputError(f"{where}.hue must lie in [0, pi], got {op.hue}")
    if isinstance(op, Patch):
        bad = [m for m in op.modes if m not in ("mismatch", "mix")]
        if bad or not op.modes:
            raise InputError(f"{where}.modes: use mismatch and/or mix, got {list(op.modes)}")


@dataclass
class Perturbed:
    left: torch.Tensor
    right: torch.Tensor
    keep_left: torch.Tensor  # B x 1 x H x W bool: the pixel still shows this sample's scene
    keep_right: torch.Tensor
    valid: torch.Tensor  # B x 1 x H x W bool: left pixels whose D_GT still holds
    params: dict[str, dict[str, list]]  # per op: "applied" and its drawn parameters, one entry per sample


# --- drawing ------------------------------------------------------------------------------------


def _uniform(g: torch.Generator, n: int, lo: float, hi: float, *shape: int) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand((n, *shape), generator=g, dtype=torch.float64)


def _coin(g: torch.Generator, n: int, p: float) -> torch.Tensor:
    return torch.rand(n, generator=g, dtype=torch.float64) < p


def _spectral(values: tuple[float, ...], device) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float32, device=device).view(1, 3, 1, 1)


def _col(t: torch.Tensor, device) -> torch.Tensor:
    return t.to(device=device, dtype=torch.float32).view(-1, *([1] * 3))


def _linear(x: torch.Tensor) -> torch.Tensor:
    from kornia.color import rgb_to_linear_rgb

    return rgb_to_linear_rgb(x.clamp(0, 1))


def _display(x: torch.Tensor) -> torch.Tensor:
    from kornia.color import linear_rgb_to_rgb

    return linear_rgb_to_rgb(x.clamp(0, 1)).clamp(0, 1)


def veil_colour(linear: torch.Tensor, ranges: torch.Tensor, share: float = 0.1) -> torch.Tensor:
    """Per sample, the mean linear colour of its farthest ``share`` of pixels (by range): ``B x 3 x 1 x 1``."""
    b = linear.shape[0]
    d = torch.nan_to_num(ranges, nan=-1.0).reshape(b, -1)
    k = max(1, int(share * d.shape[1]))
    idx = d.topk(k, dim=1).indices
    pix = linear.reshape(b, 3, -1)
    return torch.gather(pix, 2, idx[:, None, :].expand(b, 3, k)).mean(2).view(b, 3, 1, 1)


# --- the ops --------------------------------------------------------------------------------------


def _through_water(x: torch.Tensor, veil: torch.Tensor, coeff: torch.Tensor, rng: torch.Tensor) -> torch.Tensor:
    """``x t + veil (1 - t)`` with ``t = exp(-coeff r)``: more water of coefficient ``coeff`` along each ray."""
    t = torch.exp(-coeff * torch.nan_to_num(rng, nan=0.0).clamp_min(0))
    return x * t + veil * (1 - t)


def _turbidity(op: Turbidity, lin, ranges, g, record):
    """On linear RGB views."""
    b, device = lin[0].shape[0], lin[0].device
    applied = _coin(g, b, op.p)
    beta = torch.where(applied, _uniform(g, b, *op.beta), 0.0)
    gain = torch.where(applied, _uniform(g, b, *op.veil_gain), 1.0)
    record["turbidity"] = {"applied": applied.tolist(), "beta": beta.tolist(), "veil_gain": gain.tolist()}
    db = _col(beta, device) * _spectral(op.spectral, device)
    veil = veil_colour(lin[0], ranges[0]) * _col(gain, device)
    return [_through_water(x, veil, db, r) for x, r in zip(lin, ranges)]


# RGB -> YIQ; a hue turn rotates the chroma plane (I, Q) and keeps luma Y.
_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], dtype=torch.float64)


def hue_matrix(angle: torch.Tensor) -> torch.Tensor:
    """Per sample, the 3 x 3 RGB matrix that turns hue by ``angle`` radians (in YIQ): ``B x 3 x 3``."""
    c, s = torch.cos(angle.double()), torch.sin(angle.double())
    rot = torch.zeros(angle.shape[0], 3, 3, dtype=torch.float64)
    rot[:, 0, 0] = 1.0
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = c, -s, s, c
    return torch.linalg.inv(_YIQ) @ rot @ _YIQ


def _colour(op: Colour, lin, ranges, g, record):
    """On linear RGB views: ``M (A + (x - A) e^{-k r})`` with ``M = hue @ diag(gains)`` and A the veil colour."""
    b, device = lin[0].shape[0], lin[0].device
    applied = _coin(g, b, op.p)
    gains = torch.where(applied[:, None], _uniform(g, b, *op.gains, 3), 1.0)
    att = torch.where(applied, _uniform(g, b, *op.attenuation), 0.0)
    hue = torch.where(applied, _uniform(g, b, -op.hue, op.hue), 0.0)
    record["colour"] = {"applied": applied.tolist(), "gains": gains.tolist(), "attenuation": att.tolist(),
                        "hue": hue.tolist()}
    k = _col(att, device) * _spectral(op.spectral, device)
    matrix = (hue_matrix(hue) @ torch.diag_embed(gains)).to(device=device, dtype=torch.float32)
    veil = veil_colour(lin[0], ranges[0])
    # more absorption along the direct path: the scene's signal above the veil fades, the veil stays
    return [torch.einsum("bij,bjhw->bihw", matrix, _through_water(x, veil, k, r)).clamp(0, 1)
            for x, r in zip(lin, ranges)]


def _blur(op: Blur, views, g, record):
    from kornia.filters import gaussian_blur2d

    b, device = views[0].shape[0], views[0].device
    applied = _coin(g, b, op.p)
    sigma = torch.where(applied, _uniform(g, b, *op.sigma), 0.0)
    record["blur"] = {"applied": applied.tolist(), "sigma": sigma.tolist()}
    if not bool(applied.any()):
        return views
    radius = max(1, int(torch.ceil(3 * sigma.max())))
    s = sigma.clamp_min(1e-3).to(device=device, dtype=torch.float32)[:, None].expand(b, 2).contiguous()
    out = []
    for x in views:
        y = gaussian_blur2d(x, (2 * radius + 1, 2 * radius + 1), s, border_type="replicate")
        out.append(torch.where(applied.to(device).view(b, 1, 1, 1), y, x).clamp(0, 1))
    return out


def _patch(op: Patch, views, keeps, valid, disparity, g, record):
    left, right = (v.clone() for v in views)
    keep_l, keep_r = (k.clone() for k in keeps)
    b, _, h, w = left.shape
    device = left.device
    applied = _coin(g, b, op.p)
    size = _uniform(g, b, *op.size, 2)
    mode = torch.randint(0, len(op.modes), (b,), generator=g)
    pos = torch.rand((b, 2), generator=g, dtype=torch.float64)
    shift = torch.rand(b, generator=g, dtype=torch.float64)
    boxes, modes = [], []
    for i in range(b):
        if not applied[i]:
            boxes.append(None)
            modes.append(None)
            continue
        ph, pw = max(1, int(size[i, 0] * h)), max(1, int(size[i, 1] * w))
        y0, x0 = int(pos[i, 0] * (h - ph + 1)), int(pos[i, 1] * (w - pw + 1))
        m = op.modes[int(mode[i])]
        boxes.append((y0, x0, ph, pw))
        modes.append(m)
        ys, xs = slice(y0, y0 + ph), slice(x0, x0 + pw)
        if b > 1:
            j = (i + 1) % b  # another sample of the batch
            src_l, src_r, sy, sx = views[0][j], views[1][j], ys, xs
        else:  # alone: a box of its own, shifted by at least a box width
            sx0 = (x0 + pw + int(shift[i] * max(1, w - 2 * pw))) % max(1, w - pw + 1)
            src_l, src_r, sy, sx = views[0][i], views[1][i], ys, slice(sx0, sx0 + pw)
        right[i, :, ys, xs] = src_r[:, sy, sx]
        keep_r[i, :, ys, xs] = False
        if m == "mix":
            left[i, :, ys, xs] = src_l[:, sy, sx]
            keep_l[i, :, ys, xs] = False
    record["patch"] = {"applied": applied.tolist(), "mode": modes, "box_yxhw": boxes}
    # Left pixels lose their ground truth where they were replaced or their match was.
    cols = torch.arange(w, device=device, dtype=torch.float32).view(1, 1, 1, w)
    xr = torch.round(cols - torch.nan_to_num(disparity, nan=-1e9)).long()
    inside = (xr >= 0) & (xr < w)
    seen = torch.gather(keep_r, 3, xr.clamp(0, w - 1))
    valid = valid & keep_l & (seen | ~inside)
    return [left, right], [keep_l, keep_r], valid


def _noise(op: Noise, views, g, record):
    b, device = views[0].shape[0], views[0].device
    applied = _coin(g, b, op.p)
    sigma = torch.where(applied, _uniform(g, b, *op.sigma), 0.0)
    shot = torch.where(applied, _uniform(g, b, *op.shot), 0.0)
    record["noise"] = {"applied": applied.tolist(), "sigma": sigma.tolist(), "shot": shot.tolist()}
    if not bool(applied.any()):
        return views
    out = []
    for x in views:
        n = torch.randn(x.shape, generator=g, dtype=torch.float32).to(device)
        var = _col(sigma, device) ** 2 + _col(shot, device) * x
        out.append((x + n * var.sqrt()).clamp(0, 1))
    return out


def _jpeg(op: Jpeg, views, g, record):
    from kornia.enhance import jpeg_codec_differentiable

    b, device = views[0].shape[0], views[0].device
    applied = _coin(g, b, op.p)
    quality = torch.where(applied, torch.round(_uniform(g, b, *op.quality)), 100.0)
    record["jpeg"] = {"applied": applied.tolist(), "quality": quality.tolist()}
    idx = torch.nonzero(applied).flatten().tolist()
    if not idx:
        return views
    # kornia's codec is batched; on the CPU one image per call is the faster (benchmarks/distill_small.py).
    chunk = len(idx) if device.type != "cpu" else 1
    out = []
    for x in views:
        x = x.clone()
        for start in range(0, len(idx), chunk):
            sel = idx[start:start + chunk]
            q = quality[sel].to(device=device, dtype=torch.float32)
            x[sel] = jpeg_codec_differentiable(x[sel].float(), q).to(x.dtype).clamp(0, 1)
        out.append(x)
    return out


@torch.no_grad()
def perturb(config: PerturbConfig, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor,
            range_left: torch.Tensor, range_right: torch.Tensor, generator: torch.Generator,
            valid: torch.Tensor | None = None) -> Perturbed:
    """Apply ``config``'s ops to a batch (shapes and order in the module docstring)."""
    if left.shape != right.shape or left.dim() != 4 or left.shape[1] != 3:
        raise ValueError(f"perturb takes B x 3 x H x W pairs of one shape, got {tuple(left.shape)} and {tuple(right.shape)}")
    views = [left.float().clamp(0, 1), right.float().clamp(0, 1)]
    ranges = [range_left.float(), range_right.float()]
    shape = (left.shape[0], 1, *left.shape[-2:])
    keeps = [torch.ones(shape, dtype=torch.bool, device=left.device) for _ in range(2)]
    valid = torch.isfinite(disparity) if valid is None else valid.bool()
    record: dict[str, dict[str, list]] = {}
    if config.turbidity is not None or config.colour is not None:  # the physical ops work on linear RGB
        lin = [_linear(v) for v in views]
        if config.turbidity is not None:
            lin = _turbidity(config.turbidity, lin, ranges, generator, record)
        if config.colour is not None:
            lin = _colour(config.colour, lin, ranges, generator, record)
        views = [_display(v) for v in lin]
    for name, op in config.enabled_items():
        if name in ("turbidity", "colour"):
            continue
        elif name == "blur":
            views = _blur(op, views, generator, record)
        elif name == "patch":
            views, keeps, valid = _patch(op, views, keeps, valid, disparity, generator, record)
        elif name == "noise":
            views = _noise(op, views, generator, record)
        elif name == "jpeg":
            views = _jpeg(op, views, generator, record)
    return Perturbed(views[0], views[1], keeps[0], keeps[1], valid, record)
