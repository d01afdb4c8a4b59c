"""Importing released weights: an official IGEV++ file or the authors' AquaStereo release becomes our
checkpoint (``aquastereo import-weights``).

The key maps live with the formats (:mod:`.models.official`, :mod:`.models.reference`); reading a
foreign file into a built model is :mod:`.models.foreign`. This module sits above both those and
:mod:`.checkpoint`, since an import builds the model and writes our checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..io.store import sha256_file
from .checkpoint import save_checkpoint
from .models.build import build_model
from .models.config import ModelConfig
from .models.official import SIGNATURE, convert_official, looks_official
from .models.reference import USE_REFERENCE, convert_reference, describe_mismatch, looks_reference, strip_module
from .models.weights import load_strict, read_state_dict


def import_official_igev(src: str | Path, out: str | Path) -> dict[str, object]:
    """Read an official IGEV++ checkpoint, map every key strictly, write an AquaStereo checkpoint."""

    src = Path(src)
    state = read_state_dict(src, "official IGEV++ weights (e.g. sceneflow.pth from gangweix/IGEV-plusplus)")

    if looks_reference(state):
        raise InputError(f"{src} is the AquaStereo authors' release, not official IGEV++: "
                         f"{USE_REFERENCE}")
    if not looks_official(state):
        raise InputError(f"{src} is not an official IGEV++ state dict: none of {', '.join(SIGNATURE)} is in it "
                         f"(first keys: {', '.join(sorted(state)[:3])})")
    model = build_model(ModelConfig.from_dict({"variant": "igev"}), pretrained=False)
    load_strict(model, convert_official(state, src), "igev preset (official IGEV++)", src)
    digest = sha256_file(src)
    meta = {"imported_from": str(src), "source_sha256": digest, "source_format": "official IGEV++ (IGEV-plusplus)",
            "official_keys": len(state), "mapped_keys": len(model.state_dict()),
            "input_range": "0..1 (the official code takes 0..255 and normalises inside; same transform)"}
    paths = save_checkpoint(out, model, meta=meta)
    return {"checkpoint": str(paths[0]), "config": str(paths[1]), **meta}


def import_reference(preset_name: str, src: str | Path, out: str | Path) -> dict[str, object]:
    """Read an authors' checkpoint, map every key strictly into ``preset_name``, write our checkpoint."""

    src = Path(src)
    state = read_state_dict(src, "an AquaStereo release checkpoint (AquaStereo_vits_best.pth or "
                                 "AquaStereo_vitb_best.pth from qz-wei/AquaStereo)")
    why = describe_mismatch(state, src, preset_name)
    if why:
        raise InputError(why)
    mapped, dropped = convert_reference(state, src)
    bare = strip_module(state)  # the keys as the release names them, without DataParallel's prefix
    model = build_model(ModelConfig.from_dict({"preset": preset_name}), pretrained=False)
    load_strict(model, mapped, f"{preset_name} preset (the authors' AquaStereo)", src)
    meta = {"imported_from": str(src), "source_sha256": sha256_file(src),
            "source_format": "AquaStereo release (qz-wei/AquaStereo)", "source_keys": len(bare),
            "mapped_keys": len(mapped), "dropped_keys": dropped,
            "aliases_dropped": sum(".norm3." in k for k in bare),
            "input_range": "0..1 (the authors' code takes 0..255 and normalises inside; same transform)"}
    paths = save_checkpoint(out, model, meta=meta)
    return {"checkpoint": str(paths[0]), "config": str(paths[1]), **meta}
