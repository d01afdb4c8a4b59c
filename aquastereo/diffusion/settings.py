"""The refiner's settings, as data (no torch here: flags are checked before anything heavy is imported)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class LRSettings:
    lam: float = 0.5
    tau: float = 1.0
    temperature: float = 0.1
    offsets: int = 3

    def to_dict(self) -> dict:
        return asdict(self)


MODES = ("hybrid", "diffusion")
NOISES = ("shared", "independent")


@dataclass(frozen=True)
class RefineSettings:
    mode: str = "hybrid"
    strength: float = 0.35
    steps: int = 50
    guidance: float = 7.5
    noise: str = "shared"
    lr_module: bool = True
    cross_view: bool = True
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
        if self.steps < 1:
            raise InputError(f"--steps must be at least 1, got {self.steps}")
        if self.mode == "hybrid" and int(self.steps * self.strength) < 1:
            raise InputError(f"--steps {self.steps} at --strength {self.strength} leaves no denoising step "
                             f"(steps x strength < 1); raise --steps to at least {int(np.ceil(1 / self.strength))}")
        if self.guidance < 0:
            raise InputError(f"--guidance must be >= 0, got {self.guidance}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["lr"] = self.lr.to_dict()
        return d


