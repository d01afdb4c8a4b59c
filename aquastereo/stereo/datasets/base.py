"""The dataset interface: an ordered list of entries, each loaded on demand."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from ...errors import InputError
from ...geometry import check_sign, clean_ground_truth  # noqa: F401 - loaders import them from here
from ...sample import Calibration, StereoSample


@dataclass(frozen=True)
class Entry:
    """One pair of a dataset: a stable ``id``, its ``split`` and how to load it."""

    id: str
    split: str
    load: Callable[[], StereoSample] = field(compare=False, repr=False)


@dataclass
class Dataset:
    """An ordered, finite dataset. ``dataset[i]`` loads the i-th :class:`StereoSample`.

    Loaded samples carry ``meta["split"]`` and, when the dataset ships one,
    ``meta["noc"]`` (H x W bool, True where not occluded).
    """

    name: str
    spec: str
    entries: list[Entry]
    default_protocol: str = "paper"
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, index: int) -> StereoSample:
        entry = self.entries[index]
        sample = entry.load()
        sample.id = entry.id
        sample.meta.setdefault("split", entry.split)
        return sample

    def __iter__(self) -> Iterator[StereoSample]:
        for i in range(len(self)):
            yield self[i]

    @property
    def splits(self) -> list[str]:
        seen: list[str] = []
        for e in self.entries:
            if e.split not in seen:
                seen.append(e.split)
        return seen

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "spec": self.spec, "size": len(self),
                "splits": self.splits, "default_protocol": self.default_protocol, **self.info}


def require_root(root: str | Path | None, name: str, expected: str) -> Path:
    """``root`` as an existing directory, or an InputError saying what was expected."""
    if root is None or str(root) == "":
        raise InputError(f"dataset {name} needs a root: use {name}:ROOT ({expected})")
    path = Path(root).expanduser()
    if not path.is_dir():
        raise InputError(f"{name}: root {path} is not a directory (expected {expected})")
    return path


def layout_error(name: str, root: Path, expected: str, found: str | None = None) -> InputError:
    """The one-line error for a root without the expected layout."""
    if found is None:
        found = describe(root)
    return InputError(f"{name}: {root} does not have the expected layout: expected {expected}; found {found}")


def describe(root: Path, limit: int = 8) -> str:
    """A short listing of a folder's top level, for error messages."""
    try:
        names = sorted(p.name + ("/" if p.is_dir() else "") for p in root.iterdir())
    except OSError:
        return "an unreadable folder"
    if not names:
        return "an empty folder"
    more = f" ... ({len(names)} entries)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def require_file(path: Path, what: str) -> Path:
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    return path


def nominal_calibration(width: int, height: int, baseline: float = 1.0) -> Calibration:
    """A stand-in calibration (90 degree field of view) for datasets that ship none.

    Evaluation never uses it; samples built with it say so in ``meta``.
    """
    return Calibration(fx=width / 2.0, fy=width / 2.0, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0,
                       baseline=baseline)
