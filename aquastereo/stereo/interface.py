"""The interface every stereo method meets: a pair in, a left disparity out.

Apart from :mod:`.methods` (the built-in methods and the dispatch by name) so
that the matcher's checkpoint method (:mod:`.models.inference`) implements it
without importing the dispatcher that loads it: the dependency runs one way,
methods -> models -> interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..sample import StereoSample


@dataclass
class Prediction:
    """A left disparity (H x W float32, NaN where the method gives none) and what the method reports."""

    disparity: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


class Method(ABC):
    """pair -> disparity. ``name`` is stable; ``to_dict`` records every setting."""

    name: str

    @abstractmethod
    def predict(self, sample: StereoSample) -> Prediction:
        """The left disparity of ``sample`` (its size), x_right = x_left - d."""

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name}
