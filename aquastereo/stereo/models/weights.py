"""Reading pretrained state dicts from local files, and loading them strictly.

Only files the user names are read: ``.safetensors`` through safetensors,
anything else through ``torch.load(weights_only=True)``. Nothing is fetched.
Errors are one line naming the file, what it should hold, and the keys that
did not match.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import torch
from torch import nn

from ...errors import InputError

_WRAPPERS = ("model_state", "state_dict", "model", "module")


def _short(keys: Iterable[str], limit: int = 6) -> str:
    keys = sorted(keys)
    more = f" ... ({len(keys)} in all)" if len(keys) > limit else ""
    return ", ".join(keys[:limit]) + more


def read_state_dict(path: str | Path, what: str) -> dict[str, torch.Tensor]:
    """The tensors in ``path`` (unwrapping ``model_state``/``state_dict``/``model`` and ``module.``).

    ``what`` says what the file should contain, for the error messages.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise InputError(f"{what} not found: {path} (expected a local file with {what})")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch and safetensors raise many types for a damaged or foreign file
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "Weights only load failed" in str(exc):
            raise InputError(
                f"{path} holds Python objects besides tensors (e.g. a pickled optimizer or scheduler), which are "
                "not unpickled here; if you trust the file, keep only its weights with: python -c \"import torch; "
                f"c = torch.load('{path}', weights_only=False); torch.save(c.get('model_state', c), "
                "'weights.pth')\"") from None
        raise InputError(f"cannot read {what} from {path}: {first[:200]}") from None
    for _ in range(3):
        if isinstance(state, dict):
            inner = next((state[k] for k in _WRAPPERS if isinstance(state.get(k), dict)), None)
            if inner is not None:
                state = inner
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(f"{path} does not hold a state dict of tensors ({what} expected)")
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


def load_strict(module: nn.Module, state: dict[str, torch.Tensor], what: str, path: str | Path) -> None:
    """``module.load_state_dict(state, strict=True)`` with a one-line error naming the keys."""
    own = module.state_dict()
    missing = set(own) - set(state)
    unexpected = set(state) - set(own)
    shapes = [k for k in set(own) & set(state) if own[k].shape != state[k].shape]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing keys: {_short(missing)}")
        if unexpected:
            parts.append(f"unexpected keys: {_short(unexpected)}")
        if shapes:
            k = sorted(shapes)[0]
            parts.append(f"shape mismatch for {len(shapes)} keys, e.g. {k}: file {tuple(state[k].shape)} "
                         f"vs model {tuple(own[k].shape)}")
        raise InputError(f"{path} does not fit the {what}: {'; '.join(parts)}")
    module.load_state_dict(state, strict=True)
