"""The dataset store: manifest round trip, torn lines, tidying after a crash, identity guard."""

import json

import pytest

from aquastereo.errors import InputError
from aquastereo.io.store import DatasetStore, read_manifest, sha256_file


def _sample(store: DatasetStore, sid: str, payload: bytes) -> dict:
    folder = DatasetStore.partial_dir(store.root, sid)
    (folder / "a.bin").write_bytes(payload)
    return DatasetStore.finalise(store.root, sid, {"seed": [0, int(sid)], "note": "é ünïcode"})


def test_manifest_round_trip_and_checksums(tmp_path):
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {"command": ["x"]})
    lines = [_sample(store, f"{i:06d}", bytes([i]) * 10) for i in range(3)]
    for line in lines:
        store.append(line)
    assert read_manifest(store.root) == lines
    for line in lines:
        entry = line["files"]["a.bin"]
        assert sha256_file(store.root / entry["path"]) == entry["sha256"] and entry["bytes"] == 10
    info = json.loads((store.root / "dataset.json").read_text())
    assert info["format_version"] == 1 and info["identity"] == {"k": 1} and info["command"] == ["x"]


def test_torn_last_line_and_unlisted_folders_are_tidied_on_reopen(tmp_path):
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    store.append(_sample(store, "000000", b"a"))
    _sample(store, "000001", b"b")  # renamed into place, but killed before its manifest line
    DatasetStore.partial_dir(store.root, "000002")  # killed while writing
    with open(store.root / "manifest.jsonl", "a") as f:
        f.write('{"id": "000009", "fi')  # killed mid-append
    assert [line["id"] for line in read_manifest(store.root)] == ["000000"]
    again = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    assert again.completed_ids() == {"000000"}
    assert sorted(p.name for p in (store.root / "samples").iterdir()) == ["000000"]
    assert not (store.root / ".partial").exists()
    assert (store.root / "manifest.jsonl").read_text().endswith("\n")


def test_identity_guard_and_foreign_folders(tmp_path):
    DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    with pytest.raises(InputError, match="different dataset.*k"):
        DatasetStore.open(tmp_path / "ds", {"k": 2}, {})
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="not empty"):
        DatasetStore.open(tmp_path / "other", {"k": 1}, {})
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="cannot write"):
        DatasetStore.open(tmp_path / "afile" / "ds", {"k": 1}, {})
    assert (tmp_path / "afile").read_text() == "x"
