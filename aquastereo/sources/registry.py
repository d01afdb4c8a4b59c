"""Source specs to sources: ``middlebury-motorcycle``, ``procedural[:HxW]``, ``folder:PATH``.

Above :mod:`.base` and the concrete sources, which import only :mod:`.base`; each concrete source is
imported when its spec is opened.
"""

from __future__ import annotations

from ..errors import InputError
from .base import Source


def open_source(spec: str, seed: int = 0, labeler=None) -> Source:
    """Resolve a source spec (see the package docstring); ``labeler`` labels folder pairs without disparity
    (a :class:`~aquastereo.sources.pseudo.PseudoLabeler`)."""
    from .folder import FolderSource
    from .motorcycle import MotorcycleSource
    from .procedural import ProceduralSource

    if spec == "middlebury-motorcycle":
        return MotorcycleSource()
    if spec == "procedural" or spec.startswith("procedural:"):
        return ProceduralSource.from_spec(spec, seed)
    if spec.startswith("folder:"):
        return FolderSource(spec[len("folder:"):], labeler=labeler)
    raise InputError(
        f"unknown source {spec!r}: use middlebury-motorcycle, procedural[:HxW] or folder:PATH"
    )
