"""The refiner's settings, as data (no torch here: flags are checked before anything heavy is imported)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class LRSettings:
    """The LR module's settings (:mod:`.consistency`); ``tau_px`` and ``search_px`` in image pixels."""

    lam: float = 0.5
    tau_px: float = 8.0
    temperature: float = 0.1
    search_px: float = 24.0

    def to_dict(self) -> dict:
        return asdict(self)


MODES = ("hybrid", "diffusion")
NOISES = ("shared", "independent")
NOISE_WARPS = ("integral", "bilinear")  # see .noise: integral keeps the warped field i.i.d.
CROSS_VIEWS = ("epipolar", "global", "off")
MAX_STEPS = 1000  # SD 1.5's training schedule has 1000 timesteps


@dataclass(frozen=True)
class RefineSettings:
    mode: str = "hybrid"
    strength: float = 0.35
    steps: int = 50
    guidance: float = 7.5
    noise: str = "shared"
    noise_warp: str = "integral"
    lr_module: bool = True
    cross_view: str = "epipolar"
    epipolar_band: int = 0  # rows of each UNet level a right token sees of the left, each side of its own
    control_scale: float = 1.0
    negative_prompt: str = ""
    lr: LRSettings = field(default_factory=LRSettings)

    def validate(self) -> None:
        if self.mode not in MODES:
            raise InputError(f"--mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.noise not in NOISES:
            raise InputError(f"--noise must be shared or independent, got {self.noise!r}")
        if not (0 < self.strength <= 1):
            raise InputError(f"--strength must be in (0, 1], got {self.strength}")
        if not 1 <= self.steps <= MAX_STEPS:
            raise InputError(f"--steps must be in 1..{MAX_STEPS} (the schedule's timesteps), got {self.steps}")
        if self.noise_warp not in NOISE_WARPS:
            raise InputError(f"noise_warp must be one of {', '.join(NOISE_WARPS)}, got {self.noise_warp!r}")
        if self.cross_view not in CROSS_VIEWS:
            raise InputError(f"--cross-view must be one of {', '.join(CROSS_VIEWS)}, got {self.cross_view!r}")
        if not (isinstance(self.epipolar_band, int) and self.epipolar_band >= 0):
            raise InputError(f"--epipolar-band must be a whole number of rows >= 0, got {self.epipolar_band}")
        if not (0 < self.lr.search_px and 0 < self.lr.tau_px and 0 < self.lr.temperature and 0 <= self.lr.lam <= 1):
            raise InputError(f"the LR module's settings are out of range: {self.lr}")
        if self.mode == "hybrid" and int(self.steps * self.strength) < 1:
            raise InputError(f"--steps {self.steps} at --strength {self.strength} leaves no denoising step "
                             f"(steps x strength < 1); raise --steps to at least {int(np.ceil(1 / self.strength))}")
        if not self.guidance >= 0:
            raise InputError(f"--guidance must be >= 0, got {self.guidance}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["lr"] = self.lr.to_dict()
        return d

    def changed(self) -> list[str]:
        """The fields that differ from the defaults, as their flags (``--lr-module``)."""
        base = RefineSettings()
        return [f"--{k.replace('_', '-')}" for k in asdict(self) if getattr(self, k) != getattr(base, k)]


