"""The dataset store, format v1 (see DESIGN.md).

::

    DIR/dataset.json        format version, command, resolved config, package versions
    DIR/manifest.jsonl      one line per complete sample, appended last
    DIR/samples/<id>/...    one self-describing sample per folder

A sample is written into ``DIR/.partial/<id>`` and renamed into
``samples/<id>``; only then is its manifest line appended (one ``write`` of
one line, then fsync). A killed run therefore leaves at most a partial
folder, or a renamed folder without a manifest line; :meth:`DatasetStore.open`
removes both, so rerunning the same command completes the dataset.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import InputError

FORMAT_VERSION = 1
MANIFEST = "manifest.jsonl"
DATASET_JSON = "dataset.json"
SAMPLES = "samples"
PARTIAL = ".partial"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(root: str | Path) -> list[dict[str, Any]]:
    """The complete manifest lines of a store; a torn last line (killed mid-write) is ignored."""
    path = Path(root) / MANIFEST
    if not path.exists():
        return []
    lines = []
    for raw in path.read_text().splitlines(keepends=True):
        if not raw.endswith("\n"):
            break
        try:
            lines.append(json.loads(raw))
        except json.JSONDecodeError:
            break
    return lines


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class DatasetStore:
    """A dataset folder opened for writing (use :meth:`open`)."""

    def __init__(self, root: Path, info: dict[str, Any]) -> None:
        self.root = root
        self.info = info

    @classmethod
    def open(cls, root: str | Path, identity: dict[str, Any], info: dict[str, Any]) -> "DatasetStore":
        """Create ``root`` or reopen it to resume.

        ``identity`` is what makes two runs the same dataset (the resolved
        config less the sample count and worker settings). Reopening a store
        whose identity differs, or a non-empty folder that is not a store,
        raises :class:`InputError` and touches nothing.
        """
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise InputError(f"output {root} exists and is not a folder")
        meta_path = root / DATASET_JSON
        if meta_path.exists():
            try:
                existing = json.loads(meta_path.read_text())
            except (json.JSONDecodeError, OSError) as exc:
                raise InputError(f"{meta_path} is unreadable ({exc}); not touching {root}") from None
            if existing.get("format_version") != FORMAT_VERSION:
                raise InputError(f"{root} holds a dataset of format {existing.get('format_version')!r}, not {FORMAT_VERSION}")
            if existing.get("identity") != identity:
                old = existing.get("identity") or {}
                keys = sorted(k for k in set(old) | set(identity) if old.get(k) != identity.get(k))
                raise InputError(
                    f"{root} holds a different dataset (differs in: {', '.join(keys) or 'config'}); choose another --out"
                )
        elif root.exists() and any(root.iterdir()):
            raise InputError(f"{root} is not empty and holds no AquaStereo dataset; choose another --out")
        try:
            root.mkdir(parents=True, exist_ok=True)
            (root / SAMPLES).mkdir(exist_ok=True)
            if not meta_path.exists():
                record = {"format_version": FORMAT_VERSION, "identity": identity, **info}
                _atomic_write_text(meta_path, json.dumps(record, indent=2, sort_keys=True) + "\n")
        except OSError as exc:
            raise InputError(f"cannot write to {root}: {exc.strerror or exc}") from None
        store = cls(root, info)
        store._tidy()
        return store

    def _tidy(self) -> None:
        """Remove what a killed run left: partial folders, and renamed folders without a manifest line."""
        shutil.rmtree(self.root / PARTIAL, ignore_errors=True)
        done = self.completed_ids()
        for folder in (self.root / SAMPLES).iterdir():
            if folder.is_dir() and folder.name not in done:
                shutil.rmtree(folder)
        path = self.root / MANIFEST
        if path.exists():
            text = path.read_text()
            good = "".join(json.dumps(line, sort_keys=True) + "\n" for line in read_manifest(self.root))
            if good != text:  # drop a torn last line so the next append starts clean
                _atomic_write_text(path, good)

    def completed_ids(self) -> set[str]:
        return {line["id"] for line in read_manifest(self.root)}

    @staticmethod
    def partial_dir(root: Path, sample_id: str) -> Path:
        """A fresh folder to write one sample into before :meth:`finalise` (worker-safe)."""
        path = Path(root) / PARTIAL / sample_id
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        return path

    @staticmethod
    def finalise(root: Path, sample_id: str, record: dict[str, Any]) -> dict[str, Any]:
        """Checksum the partial folder's files and rename it into place; returns the manifest line.

        Safe to call from a worker process: it touches only this sample's folders.
        """
        partial = root / PARTIAL / sample_id
        files = {
            p.name: {"path": f"{SAMPLES}/{sample_id}/{p.name}", "sha256": sha256_file(p), "bytes": p.stat().st_size}
            for p in sorted(partial.iterdir())
        }
        final = root / SAMPLES / sample_id
        if final.exists():
            shutil.rmtree(final)
        os.replace(partial, final)
        return {"id": sample_id, **record, "files": files}

    def append(self, line: dict[str, Any]) -> None:
        """Append one manifest line: the sample is complete once this returns."""
        data = (json.dumps(line, sort_keys=True) + "\n").encode()
        fd = os.open(self.root / MANIFEST, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)

    def write_file(self, name: str, writer: Callable[[Path], None]) -> None:
        """Write a top-level file (e.g. the contact sheet) atomically."""
        tmp = self.root / f".{name}.tmp"
        writer(tmp)
        os.replace(tmp, self.root / name)
