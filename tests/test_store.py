"""The dataset store: claims, durable commits, torn and corrupt manifests, repair, nothing intact deleted."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aquastereo.errors import InputError
from aquastereo.check import check_dataset, repair_dataset
from aquastereo.io.store import (
    ClaimState,
    DatasetStore,
    dumps_strict,
    line_from_folder,
    read_manifest,
    scan_manifest,
    sha256_file,
)


def _commit(store: DatasetStore, sid: str, payload: bytes, **meta) -> dict:
    state, claim = store.claim(sid)
    assert state is ClaimState.CLAIMED
    return store.commit(claim, {"a.bin": payload}, {"seed": {"base_index": int(sid)}, "note": "é ünïcode", **meta},
                        {"timings": {"total_s": 1.0}})


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_commit_round_trip_checksums_and_rederived_line(tmp_path):
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {"command": ["x"], "num_samples": 3})
    lines = [_commit(store, f"{i:06d}", bytes([i]) * 10) for i in range(3)]
    assert read_manifest(store.root) == lines
    for line in lines:
        entry = line["files"]["a.bin"]
        assert sha256_file(store.root / entry["path"]) == entry["sha256"] and entry["bytes"] == 10
        derived, why = line_from_folder(store.root / "samples" / line["id"])
        assert why == "" and {k: v for k, v in derived.items() if k != "rederived"} == \
            {k: v for k, v in line.items() if k != "timings"}
    info = json.loads((store.root / "dataset.json").read_text())
    assert info["format_version"] == 1 and info["identity"] == {"k": 1} and info["command"] == ["x"]
    assert not any((store.root / ".claims").iterdir()) and not any((store.root / ".partial").iterdir())
    assert store.claim("000001")[0] is ClaimState.DONE


def test_strict_json_never_writes_nan(tmp_path):
    text = dumps_strict({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -math.inf}})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": {"d": None}}
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    _commit(store, "000000", b"x", stats={"disparity_min": float("nan")})
    raw = (store.root / "manifest.jsonl").read_text() + (store.root / "samples/000000/meta.json").read_text()
    assert "NaN" not in raw


def test_torn_last_line_is_ignored_then_cut_and_nothing_is_deleted(tmp_path):
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    _commit(store, "000000", b"a")
    with open(store.root / "manifest.jsonl", "a") as f:
        f.write('{"id": "000009", "fi')  # a writer killed mid-append
    assert [x["id"] for x in read_manifest(store.root)] == ["000000"]
    assert scan_manifest(store.root).torn
    again = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    _commit(again, "000001", b"b")
    assert [x["id"] for x in read_manifest(store.root)] == ["000000", "000001"]
    assert (store.root / "manifest.jsonl").read_text().endswith("\n") and not scan_manifest(store.root).torn


def test_folder_without_its_line_is_completed_from_its_files_not_deleted(tmp_path):
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    line = _commit(store, "000000", b"a")
    (store.root / "manifest.jsonl").write_text("")  # the crash came between rename and append
    (store.root / "samples" / "000000" / "mine.txt").write_text("a note of the user's")
    again = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    assert again.claim("000000")[0] is ClaimState.DONE
    (rederived,) = read_manifest(store.root)
    assert rederived["rederived"] and rederived["files"] == line["files"]
    assert (store.root / "samples" / "000000" / "mine.txt").read_text() == "a note of the user's"


def test_damaged_folder_is_moved_aside_and_rendered_again(tmp_path):
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    _commit(store, "000000", b"good")
    (store.root / "manifest.jsonl").write_text("")
    (store.root / "samples" / "000000" / "a.bin").write_bytes(b"bad!")  # e.g. not on disk after a power cut
    state, claim = DatasetStore.open(tmp_path / "ds", {"k": 1}, {}).claim("000000")
    assert state is ClaimState.CLAIMED
    (aside,) = (store.root / ".damaged").iterdir()
    assert (aside / "a.bin").read_bytes() == b"bad!" and "checksum mismatch" in (aside / "WHY.txt").read_text()


def test_corrupt_line_is_refused_reported_and_repaired(tmp_path):
    root = tmp_path / "ds"
    store = DatasetStore.open(root, {"k": 1}, {"num_samples": 3})
    for i in range(3):
        _commit(store, f"{i:06d}", bytes([i]) * 4)
    text = (root / "manifest.jsonl").read_text().splitlines(keepends=True)
    text[1] = text[1][:40] + "\x00garbage\n"  # a line torn in the middle of the file (a bad disk, an editor)
    (root / "manifest.jsonl").write_text("".join(text))
    before = _tree(root)
    with pytest.raises(InputError, match=r"manifest.jsonl:2: not JSON.*--repair"):
        DatasetStore.open(root, {"k": 1}, {})
    with pytest.raises(InputError, match=r"manifest.jsonl:2"):
        read_manifest(root)
    assert _tree(root) == before  # refused, touched nothing
    report = check_dataset(root, recompute_lr=False)
    assert any("manifest line 2" in p for p in report.problems)
    assert any("000001" in p and "not in the manifest" in p and "adds its line" in p for p in report.problems)
    done = repair_dataset(root)
    assert "re-derived 1" in done[0]
    assert sorted(x["id"] for x in read_manifest(root)) == ["000000", "000001", "000002"]
    assert list(root.glob("manifest.jsonl.bak-*"))[0].read_text() == "".join(text)  # the old one is kept
    assert _tree(root / "samples") == {k[len("samples/"):]: v for k, v in before.items() if k.startswith("samples/")}


def test_two_repairs_in_one_second_keep_both_originals(tmp_path, monkeypatch):
    """Backups never overwrite each other: the first damaged manifest survives a second repair (issue 27, D1)."""
    import time as time_module

    root = tmp_path / "ds"
    store = DatasetStore.open(root, {"k": 1}, {})
    for i in range(2):
        _commit(store, f"{i:06d}", bytes([i]))
    monkeypatch.setattr(time_module, "strftime", lambda fmt, *a: "20261222T120000")  # the same second
    originals = []
    for damage in ("first garbage\n", "second garbage\n"):
        text = (root / "manifest.jsonl").read_text() + damage
        (root / "manifest.jsonl").write_text(text)
        originals.append(text)
        repair_dataset(root)
    backups = sorted(root.glob("manifest.jsonl.bak-*"))
    assert [b.name for b in backups] == ["manifest.jsonl.bak-20261222T120000", "manifest.jsonl.bak-20261222T120000-2"]
    assert [b.read_text() for b in backups] == originals
    assert len(read_manifest(root)) == 2


@pytest.mark.parametrize("files", [{}, {"a.bin": "not-a-record"}, "drop-checksums"])
def test_a_line_without_checksums_is_not_intact(tmp_path, files):
    """A repair rebuilds a line that lists no checksums from the folder; it then stands (D2)."""
    root = tmp_path / "ds"
    store = DatasetStore.open(root, {"k": 1}, {})
    good = _commit(store, "000000", b"a")
    line = dict(good)
    line["files"] = ({k: {"path": v["path"]} for k, v in good["files"].items()} if files == "drop-checksums"
                     else files)
    (root / "manifest.jsonl").write_text(json.dumps(line) + "\n")
    assert any("000000" in x for x in repair_dataset(root))
    assert read_manifest(root)[0]["files"] == good["files"]
    assert repair_dataset(root) == ["repair: the manifest needs no repair"]  # the rebuilt line is intact


def test_an_edited_meta_json_is_moved_aside_not_taken_as_the_record(tmp_path):
    """meta.json that no longer matches its manifest line's sha256 is damage: moved aside, never re-derived (D3)."""
    root = tmp_path / "ds"
    store = DatasetStore.open(root, {"k": 1}, {})
    _commit(store, "000000", b"a")
    _commit(store, "000001", b"b")
    meta_path = root / "samples" / "000001" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["note"] = "water 9C"  # tampered with
    meta_path.write_text(json.dumps(meta))
    tampered = meta_path.read_bytes()
    assert not check_dataset(root, recompute_lr=False).ok
    said = repair_dataset(root)
    assert any("000001" in x and "meta.json does not match" in x for x in said)
    assert [x["id"] for x in read_manifest(root)] == ["000000"]
    kept = list((root / ".damaged").glob("000001.*"))
    assert len(kept) == 1 and (kept[0] / "meta.json").read_bytes() == tampered  # the evidence is kept
    assert "check --repair" in (kept[0] / "WHY.txt").read_text()
    assert not (root / "samples" / "000001").exists()
    state, claim = DatasetStore.open(root, {"k": 1}, {}).claim("000001")  # generate renders it again
    assert state is ClaimState.CLAIMED


def test_a_store_inside_another_is_refused(tmp_path):
    """issue 27, D6: one line, nothing created inside the outer dataset."""
    root = tmp_path / "ds"
    store = DatasetStore.open(root, {"k": 1}, {})
    _commit(store, "000000", b"a")
    before = _tree(root)
    for inner in (root / "samples" / "inner", root / "samples" / "000000" / "x", root / "elsewhere"):
        with pytest.raises(InputError, match=f"inside the dataset {root}"):
            DatasetStore.open(inner, {"k": 1}, {})
    assert _tree(root) == before


def test_repair_waits_for_no_writer_and_writers_read_a_repaired_manifest_anew(tmp_path):
    """issue 27, D7: a repair is refused while a claim is held; a writer sees the repaired file whole."""
    root = tmp_path / "ds"
    writer = DatasetStore.open(root, {"k": 1}, {})
    _commit(writer, "000000", b"a")
    _commit(writer, "000001", b"b")
    state, claim = writer.claim("000002")  # rendering
    assert state is ClaimState.CLAIMED
    (root / "manifest.jsonl").write_text((root / "manifest.jsonl").read_text() + "garbage\n")
    with pytest.raises(InputError, match="being rendered now"):
        repair_dataset(root)
    writer.release(claim, remove=True)
    assert writer.completed_ids() == {"000000", "000001"}
    # a repair that makes the file longer than the writer had read (a lost line re-derived)
    lines = (root / "manifest.jsonl").read_text().splitlines(keepends=True)
    (root / "manifest.jsonl").write_text(lines[1])  # 000000's line lost, plus the garbage gone
    writer.refresh()
    repair_dataset(root)
    assert writer.completed_ids() == {"000000", "000001"}
    _commit(writer, "000002", b"c")
    assert sorted(x["id"] for x in read_manifest(root)) == ["000000", "000001", "000002"]


def test_links_and_a_claims_file_are_named(tmp_path):
    """issue 27: a dangling link, a link loop, a .claims that is a file: one line each, not 'File exists'."""
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    with pytest.raises(InputError, match="which does not exist"):
        DatasetStore.open(tmp_path / "dangling", {"k": 1}, {})
    with pytest.raises(InputError, match="loops"):
        DatasetStore.open(tmp_path / "loop", {"k": 1}, {})
    root = tmp_path / "ds"
    DatasetStore.open(root, {"k": 1}, {})
    (root / ".claims").rmdir()
    (root / ".claims").write_text("mine")
    with pytest.raises(InputError, match=r"\.claims is a file where the store keeps a folder"):
        DatasetStore.open(root, {"k": 1}, {})
    assert (root / ".claims").read_text() == "mine"


def test_duplicate_lines_are_refused_and_repaired_to_one(tmp_path):
    root = tmp_path / "ds"
    store = DatasetStore.open(root, {"k": 1}, {})
    _commit(store, "000000", b"a")
    line = (root / "manifest.jsonl").read_text()
    (root / "manifest.jsonl").write_text(line + line)
    with pytest.raises(InputError, match="listed twice"):
        DatasetStore.open(root, {"k": 1}, {})
    assert any("listed twice" in p for p in check_dataset(root, recompute_lr=False).problems)
    repair_dataset(root)
    assert len(read_manifest(root)) == 1


def test_foreign_folders_are_never_removed(tmp_path):
    root = tmp_path / "ds"
    store = DatasetStore.open(root, {"k": 1}, {})
    (root / "samples" / "my-notes").mkdir()
    (root / "samples" / "my-notes" / "x.txt").write_text("precious")
    _commit(store, "000000", b"a")
    DatasetStore.open(root, {"k": 1}, {})
    repair_dataset(root)
    assert (root / "samples" / "my-notes" / "x.txt").read_text() == "precious"
    assert any("my-notes" in p and "leaves it alone" in p for p in check_dataset(root, recompute_lr=False).problems)


def test_claims_are_exclusive_and_a_dead_holders_claim_is_taken_over(tmp_path):
    root = tmp_path / "ds"
    a = DatasetStore.open(root, {"k": 1}, {})
    b = DatasetStore.open(root, {"k": 1}, {})
    state, claim = a.claim("000000")
    assert state is ClaimState.CLAIMED
    assert b.claim("000000")[0] is ClaimState.BUSY
    a.release(claim)  # what the kernel does when the holder dies
    assert b.claim("000000")[0] is ClaimState.CLAIMED

    # a real process that claims a sample, starts writing it, and is killed
    code = (
        "import sys, time; from pathlib import Path; from aquastereo.io.store import DatasetStore;"
        "s = DatasetStore.open(sys.argv[1], {'k': 1}, {}); st, c = s.claim('000001');"
        "(Path(sys.argv[1]) / '.partial' / '000001').mkdir(); print(st.value, flush=True); time.sleep(60)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(root)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "claimed"
    assert a.claim("000001")[0] is ClaimState.BUSY
    assert any("000001" in x and str(proc.pid) in x for x in check_dataset(root, recompute_lr=False).in_progress)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    state, claim = a.claim("000001")
    assert state is ClaimState.CLAIMED and not (root / ".partial" / "000001").exists()


def test_plan_grows_and_never_shrinks(tmp_path):
    root = tmp_path / "ds"
    DatasetStore.open(root, {"k": 1}, {"num_samples": 1, "command": ["a"]})
    DatasetStore.open(root, {"k": 1}, {"num_samples": 3, "command": ["b"]})
    DatasetStore.open(root, {"k": 1}, {"num_samples": 2, "command": ["c"]})
    info = json.loads((root / "dataset.json").read_text())
    assert info["num_samples"] == 3 and info["grown_by"] == [["b"]]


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


def test_a_store_being_made_by_another_writer_is_joined_not_refused(tmp_path):
    # The window CI once hit: writer A has made the skeleton (and holds the
    # manifest lock) but not yet dataset.json when writer B looks.
    root = tmp_path / "ds"
    for sub in ("samples", ".claims", ".manifest.lock"):
        (root / sub).mkdir(parents=True) if sub != ".manifest.lock" else (root / sub).touch()
    store = DatasetStore.open(root, {"k": 1}, {"num_samples": 2})
    assert json.loads((root / "dataset.json").read_text())["identity"] == {"k": 1}
    assert store.root == root
    # ... while a skeleton with anything of the user's in it is still refused, untouched.
    other = tmp_path / "other"
    (other / "samples").mkdir(parents=True)
    (other / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        DatasetStore.open(other, {"k": 1}, {})
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt", "samples"]


def _open_in_process(root):
    try:
        DatasetStore.open(Path(root), {"k": 1}, {"num_samples": 3})
        return "ok"
    except InputError as exc:
        return str(exc)


def test_writers_started_together_all_join_one_store(tmp_path):
    import multiprocessing

    roots = [str(tmp_path / f"ds{i // 4}") for i in range(4 * 60)]
    with multiprocessing.get_context("fork").Pool(4) as pool:
        results = pool.map(_open_in_process, roots, chunksize=1)
    assert results == ["ok"] * len(roots)


def test_invalid_dataset_json_is_one_clear_error(tmp_path):
    root = tmp_path / "ds"
    DatasetStore.open(root, {"k": 1}, {})
    (root / "dataset.json").write_text("{not json")
    for call in (lambda: DatasetStore.open(root, {"k": 1}, {}), lambda: check_dataset(root)):
        with pytest.raises(InputError, match="dataset.json is unreadable"):
            call()
    r = subprocess.run([sys.executable, "-m", "aquastereo.cli", "check", str(root)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_top_level_files_use_a_temporary_name_of_their_own(tmp_path):
    store = DatasetStore.open(tmp_path / "ds", {"k": 1}, {})
    (store.root / ".contact_sheet.png.tmp").mkdir()  # what another (older) writer left behind
    store.write_file("contact_sheet.png", lambda p: p.write_bytes(b"png"))
    assert (store.root / "contact_sheet.png").read_bytes() == b"png"
    assert not [p for p in store.root.iterdir() if p.name.endswith(".tmp") and p.is_file()]
