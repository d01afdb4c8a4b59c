"""Reading pretrained state dicts from local files, and loading them strictly.

Only files the user names are read: ``.safetensors`` through safetensors,
anything else through ``torch.load(weights_only=True)``. Nothing is fetched.
A training checkpoint that also pickles its optimiser or scheduler objects (the
AquaStereo authors' ``train.py`` under torch 2.0 stores OneCycleLR's state with
a bound method in it) is read by the same weights-only unpickler with a short,
fixed list of those globals replaced by inert stand-ins (:data:`TRAINING_STATE`):
nothing from the file is ever called; any other global is refused by name.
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


class _Inert:
    """Stands in for a pickled optimiser or scheduler object: takes its state, keeps none, runs nothing."""

    def __init__(self, *args, **kwargs) -> None:
        pass

    def __setstate__(self, state) -> None:
        pass


def _inert_getattr(obj, name):  # a pickled bound method: (getattr, (obj, name)); never looked up
    return f"<method {name}>"


def _plain_defaultdict(*args):  # the optimiser's per-parameter state: a plain dict, no factory called
    return {}


_OPTIMISERS = ("adamw.AdamW", "adam.Adam", "sgd.SGD", "rmsprop.RMSprop")
_SCHEDULERS = ("OneCycleLR", "StepLR", "MultiStepLR", "ExponentialLR", "CosineAnnealingLR",
               "CosineAnnealingWarmRestarts", "LinearLR", "ConstantLR", "PolynomialLR", "ReduceLROnPlateau")
# (stand-in, the global it replaces): what a training checkpoint's optimiser/scheduler state may name
TRAINING_STATE = ([(_Inert, f"torch.optim.{n}") for n in _OPTIMISERS]
                  + [(_Inert, f"torch.optim.lr_scheduler.{n}") for n in _SCHEDULERS]
                  + [(_inert_getattr, "builtins.getattr"), (_plain_defaultdict, "collections.defaultdict"), dict])


def load_torch_file(path: str | Path):
    """A ``torch.save`` file read with ``weights_only=True``; a training checkpoint whose optimiser or
    scheduler objects were pickled is read with those as inert stand-ins (:data:`TRAINING_STATE`)."""
    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:
        if "Weights only load failed" not in str(exc):
            raise
    return _load_training_checkpoint(Path(path))


def _load_training_checkpoint(path: Path):
    """``torch.load(weights_only=True)`` with :data:`TRAINING_STATE` allowed as inert stand-ins."""
    import re

    try:
        with torch.serialization.safe_globals(TRAINING_STATE):
            return torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:
        text = str(exc)
        m = re.search(r"[Uu]nsupported (?:global: )?GLOBAL ([\w.]+)", text)
        if m:
            raise InputError(f"{path}: its pickle names {m.group(1)}, which is not allowed here (only tensors and "
                             "the optimiser/scheduler state of a training checkpoint are read); if you trust the "
                             "file, keep only its weights with: python -c \"import torch; c = torch.load("
                             f"'{path}', weights_only=False); torch.save(c.get('model_state', c), 'weights.pth')\"") \
                from None
        raise  # damaged or foreign: the caller names the file in its own words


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
            state = load_torch_file(path)
    except InputError:
        raise
    except Exception as exc:  # torch and safetensors raise many types for a damaged or foreign file
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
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
