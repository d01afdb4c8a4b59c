"""The dataset store, format v1 (see DESIGN.md): crash-safe, with many writers.

::

    DIR/dataset.json        format version, identity, command, packages, planned sample count
    DIR/manifest.jsonl      one line per complete sample, appended last
    DIR/samples/<id>/...    one self-describing sample per folder (meta.json lists its files' checksums)
    DIR/.claims/<id>        a lock file per sample being rendered (flock; released by the kernel on death)
    DIR/.partial/<id>       a sample being written by the process that holds its claim
    DIR/.manifest.lock      serialises appends to and rewrites of the manifest
    DIR/.damaged/           sample folders whose files failed their checksums, moved aside, never deleted

Writing one sample (:meth:`DatasetStore.commit`): every file is written into
``.partial/<id>`` and fsynced, then ``meta.json`` (with the other files'
checksums), the folder is fsynced and renamed to ``samples/<id>``, the
``samples`` folder is fsynced, and only then is the manifest line appended
under the manifest lock (one ``write``, then fsync). The line is a pure
function of the folder (:func:`line_from_folder`), so a folder whose line was
lost (a crash between rename and append) is completed by re-deriving it.

Many writers: a sample is rendered only by the process that holds the
exclusive ``flock`` on ``.claims/<id>``. A dead process's locks are released
by the kernel (on NFS, by the lock lease), so its samples are reclaimed by
the next writer that asks. Nothing a writer does touches a sample it has not
claimed, and nothing in ``samples/`` is ever deleted.

One manifest reader for the whole project: :func:`scan_manifest` (every
line, with line numbers and problems) and :func:`read_manifest` (the lines,
refusing a corrupt one). A torn last line (a writer killed mid-append) is
ignored by readers and cut off by the next append.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import math
import os
import shutil
import socket
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from ..errors import InputError

FORMAT_VERSION = 1
MANIFEST = "manifest.jsonl"
DATASET_JSON = "dataset.json"
SAMPLES = "samples"
PARTIAL = ".partial"
CLAIMS = ".claims"
DAMAGED = ".damaged"
MANIFEST_LOCK = ".manifest.lock"
META = "meta.json"
# What a store holds before its dataset.json exists (it is being made by another writer),
# besides dataset.json's own temporary file.
_SKELETON = {SAMPLES, PARTIAL, CLAIMS, MANIFEST_LOCK}
# What a manifest line copies from the sample's meta.json (besides id and files).
LINE_FIELDS = ("source", "seed", "calibration", "scene_scale", "ndisp", "condition", "optics", "renderer",
               "lr_consistency", "observability", "repaired_pixels", "data_mode", "physical_lr_consistency")


# --- strict JSON ---------------------------------------------------------------------------


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def dumps_strict(obj: Any, **kw: Any) -> str:
    """JSON with every non-finite float written as null (never a bare NaN)."""
    return json.dumps(_finite(obj), allow_nan=False, sort_keys=True, **kw)


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# --- durable writes ------------------------------------------------------------------------


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_durable(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``path`` by a uniquely named temporary file, fsync, rename, fsync the folder."""
    tmp = path.with_name(f".{path.name}.{socket.gethostname()}.{os.getpid()}.tmp")
    try:
        write_durable(tmp, data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    fsync_dir(path.parent)


# --- the manifest reader -------------------------------------------------------------------


@dataclass
class ManifestScan:
    """Every line of a manifest: the good ones and what is wrong with the rest."""

    path: Path
    lines: list[dict[str, Any]] = field(default_factory=list)  # good lines, file order, first of duplicates
    numbers: list[int] = field(default_factory=list)  # their 1-based line numbers
    bad: list[tuple[int, str]] = field(default_factory=list)  # (line number, what is wrong)
    duplicates: list[tuple[int, str]] = field(default_factory=list)  # (line number, id listed again)
    torn: bool = False  # the last line has no newline: a writer killed mid-append
    end: int = 0  # byte offset just past the last complete line


def _line_problem(obj: Any) -> str | None:
    if not isinstance(obj, dict):
        return "not a JSON object"
    if not isinstance(obj.get("id"), str) or not obj["id"]:
        return "no sample id"
    if not isinstance(obj.get("files"), dict):
        return "no files"
    return None


def scan_manifest(root: str | Path) -> ManifestScan:
    """Parse ``root/manifest.jsonl`` line by line, keeping line numbers and problems."""
    path = Path(root) / MANIFEST
    scan = ManifestScan(path)
    if not path.exists():
        return scan
    if not path.is_file():
        raise InputError(f"{path} is not a file (a folder or device stands where the manifest belongs): move it "
                         "aside; 'aquastereo check --repair' then rebuilds the manifest from the sample folders")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    seen: set[str] = set()
    offset = 0
    for number, raw in enumerate(data.splitlines(keepends=True), 1):
        if not raw.endswith(b"\n"):
            scan.torn = True
            break
        offset += len(raw)
        scan.end = offset
        if not raw.strip():
            continue
        try:
            obj = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            scan.bad.append((number, f"not JSON ({getattr(exc, 'msg', exc)})"))
            continue
        problem = _line_problem(obj)
        if problem:
            scan.bad.append((number, problem))
        elif obj["id"] in seen:
            scan.duplicates.append((number, obj["id"]))
        else:
            seen.add(obj["id"])
            scan.lines.append(obj)
            scan.numbers.append(number)
    return scan


def repair_hint(root: Path) -> str:
    return f"'aquastereo check {root} --repair' rebuilds it from the sample folders"


def read_manifest(root: str | Path) -> list[dict[str, Any]]:
    """The complete manifest lines of a store, in file order.

    A torn last line (a writer killed mid-append) is ignored; any other bad
    line raises :class:`InputError` naming its line number.
    """
    scan = scan_manifest(root)
    if scan.bad:
        number, what = scan.bad[0]
        raise InputError(f"{scan.path}:{number}: {what}; {repair_hint(Path(root))}")
    if scan.duplicates:
        number, sid = scan.duplicates[0]
        raise InputError(f"{scan.path}:{number}: sample {sid} is listed twice; {repair_hint(Path(root))}")
    return scan.lines


# --- one sample's folder ---------------------------------------------------------------------


def make_line(sample_id: str, meta: dict[str, Any], meta_sha256: str, meta_bytes: int,
              extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The manifest line of a sample: a pure function of its meta.json (plus optional extras such as timings)."""
    files = {name: {"path": f"{SAMPLES}/{sample_id}/{name}", **rec} for name, rec in meta.get("files", {}).items()}
    files[META] = {"path": f"{SAMPLES}/{sample_id}/{META}", "sha256": meta_sha256, "bytes": meta_bytes}
    line = {"id": sample_id, **{k: meta[k] for k in LINE_FIELDS if k in meta}, "files": dict(sorted(files.items()))}
    if extra:
        line.update(extra)
    return _finite(line)


def damaged_samples(root: Path, lines: list[dict[str, Any]], verify: bool = False) -> dict[str, str]:
    """Samples whose files are not what their manifest lines list: missing, another size, or (``verify``)
    another sha256. Returns ``{id: what is wrong}``."""
    out = {}
    for line in lines:
        for name, rec in sorted((line.get("files") or {}).items()):
            if not isinstance(rec, dict) or not isinstance(rec.get("path"), str):
                out[line["id"]] = f"its manifest line lists {name} without a path"
                break
            path = root / rec["path"]
            try:
                size = path.stat().st_size
            except OSError:
                out[line["id"]] = f"{name} is missing"
                break
            if isinstance(rec.get("bytes"), int) and size != rec["bytes"]:
                out[line["id"]] = f"{name} is {size} bytes, its line says {rec['bytes']}"
                break
            if verify and sha256_file(path) != rec.get("sha256"):
                out[line["id"]] = f"{name} does not match its sha256"
                break
    return out


def line_from_folder(folder: Path) -> tuple[dict[str, Any] | None, str]:
    """Re-derive a sample's manifest line from its folder: (line, "") if every file checks out, else (None, why)."""
    meta_path = folder / META
    if not meta_path.is_file():
        return None, f"no {META}"
    try:
        meta = json.loads(meta_path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        return None, f"{META} unreadable ({exc})"
    if not isinstance(meta, dict) or not isinstance(meta.get("files"), dict) or meta.get("id") != folder.name:
        return None, f"{META} does not describe sample {folder.name}"
    for name, rec in meta["files"].items():
        path = folder / name
        if not path.is_file():
            return None, f"missing {name}"
        if sha256_file(path) != rec.get("sha256"):
            return None, f"checksum mismatch in {name}"
    return make_line(folder.name, meta, sha256_file(meta_path), meta_path.stat().st_size, {"rederived": True}), ""


def sample_meta(meta: dict[str, Any], files: dict[str, bytes]) -> tuple[dict[str, Any], bytes]:
    """meta.json's record and bytes, with the checksums of ``files`` recorded in it."""
    meta = _finite(dict(meta, files={n: {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)}
                                     for n, b in sorted(files.items())}))
    return meta, (dumps_strict(meta, indent=2) + "\n").encode()


# --- the store ------------------------------------------------------------------------------


class ClaimState(Enum):
    CLAIMED = "claimed"  # this process holds the sample; render it
    DONE = "done"  # complete already (possibly just completed from its folder)
    BUSY = "busy"  # another live process holds it


@dataclass
class Claim:
    sample_id: str
    fd: int
    path: Path
    released: bool = False


def _owner_text(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        info = json.loads(os.read(fd, 4096) or b"{}")
        return f"pid {info.get('pid')} on {info.get('host')}"
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return "another process"


def claim_holder(path: Path) -> str | None:
    """Who holds a claim file now (None when nobody does: the claim is stale or free)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _owner_text(fd)
        os.close(fd)
        return holder
    os.close(fd)
    return None


class DatasetStore:
    """A dataset folder opened for writing (use :meth:`open`)."""

    def __init__(self, root: Path, info: dict[str, Any], identity: dict[str, Any] | None = None) -> None:
        self.root = Path(root)
        self.info = info
        self.identity = identity  # recorded in every sample's meta.json: dataset.json can be rebuilt from them
        self._done: set[str] = set()
        self._offset = 0
        self._inode: int | None = None  # the manifest file read so far (a repair replaces it: read it anew)
        self.read_only = False  # opened on a read-only file system: it can be read, never written

    # -- opening ------------------------------------------------------------------------------

    @classmethod
    def open(cls, root: str | Path, identity: dict[str, Any], info: dict[str, Any]) -> "DatasetStore":
        """Create ``root`` or reopen it to resume or to join other writers.

        ``identity`` is what makes two runs the same dataset (the resolved
        config less the sample count and worker settings). Reopening a store
        whose identity differs, a non-empty folder that is not a store, or a
        store whose manifest has a corrupt line raises :class:`InputError` and
        touches nothing. ``info["num_samples"]`` grows the plan recorded in
        dataset.json (it never shrinks).
        """
        root = Path(root)
        if root.is_symlink() and not root.exists():  # exists() follows the link: a dangling one or a loop
            try:
                root.resolve(strict=True)
                why = "a link to nothing"
            except RuntimeError:  # Python < 3.13 says a loop so
                why = "a symbolic link that loops"
            except OSError as exc:
                why = ("a symbolic link that loops" if exc.errno == errno.ELOOP
                       else f"a symbolic link to {os.readlink(root)}, which does not exist")
            raise InputError(f"output {root} is {why}: give a folder, or remove the link")
        if root.exists() and not root.is_dir():
            raise InputError(f"output {root} exists and is not a folder")
        outer = next((p for p in root.absolute().parents if (p / DATASET_JSON).is_file()), None)
        if outer is not None:  # its samples/ or bookkeeping would hold a foreign dataset
            raise InputError(f"output {root} is inside the dataset {outer}: choose a folder outside it")
        cls._refuse_foreign(root)  # before anything is created in someone else's folder
        store = cls(root, info, identity)
        if root.is_dir() and (root / DATASET_JSON).is_file() and _read_only_fs(root):
            # A store on a read-only mount can still be checked and reused as it is: nothing is
            # written (no lock, no plan); the caller refuses only if it has something to write.
            cls._check_existing(root, identity)
            store.read_only = True
            store.refresh()
            return store
        try:
            root.mkdir(parents=True, exist_ok=True)
            # Everything from here on runs under the manifest lock, so writers
            # started together see one another's dataset.json, never a half-made store.
            with store.manifest_lock():
                if (root / DATASET_JSON).exists():
                    cls._check_existing(root, identity)
                else:
                    cls._refuse_foreign(root)
                for sub in (SAMPLES, CLAIMS, PARTIAL):
                    if (root / sub).exists() and not (root / sub).is_dir():
                        raise InputError(f"{root / sub} is a file where the store keeps a folder: move it aside")
                    (root / sub).mkdir(exist_ok=True)
                store._write_plan(identity, info)
        except OSError as exc:
            raise InputError(f"cannot write to {root}: {exc.strerror or exc}") from None
        store.refresh()
        return store

    @staticmethod
    def _refuse_foreign(root: Path) -> None:
        """A folder without dataset.json may hold only a store's own skeleton (a store being made)."""
        if not root.is_dir():
            return
        names = [p.name for p in root.iterdir()]
        if DATASET_JSON in names:  # a store (perhaps made by another writer a moment ago)
            return
        foreign = [n for n in names
                   if n not in _SKELETON and not (n.startswith(f".{DATASET_JSON}.") and n.endswith(".tmp"))]
        if foreign:
            raise InputError(f"{root} is not empty and holds no AquaStereo dataset; choose another --out")

    @staticmethod
    def _check_existing(root: Path, identity: dict[str, Any]) -> None:
        existing = read_dataset_json(root)
        if existing.get("format_version") != FORMAT_VERSION:
            raise InputError(f"{root} holds a dataset of format {existing.get('format_version')!r}, not {FORMAT_VERSION}")
        if existing.get("identity") != identity:
            old = existing.get("identity") or {}
            keys = sorted(k for k in set(old) | set(identity) if old.get(k) != identity.get(k))
            raise InputError(
                f"{root} holds a different dataset (differs in: {', '.join(keys) or 'config'}); choose another --out"
            )
        scan = scan_manifest(root)
        if scan.bad or scan.duplicates:
            number, what = scan.bad[0] if scan.bad else (scan.duplicates[0][0], f"sample {scan.duplicates[0][1]} listed twice")
            raise InputError(f"{scan.path}:{number}: {what}; nothing was changed; {repair_hint(root)}")

    def _write_plan(self, identity: dict[str, Any], info: dict[str, Any]) -> None:
        """Create dataset.json, or grow its planned count (called under the manifest lock)."""
        path = self.root / DATASET_JSON
        if path.exists():
            record = read_dataset_json(self.root)
            planned = info.get("num_samples")
            if planned is None or (record.get("num_samples") or 0) >= planned:
                return
            record["num_samples"] = planned
            record.setdefault("grown_by", []).append(info.get("command"))
        else:
            record = {"format_version": FORMAT_VERSION, "identity": identity, **info}
        atomic_write_bytes(path, (dumps_strict(record, indent=2) + "\n").encode())

    # -- the manifest ---------------------------------------------------------------------------

    @contextmanager
    def manifest_lock(self):
        fd = os.open(self.root / MANIFEST_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # releases the lock

    def refresh(self) -> set[str]:
        """Read what other writers appended since the last call; returns the complete ids."""
        path = self.root / MANIFEST
        if not path.exists():
            return self._done
        with open(path, "rb") as f:
            stat = os.fstat(f.fileno())
            size = stat.st_size
            if size < self._offset or stat.st_ino != self._inode:  # replaced by a repair: read it again
                self._done, self._offset, self._inode = set(), 0, stat.st_ino
            f.seek(self._offset)
            chunk = f.read(size - self._offset)
        end = chunk.rfind(b"\n") + 1
        for raw in chunk[:end].splitlines():
            try:
                obj = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError):
                continue  # reported by scan_manifest; open() refuses such a store
            if isinstance(obj, dict) and isinstance(obj.get("id"), str):
                self._done.add(obj["id"])
        self._offset += end
        return self._done

    def completed_ids(self) -> set[str]:
        return set(self.refresh())

    def set_aside(self, damaged: dict[str, str]) -> list[Path]:
        """Take damaged samples out of the store, keeping every byte: their manifest lines leave the
        manifest (the old one is backed up), their folders move to ``.damaged/`` with the line and why.

        ``damaged`` maps sample ids to what is wrong. Done under the manifest lock, so writers appending
        meanwhile wait and are kept. Returns where the folders went.
        """
        moved = []
        with self.manifest_lock():
            path = self.root / MANIFEST
            scan = scan_manifest(self.root)
            gone = {line["id"]: line for line in scan.lines if line["id"] in damaged}
            if gone:
                _backup(path)
                data = path.read_bytes().splitlines(keepends=True)
                kept = [raw for number, raw in enumerate(data, 1)
                        if number not in {n for n, line in zip(scan.numbers, scan.lines) if line["id"] in gone}]
                atomic_write_bytes(path, b"".join(kept))
            for sid, why in damaged.items():
                folder = self.root / SAMPLES / sid
                if folder.is_dir():
                    dest = self._move_aside(folder, why)
                    if sid in gone:
                        (dest / "manifest-line.json").write_text(dumps_strict(gone[sid]) + "\n")
                    moved.append(dest)
        self._done, self._offset = set(), 0
        self.refresh()
        return moved

    def append(self, line: dict[str, Any]) -> None:
        """Append one manifest line under the lock: the sample is complete once this returns."""
        data = (dumps_strict(line) + "\n").encode()
        with self.manifest_lock():
            fd = os.open(self.root / MANIFEST, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                size = os.fstat(fd).st_size
                if size:
                    os.lseek(fd, size - 1, os.SEEK_SET)
                    if os.read(fd, 1) != b"\n":  # a writer died mid-append: cut its torn line off
                        os.ftruncate(fd, scan_manifest(self.root).end)
                os.write(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
        self.refresh()

    # -- claims ---------------------------------------------------------------------------------

    def claim(self, sample_id: str) -> tuple[ClaimState, Claim | None]:
        """Try to take ``sample_id`` for this process.

        DONE when it is complete (a folder whose manifest line was lost is
        completed here, from its files); BUSY when a live process holds it;
        CLAIMED with the claim otherwise. A claim left by a dead process is
        free again (the kernel released its lock) and is taken over.
        """
        if sample_id in self.refresh():
            return ClaimState.DONE, None
        path = self.root / CLAIMS / sample_id
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return ClaimState.BUSY, None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the holder finished and removed the file between our open and lock
            os.close(fd)
            return self.claim(sample_id)
        claim = Claim(sample_id, fd, path)
        if sample_id in self.refresh():
            self.release(claim, remove=True)
            return ClaimState.DONE, None
        folder = self.root / SAMPLES / sample_id
        if folder.exists():
            line, why = line_from_folder(folder)
            if line is not None:  # complete on disk, its manifest line lost in a crash
                self.append(line)
                self.release(claim, remove=True)
                return ClaimState.DONE, None
            self._move_aside(folder, why)
        shutil.rmtree(self.root / PARTIAL / sample_id, ignore_errors=True)  # a dead holder's half-written folder
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}).encode())
        return ClaimState.CLAIMED, claim

    def release(self, claim: Claim, remove: bool = False) -> None:
        """Give a claim up (remove its file once the sample is complete); safe to call twice."""
        if claim.released:
            return
        claim.released = True
        if remove:
            try:
                claim.path.unlink()
            except FileNotFoundError:
                pass
        os.close(claim.fd)

    def _move_aside(self, folder: Path, why: str, by: str = "generate") -> Path:
        dest_root = self.root / DAMAGED
        dest_root.mkdir(exist_ok=True)
        base = f"{folder.name}.{time.strftime('%Y%m%dT%H%M%S')}.{os.getpid()}"
        dest, n = dest_root / base, 1
        while dest.exists():
            n += 1
            dest = dest_root / f"{base}-{n}"
        os.replace(folder, dest)
        (dest / "WHY.txt").write_text(f"moved aside by {by}: {why}\n")
        return dest

    # -- committing a sample --------------------------------------------------------------------

    def commit(self, claim: Claim, files: dict[str, bytes], meta: dict[str, Any],
               extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write one claimed sample durably and append its manifest line; returns the line."""
        sid = claim.sample_id
        partial = self.root / PARTIAL / sid
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
        for name, data in sorted(files.items()):
            write_durable(partial / name, data)
        if self.identity is not None:
            meta = dict(meta, dataset={"format_version": FORMAT_VERSION, "identity": self.identity})
        record, meta_bytes = sample_meta(dict(meta, id=sid), files)
        write_durable(partial / META, meta_bytes)
        fsync_dir(partial)
        final = self.root / SAMPLES / sid
        if final.exists():
            self._move_aside(final, "replaced by a new render")
        os.replace(partial, final)
        fsync_dir(final.parent)
        fsync_dir(partial.parent)
        line = make_line(sid, record, hashlib.sha256(meta_bytes).hexdigest(), len(meta_bytes), extra)
        self.append(line)
        self.release(claim, remove=True)
        return line

    def write_file(self, name: str, writer: Callable[[Path], None]) -> None:
        """Write a top-level file (e.g. the contact sheet) atomically, by a temporary name unique to this process."""
        tmp = self.root / f".{name}.{socket.gethostname()}.{os.getpid()}.tmp"
        try:
            writer(tmp)
            os.replace(tmp, self.root / name)
        finally:
            if tmp.exists():
                tmp.unlink()


def read_dataset_json(root: Path) -> dict[str, Any]:
    path = root / DATASET_JSON
    try:
        record = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise InputError(f"{path} is unreadable ({getattr(exc, 'msg', None) or exc}); not touching {root}") from None
    if not isinstance(record, dict):
        raise InputError(f"{path} is not a JSON object; not touching {root}")
    return record




# --- repair ---------------------------------------------------------------------------------


def rebuild_dataset_json(root: Path) -> str:
    """Write a lost ``dataset.json`` from the samples' own records (each meta.json holds the dataset's
    format and identity); refused when no sample holds one or when they disagree. Returns what was done."""
    records = {}
    samples = root / SAMPLES
    for meta_path in sorted(samples.glob(f"*/{META}")) if samples.is_dir() else []:
        try:
            meta = json.loads(meta_path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            continue
        if isinstance(meta, dict) and isinstance(meta.get("dataset"), dict):
            records[meta_path.parent.name] = meta["dataset"]
    if not records:
        raise InputError(f"{root} has no {DATASET_JSON}, and no sample records the dataset it belongs to "
                         "(samples written before they did): it cannot be rebuilt")
    kinds = {dumps_strict(r) for r in records.values()}  # dumps_strict sorts keys
    if len(kinds) > 1:
        raise InputError(f"{root} has no {DATASET_JSON}, and its samples record {len(kinds)} different datasets: "
                         "not guessing which")
    record = dict(next(iter(records.values())), num_samples=len(records),
                  rebuilt=f"by check --repair from {len(records)} samples' meta.json "
                          "(the command and package versions of the original run are not recorded there)")
    with DatasetStore(root, {}).manifest_lock():
        if (root / DATASET_JSON).exists():
            return f"repair: {DATASET_JSON} is there already"
        atomic_write_bytes(root / DATASET_JSON, (dumps_strict(record, indent=2) + "\n").encode())
    return f"repair: rebuilt {DATASET_JSON} from the records of {len(records)} samples"


@dataclass
class RepairPlan:
    """What a manifest rebuild would keep, add and drop, each with the reason."""

    keep: list[dict[str, Any]] = field(default_factory=list)
    add: list[dict[str, Any]] = field(default_factory=list)  # re-derived from intact folders
    drop: list[str] = field(default_factory=list)  # manifest lines that cannot stand, with why
    unowned: list[str] = field(default_factory=list)  # folders in samples/ that are not complete samples
    aside: list[tuple[Path, str]] = field(default_factory=list)  # folders to move to .damaged/, with why

    @property
    def changes(self) -> bool:
        return bool(self.add or self.drop or self.aside)


def _line_checks_out(root: Path, line: dict[str, Any]) -> bool:
    """A line is intact when it lists its meta.json and every file with a path and a sha256, and each matches."""
    files = line["files"]
    if META not in files or not all(isinstance(rec, dict) and isinstance(rec.get("path"), str)
                                    and isinstance(rec.get("sha256"), str) for rec in files.values()):
        return False
    return all((root / rec["path"]).is_file() and sha256_file(root / rec["path"]) == rec["sha256"]
               for rec in files.values())


def _meta_contradicts(root: Path, line: dict[str, Any], folder: Path) -> bool:
    """The sample's meta.json is not the one its manifest line recorded (edited or damaged since)."""
    rec = line["files"].get(META)
    if not isinstance(rec, dict) or not isinstance(rec.get("sha256"), str):
        return False  # the line records no checksum of it: nothing to hold it against
    path = folder / META
    return path.is_file() and sha256_file(path) != rec["sha256"]


def plan_repair(root: Path, scan: ManifestScan | None = None) -> RepairPlan:
    scan = scan or scan_manifest(root)
    plan = RepairPlan()
    for number, what in scan.bad:
        plan.drop.append(f"line {number}: {what}")
    for number, sid in scan.duplicates:
        plan.drop.append(f"line {number}: sample {sid} listed again")
    listed = set()
    for line in scan.lines:
        folder = root / SAMPLES / line["id"]
        if _line_checks_out(root, line):
            plan.keep.append(line)
            listed.add(line["id"])
            continue
        if folder.is_dir() and _meta_contradicts(root, line, folder):  # never take an edited record as the truth
            why = f"{META} does not match the sha256 its manifest line recorded (edited or damaged)"
            plan.aside.append((folder, why))
            listed.add(line["id"])
            plan.drop.append(f"sample {line['id']}: {why}; moved to {DAMAGED}/ (generate renders it again)")
            continue
        derived, why = line_from_folder(folder)
        if derived is not None:
            plan.add.append(derived)
            listed.add(line["id"])
            plan.drop.append(f"sample {line['id']}: its line does not match its files; re-derived from the folder")
        else:
            plan.drop.append(f"sample {line['id']}: {why} (generate renders it again)")
    added, unowned = unlisted_folders(root, listed)
    plan.add += added
    plan.unowned += unowned
    return plan


def unlisted_folders(root: Path, listed: set[str]) -> tuple[list[dict[str, Any]], list[str]]:
    """Folders in ``samples/`` without a manifest line: (lines re-derived from the complete ones, the others)."""
    added, unowned = [], []
    samples = root / SAMPLES
    if samples.is_dir():
        for folder in sorted(samples.iterdir()):
            if folder.name in listed:
                continue
            derived, why = line_from_folder(folder) if folder.is_dir() else (None, "not a folder")
            if derived is not None:
                added.append(derived)
            else:
                unowned.append(f"{SAMPLES}/{folder.name} ({why}; left alone)")
    return added, unowned


def live_writers(root: Path) -> list[str]:
    """The claims held now by live processes (``"id (holder)"``): samples being rendered."""
    claims = root / CLAIMS
    held = []
    for path in sorted(claims.iterdir()) if claims.is_dir() else []:
        holder = claim_holder(path)
        if holder is not None:
            held.append(f"{path.name} ({holder})")
    return held


def repair_manifest(root: Path) -> tuple[RepairPlan, Path | None]:
    """Rebuild the manifest from intact lines and intact folders; the old file is kept as a backup.

    Refused while writers render into the store (their claims are held): a repair and writers exclude
    each other (writers that start during it wait for the manifest lock, and read the new file anew).
    """
    store = DatasetStore(root, {})
    held = live_writers(root)
    if held:
        raise InputError(f"{root}: {len(held)} sample(s) are being rendered now ({held[0]}{', ...' if len(held) > 1 else ''}); "
                         "repair when the writers have finished")
    with store.manifest_lock():
        plan = plan_repair(root)
        path = root / MANIFEST
        if not plan.changes and not scan_manifest(root).torn:
            return plan, None
        backup = _backup(path) if path.exists() else None
        for folder, why in plan.aside:
            store._move_aside(folder, why, by="check --repair")
        lines = sorted(plan.keep + plan.add, key=lambda x: x["id"])
        atomic_write_bytes(path, "".join(dumps_strict(x) + "\n" for x in lines).encode())
    return plan, backup


def _backup(path: Path) -> Path:
    """A copy of ``path`` beside it under a name no earlier backup has (``.bak-TIME``, then ``-2``, ``-3`` ...):
    two repairs in one second keep both originals."""
    stamp = time.strftime('%Y%m%dT%H%M%S')
    data = path.read_bytes()
    for n in range(1, 10000):
        backup = path.with_name(f"{path.name}.bak-{stamp}" + (f"-{n}" if n > 1 else ""))
        try:
            with open(backup, "xb") as f:  # exclusive: never over another backup
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        except FileExistsError:
            continue
        fsync_dir(path.parent)
        return backup
    raise InputError(f"cannot name a backup of {path}: 9999 backups of this second exist")


def _read_only_fs(root: Path) -> bool:
    """Whether ``root`` lies on a file system mounted read-only (not merely a folder without write bits:
    those stay an error when something is to be written)."""
    try:
        return bool(os.statvfs(root).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False
