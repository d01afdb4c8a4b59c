"""Where source stereo pairs come from: the embedded Middlebury pair, procedural scenes, folders.

A source spec is a string: ``middlebury-motorcycle``, ``procedural`` (or
``procedural:HxW``), or ``folder:PATH``. :func:`open_source` resolves it to a
:class:`Source`, whose :meth:`Source.get` returns a :class:`StereoSample`.
"""

from .base import Source, resize_sample
from .registry import open_source

__all__ = ["Source", "open_source", "resize_sample"]
