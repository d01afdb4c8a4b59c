"""Checkpoints in formats from elsewhere, read into a built matcher: the official IGEV++ release and the
authors' AquaStereo release, recognised by their keys and renamed into ours (:mod:`.official`,
:mod:`.reference` hold the key maps).

It sits below :mod:`.build` and :mod:`..checkpoint`, which both load weights through it, and imports
neither.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn

from ...errors import InputError
from .official import convert_official, looks_official
from .reference import USE_REFERENCE, convert_reference, describe_mismatch, looks_paper_preset, looks_reference, vit_of
from .weights import load_strict, read_state_dict


def load_weights_into(model: nn.Module, path: str | Path) -> None:
    """Load a full matcher checkpoint's tensors into ``model``, strictly (one line naming the keys); an
    official IGEV++ file or the authors' release is renamed into our keys first."""
    state = read_state_dict(path, "an AquaStereo matcher checkpoint")
    variant = getattr(getattr(model, "module", model), "config", None)
    variant = getattr(variant, "variant", None)
    if looks_reference(state):  # the authors' AquaStereo release: rename, drop what their forward never uses
        if variant != "aquastereo-reference":
            raise InputError(f"{path} is the AquaStereo authors' release (their encoder), but the model config is "
                             f"the {variant} variant: {USE_REFERENCE}")
        state = convert_reference(state, path)[0]
    elif variant == "aquastereo-reference" and looks_paper_preset(state):
        raise InputError(describe_mismatch(state, path, "aquastereo-reference"))
    elif looks_official(state):  # a released IGEV++ file (sceneflow.pth, ...): rename its keys
        state = convert_official(state, path)
    load_strict(getattr(model, "module", model), state, "matcher", path)


def foreign_model(path: Path) -> dict[str, Any] | None:
    """The model config and provenance of a foreign file: ``{"model": ..., "meta": ...}``, None when its keys
    are of no known format."""
    state = read_state_dict(path, "a matcher checkpoint")
    if looks_reference(state):  # the authors' AquaStereo release (AquaStereo_vit{s,b}_best.pth)
        return {"model": {"preset": vit_of(state)[1]},
                "meta": {"imported_from": str(path), "source_format": "AquaStereo release (qz-wei/AquaStereo)"}}
    if looks_official(state):
        return {"model": {"variant": "igev"},
                "meta": {"imported_from": str(path), "source_format": "official IGEV++ (IGEV-plusplus)"}}
    return None
