"""Progress within one sample: long steps say which step they are in, to whoever listens.

Renderers call :func:`report` (``"left view: veil"``); ``generate`` listens
(:func:`listening`) and shows the step beside its progress bar, so a large
pair that takes a minute does not look stuck at 0/1. Nobody listens in
worker processes or Ray tasks: there :func:`report` does nothing.
"""

from __future__ import annotations

import contextvars
from contextlib import contextmanager
from typing import Callable, Iterator

_listener: contextvars.ContextVar[Callable[[str], None] | None] = contextvars.ContextVar("aquastereo_stage",
                                                                                        default=None)


def report(step: str) -> None:
    """Say which step of the current sample is starting (a no-op when nobody listens)."""
    listener = _listener.get()
    if listener is not None:
        listener(step)


@contextmanager
def listening(listener: Callable[[str], None]) -> Iterator[None]:
    """Within the block, :func:`report` calls ``listener(step)``."""
    token = _listener.set(listener)
    try:
        yield
    finally:
        _listener.reset(token)


@contextmanager
def prefixed(prefix: str) -> Iterator[None]:
    """Within the block, steps are reported as ``"prefix: step"`` (to the same listener)."""
    outer = _listener.get()
    if outer is None:
        yield
        return
    with listening(lambda step: outer(f"{prefix}: {step}")):
        yield
