"""The project's own dataset store (format v1), read for evaluation.

``DIR/manifest.jsonl`` holds one JSON line per complete sample with ``id``,
``files`` ({name: {"path", "sha256"}}) and ``calibration``; the files are
``samples/<id>/left.png right.png disparity.pfm valid.png``. The split is the
line's ``split`` when present, or the value at ``split_by`` (a dotted key such
as ``condition.water_type``), else ``all``.

``pair="clean"`` (the ``aquastereo-clean:DIR`` spec) reads each sample's clean
source pair (``clean_left.png``, ``clean_right.png``: the terrestrial pair the
underwater one was rendered from, with the same disparity) instead of the
underwater pair: a teacher for self-distillation trains on it.

``mask`` says which pixels count: ``observable`` (the default) takes those
of ``valid.png`` that ``observable.png`` also marks (the direct signal
clears the camera's floor in both views: :mod:`aquastereo.render.observability`);
``valid`` takes ``valid.png`` alone (the default for the clean pair, which
the water does not hide). A sample written before ``observable.png``
existed counts its valid pixels, and says so (``meta["mask"]``). The choice
is in the dataset's record, and so in every result made from it.
"""

from __future__ import annotations

from pathlib import Path

from ...errors import InputError
from ...io import read_image, read_mask, read_pfm
from ...io.store import read_manifest
from ...sample import Calibration, StereoSample
from .base import Dataset, Entry, clean_ground_truth, layout_error, require_root

EXPECTED = "DIR/manifest.jsonl and DIR/samples/<id>/left.png, right.png, disparity.pfm[, valid.png]"


def _dotted(line: dict, key: str):
    cur = line
    for part in key.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return None
        cur = cur[part]
    return cur


def _file(root: Path, line: dict, sid: str, name: str) -> Path:
    files = line.get("files") or {}
    for key, rec in files.items():
        path = rec.get("path") if isinstance(rec, dict) else None
        if path and (key == name or Path(path).name == name):
            p = Path(path)
            return p if p.is_absolute() else root / p
    return root / "samples" / sid / name


PAIRS = {"underwater": ("left.png", "right.png"), "clean": ("clean_left.png", "clean_right.png")}


def sample_file(root: Path, line: dict, name: str) -> Path:
    """Where a store's sample keeps file ``name`` (as its manifest line lists it)."""
    return _file(root, line, str(line["id"]), name)


MASKS = ("observable", "valid")


def open_store(root=None, split_by: str | None = None, pair: str = "underwater", mask: str | None = None,
               **_: object) -> Dataset:
    """Samples of an aquastereo dataset folder, in id order (the manifest is in completion order)."""
    if pair not in PAIRS:
        raise InputError(f"aquastereo: pair must be one of {', '.join(PAIRS)}, got {pair!r}")
    if mask is None:  # the clean pair shows its whole scene: what the water hides is the underwater pair's
        mask = "observable" if pair == "underwater" else "valid"
    if mask not in MASKS:
        raise InputError(f"aquastereo: mask must be one of {', '.join(MASKS)}, got {mask!r}")
    root = require_root(root, "aquastereo", EXPECTED)
    manifest = root / "manifest.jsonl"
    if not manifest.is_file():
        raise layout_error("aquastereo", root, EXPECTED)
    entries = []
    for line in sorted(read_manifest(root), key=lambda x: x["id"]):
        if "calibration" not in line:
            raise InputError(f"aquastereo: {manifest}: sample {line['id']} has no 'calibration'")
        sid = str(line["id"])
        split = line.get("split") or (_dotted(line, split_by) if split_by else None) or "all"
        entries.append(Entry(sid, str(split), sample_loader(root, line, PAIRS[pair], mask)))
    if not entries:
        raise layout_error("aquastereo", root, EXPECTED, "an empty manifest.jsonl")
    name = "aquastereo" if pair == "underwater" else "aquastereo-clean"
    return Dataset(name, f"{name}:{root}", entries, default_protocol="paper",
                   info={"split_by": split_by, "pair": pair,
                         "mask": "valid.png and observable.png" if mask == "observable" else "valid.png"})


def _listed(line: dict, name: str) -> bool:
    return any(Path(rec.get("path", "")).name == name for rec in (line.get("files") or {}).values()
               if isinstance(rec, dict))


def sample_loader(root: Path, line: dict, views: tuple[str, str] = PAIRS["underwater"], mask: str = "observable"):
    """A function that reads one manifest line's sample (``views``: which pair; ``mask``: which pixels
    count, see the module docstring) as a StereoSample."""
    sid = str(line["id"])

    def load() -> StereoSample:
        paths = {n: _file(root, line, sid, n) for n in (*views, "disparity.pfm", "valid.png")}
        for n in (*views, "disparity.pfm"):
            if not paths[n].is_file():
                raise InputError(f"aquastereo: sample {sid}: missing {paths[n]}")
        disp = read_pfm(paths["disparity.pfm"])
        disp, gt_masked = clean_ground_truth(disp, str(paths["disparity.pfm"]))
        for name in ("valid.png", "observable.png"):
            if _listed(line, name) and not _file(root, line, sid, name).is_file():
                raise InputError(f"aquastereo: sample {sid}: missing {_file(root, line, sid, name)} "
                                 "(listed in the manifest)")
        valid = read_mask(paths["valid.png"]) if paths["valid.png"].is_file() else None
        used = "valid.png" if valid is not None else "finite disparity"
        if mask == "observable":
            obs_path = _file(root, line, sid, "observable.png")
            if obs_path.is_file():
                observable = read_mask(obs_path)
                valid = observable if valid is None else valid & observable
                used = "valid.png and observable.png"
            else:
                used += " (no observable.png: a sample written before it)"
        return StereoSample(left=read_image(paths[views[0]]), right=read_image(paths[views[1]]),
                            disparity=disp, calibration=Calibration.from_dict(line["calibration"]),
                            source=f"aquastereo:{root}#{sid}", valid=valid,
                            meta={"gt_masked": gt_masked, "mask": used,
                                  **({"ndisp": line["ndisp"]} if line.get("ndisp") else {})})
    return load
