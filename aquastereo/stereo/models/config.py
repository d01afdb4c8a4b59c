"""The matcher's configuration: one dataclass, YAML-friendly, with named presets.

Unknown fields, bad values and impossible combinations raise
:class:`~aquastereo.errors.InputError` naming them. ``resolved()`` fills the
per-variant defaults so that a saved config rebuilds the same network.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ...errors import InputError

VARIANTS = ("igev", "resnet+dinov2", "vgg19+dinov2", "aquastereo", "aquastereo-reference", "psmnet", "stereobase")
DINO_KINDS = ("vits14", "vitb14", "tiny", "none")
FRAME_ORDERS = ("paper", "reference")

_DEFAULT_BACKBONE = {"igev": "mobilenetv2_100", "resnet+dinov2": "resnet34", "vgg19+dinov2": "vgg19",
                     "aquastereo": "x3d", "aquastereo-reference": "x3d", "psmnet": "psmnet-spp",
                     "stereobase": "mobilenetv2_100"}
_DEFAULT_DINO = {"igev": "none", "resnet+dinov2": "vits14", "vgg19+dinov2": "vits14", "aquastereo": "vits14",
                 "aquastereo-reference": "vits14", "psmnet": "none", "stereobase": "none"}


@dataclass
class ModelConfig:
    """Everything that decides the network's shape (and where pretrained parts come from).

    Cost volume: ``max_disp`` (full-resolution pixels; the group-wise
    correlation volume has ``max_disp // 4`` planes at 1/4 resolution),
    ``groups`` correlation groups, and one geometry encoding volume per entry of
    ``intervals``, each ``planes`` planes spaced ``interval`` 1/4-resolution pixels
    apart (IGEV++: 48 planes at 1, 2, 4). Update: ``gru_layers`` ConvGRUs of
    ``hidden_dim`` channels, lookups of radius ``corr_radius`` over
    ``corr_levels`` pyramid levels, ``train_iters`` / ``test_iters`` updates.

    Features: ``variant`` picks the extractor (``igev``: MobileNetV2 with
    IGEV's decoder; ``resnet+dinov2`` / ``vgg19+dinov2``: a timm CNN fused with
    DINOv2; ``aquastereo``: the X3D video backbone over [P1, L, R, P2] fused with
    DINOv2; ``aquastereo-reference``: the authors' released encoder, see
    :mod:`.reference`). ``backbone`` is the timm model name (default per variant),
    ``feature_channels`` what the fused extractors hand the matcher at 1/4,
    1/8, 1/16, 1/32 (IGEV's MobileNetV2 layout by default). ``dino`` is
    ``vits14``, ``vitb14``, ``tiny`` (tests) or ``none``; ``dino_registers`` is
    read from ``dino_weights`` when left empty. ``x3d_width``/``x3d_depth``
    are X3D's width/depth factors (X3D-L: 2.0 / 5.0). ``frame_order``:
    ``paper`` [P1, L, R, P2] or ``reference`` [L, P1, P2, R] (features are read
    from frames 1 and 2 either way, as the authors' code does);
    ``perception_size`` is the stored size of the learnable frames (resized to
    the input).

    Weights (local files only, never a hub): ``backbone_weights`` (timm
    state dict), ``dino_weights`` (DINOv2 .pth or .safetensors, Meta's or
    timm's keys), ``x3d_weights`` (PyTorchVideo's X3D_L.pyth), ``weights`` (a
    full AquaStereo checkpoint, loaded last).
    """

    variant: str = "igev"
    max_disp: int = 768
    planes: int = 48
    intervals: tuple[int, ...] = (1, 2, 4)
    groups: int = 8
    hidden_dim: int = 128
    gru_layers: int = 3
    corr_radius: int = 4
    corr_levels: int = 2
    train_iters: int = 22
    test_iters: int = 32
    stem_channels: tuple[int, int] = (32, 48)
    context_channels: tuple[int, int, int] = (64, 96, 128)
    feature_channels: tuple[int, int, int, int] = (48, 64, 192, 160)
    backbone: str | None = None
    backbone_weights: str | None = None
    dino: str | None = None
    dino_weights: str | None = None
    dino_registers: int | None = None
    x3d_width: float = 2.0
    x3d_depth: float = 5.0
    x3d_weights: str | None = None
    frame_order: str = "paper"
    perception_size: tuple[int, int] = (512, 512)
    perception_init_std: float = 0.02
    weights: str | None = None

    def __post_init__(self) -> None:
        for name in ("intervals", "stem_channels", "context_channels", "feature_channels", "perception_size"):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                setattr(self, name, tuple(value))
        self.validate()

    def validate(self) -> None:
        def bad(msg: str) -> InputError:
            return InputError(f"model config: {msg}")

        if self.variant not in VARIANTS:
            raise bad(f"unknown variant {self.variant!r}: use one of {', '.join(VARIANTS)}")
        if self.dino is not None and self.dino not in DINO_KINDS:
            raise bad(f"unknown dino {self.dino!r}: use one of {', '.join(DINO_KINDS)}")
        if self.frame_order not in FRAME_ORDERS:
            raise bad(f"unknown frame_order {self.frame_order!r}: use paper or reference")
        if self.max_disp <= 0 or self.max_disp % 4:
            raise bad(f"max_disp must be a positive multiple of 4, got {self.max_disp}")
        if self.planes <= 0 or self.planes % 8:
            raise bad(f"planes must be a positive multiple of 8 (the hourglass halves it three times), got {self.planes}")
        if not self.intervals or any(int(k) != k or k < 1 for k in self.intervals):
            raise bad(f"intervals must be positive integers, got {list(self.intervals)}")
        if self.planes * max(self.intervals) > self.max_disp // 4:
            raise bad(f"planes x largest interval ({self.planes} x {max(self.intervals)}) exceeds the "
                      f"{self.max_disp // 4} planes of max_disp {self.max_disp} at 1/4 resolution")
        if self.gru_layers not in (1, 2, 3):
            raise bad(f"gru_layers must be 1, 2 or 3, got {self.gru_layers}")
        if min(self.hidden_dim, self.corr_radius + 1, self.corr_levels, self.train_iters, self.test_iters) < 1:
            raise bad("hidden_dim, corr_levels, train_iters and test_iters must be positive, corr_radius >= 0")
        if len(self.stem_channels) != 2 or len(self.context_channels) != 3 or len(self.feature_channels) != 4:
            raise bad("stem_channels has 2 entries, context_channels 3, feature_channels 4")
        if len(self.perception_size) != 2 or min(self.perception_size) < 1:
            raise bad(f"perception_size must be [height, width], got {list(self.perception_size)}")
        if self.groups < 1:
            raise bad(f"groups must be positive, got {self.groups}")
        if self.dino_registers is not None and self.dino_registers < 0:
            raise bad(f"dino_registers must be >= 0, got {self.dino_registers}")
        if self.variant == "aquastereo-reference":
            if self.dino == "none":
                raise bad("the aquastereo-reference variant is built around DINOv2 (dino: vits14 or vitb14)")
            if self.dino_registers:
                raise bad("the aquastereo-reference variant builds DINOv2 without register tokens, as the authors' "
                          "code does (a reg4 file's are dropped): leave dino_registers out or 0")
            if self.frame_order != "reference":
                raise bad("the aquastereo-reference variant stacks [L, P1, P2, R] (frame_order: reference)")

    def resolved(self) -> "ModelConfig":
        """A copy with the per-variant defaults (backbone, dino) filled in."""
        return dataclasses.replace(self, backbone=self.backbone or _DEFAULT_BACKBONE[self.variant],
                                   dino=self.dino or _DEFAULT_DINO[self.variant])

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None, where: str = "model config") -> "ModelConfig":
        """Build from a mapping; ``preset: NAME`` starts from a preset, other keys override it."""
        if data is not None and not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping of fields, got {type(data).__name__}")
        data = dict(data or {})
        base = preset(data.pop("preset")) if "preset" in data else cls()
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"{where}: unknown fields: {', '.join(unknown)} (known: preset, {', '.join(sorted(known))})")
        values = {**dataclasses.asdict(base), **data}
        try:
            return cls(**values)
        except TypeError as exc:
            raise InputError(f"{where}: {exc}") from None


PRESETS: dict[str, dict[str, Any]] = {
    # IGEV++ as published: MobileNetV2 features, max_disp 768, 48 planes at 1/2/4, 22/32 iterations.
    "igev": {},
    # Trains on a CPU: fewer channels and iterations, max_disp 192 (48 planes at 1/4: 16 at 1, 2, 3).
    "small": dict(max_disp=192, planes=16, intervals=(1, 2, 3), hidden_dim=64, gru_layers=2,
                  train_iters=8, test_iters=12, stem_channels=(16, 24), context_channels=(32, 48, 64),
                  backbone="mobilenetv2_050"),
    "resnet+dinov2": dict(variant="resnet+dinov2"),
    "vgg19+dinov2": dict(variant="vgg19+dinov2"),
    "aquastereo": dict(variant="aquastereo", dino="vits14"),
    "aquastereo-vitb": dict(variant="aquastereo", dino="vitb14"),
    # The authors' released model (qz-wei/AquaStereo): IGEV++ with their encoder, which differs from the
    # paper's description (see aquastereo.stereo.models.reference). For their AquaStereo_vit{s,b}_best.pth.
    "aquastereo-reference": dict(variant="aquastereo-reference", dino="vits14", frame_order="reference"),
    "aquastereo-reference-vitb": dict(variant="aquastereo-reference", dino="vitb14", frame_order="reference"),
    # PSMNet (Chang & Chen 2018), a baseline of the paper's Tables 1-2: its own CNN + SPP, 192 px.
    # (planes / intervals are IGEV++'s and unused; set to values max_disp 192 accepts.)
    "psmnet": dict(variant="psmnet", max_disp=192, planes=16, intervals=(1, 2, 3), test_iters=1, train_iters=1),
    # StereoBase (Guo et al. 2023, OpenStereo), a baseline of the paper's Table 2: IGEV-Stereo's design,
    # group-wise + concatenation volume over 48 planes (max_disp 192), 22/32 iterations.
    # (planes / intervals are IGEV++'s and unused; set to the one volume it builds.)
    "stereobase": dict(variant="stereobase", max_disp=192, planes=48, intervals=(1,)),
}


def preset(name: str) -> ModelConfig:
    """The named preset (see :data:`PRESETS`); variants' names are presets too."""
    if name not in PRESETS:
        raise InputError(f"unknown model preset {name!r}: use one of {', '.join(PRESETS)}")
    return ModelConfig(**PRESETS[name])
