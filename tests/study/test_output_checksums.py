"""A finished job's outputs are trusted only while their checksums match (``changed_output``).

Each folder is built by hand here, and the digests are worked out with ``hashlib`` directly,
so a weakened check (a skipped file, a truncated digest, a file not read to its end) fails.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from study.pipeline.jobs import DONE_FILE
from study.pipeline.running import OUTPUTS_KEY, changed_output
from study.world.io import LOCK_FILE, file_sha256, folder_checksums


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def test_a_files_digest_is_its_whole_contents_even_past_the_first_block(tmp_path):
    big = bytes(range(256)) * (5 * 4096 + 17)  # 5 MiB and a bit: several 1 MiB blocks
    path = tmp_path / "big.bin"
    path.write_bytes(big)
    assert file_sha256(path) == _sha(big)
    empty = tmp_path / "empty"
    empty.write_bytes(b"")
    assert file_sha256(empty) == _sha(b"")
    # A change in the last block changes the digest.
    path.write_bytes(big[:-1] + b"\x00")
    assert file_sha256(path) != _sha(big)


def test_folder_checksums_cover_every_file_by_relative_path_except_the_excluded(tmp_path):
    (tmp_path / "sub" / "deeper").mkdir(parents=True)
    (tmp_path / "a.json").write_bytes(b"{}")
    (tmp_path / "sub" / "b.npz").write_bytes(b"bbb")
    (tmp_path / "sub" / "deeper" / "c.txt").write_bytes(b"c")
    (tmp_path / ".hidden").write_bytes(b"kept: hidden but not a temporary file")
    (tmp_path / DONE_FILE).write_bytes(b"{}")
    (tmp_path / LOCK_FILE).write_bytes(b"")
    (tmp_path / ".metrics.json.x1y2.tmp").write_bytes(b"half-written")
    (tmp_path / "sub" / ".b.npz.abc.tmp").write_bytes(b"half-written")
    (tmp_path / "plain.tmp").write_bytes(b"kept: not hidden")
    (tmp_path / ".tmp-dir").mkdir()  # a folder is not a file
    assert folder_checksums(tmp_path, exclude=(DONE_FILE, LOCK_FILE)) == {
        ".hidden": _sha(b"kept: hidden but not a temporary file"),
        "a.json": _sha(b"{}"),
        "plain.tmp": _sha(b"kept: not hidden"),
        "sub/b.npz": _sha(b"bbb"),
        "sub/deeper/c.txt": _sha(b"c"),
    }
    # Excluded by name wherever the file lies; nothing excluded unless named.
    assert "done.json" in folder_checksums(tmp_path)
    assert list(folder_checksums(tmp_path)) == sorted(folder_checksums(tmp_path))


def _finished(folder: Path, files: dict[str, bytes], recorded: dict | None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    done = {"job": "x"} if recorded is None else {"job": "x", OUTPUTS_KEY: recorded}
    (folder / DONE_FILE).write_text(json.dumps(done), encoding="utf-8")


def test_matching_outputs_are_trusted_and_each_kind_of_change_is_named(tmp_path):
    files = {"metrics.json": b"[1, 2]", "sub/model.pt": b"weights"}
    recorded = {name: _sha(data) for name, data in files.items()}
    _finished(tmp_path / "ok", files, recorded)
    assert changed_output(tmp_path / "ok") is None

    _finished(tmp_path / "edited", files, recorded)
    (tmp_path / "edited" / "sub" / "model.pt").write_bytes(b"weightz")
    assert changed_output(tmp_path / "edited") == "sub/model.pt has changed"

    _finished(tmp_path / "missing", files, recorded)
    (tmp_path / "missing" / "metrics.json").unlink()
    assert changed_output(tmp_path / "missing") == "metrics.json is missing"

    _finished(tmp_path / "folder", files, recorded)  # a folder where the file was
    (tmp_path / "folder" / "metrics.json").unlink()
    (tmp_path / "folder" / "metrics.json").mkdir()
    assert changed_output(tmp_path / "folder") == "metrics.json is missing"

    # The first mismatch in the recorded order is the one named.
    _finished(tmp_path / "both", files, recorded)
    (tmp_path / "both" / "metrics.json").write_bytes(b"[]")
    (tmp_path / "both" / "sub" / "model.pt").unlink()
    assert changed_output(tmp_path / "both") == "metrics.json has changed"


def test_an_unreadable_or_malformed_done_file_is_not_trusted(tmp_path):
    for name, text in {"truncated": '{"outputs": {"a": ', "list": "[1, 2]",
                       "string": '{"outputs": "abc"}', "number": '{"outputs": 3}'}.items():
        folder = tmp_path / name
        folder.mkdir()
        (folder / DONE_FILE).write_text(text, encoding="utf-8")
        expected = (f"{DONE_FILE} is unreadable" if name == "truncated"
                    else f"{DONE_FILE} records no checksums")
        if name == "list":  # not a mapping: adopted as one with the checksums
            assert changed_output(folder) is None
            assert json.loads((folder / DONE_FILE).read_text())[OUTPUTS_KEY] == {}
            continue
        assert changed_output(folder) == expected, name
    (tmp_path / "binary").mkdir()
    (tmp_path / "binary" / DONE_FILE).write_bytes(b"\xff\xfe{")
    assert changed_output(tmp_path / "binary") == f"{DONE_FILE} is unreadable"
    assert changed_output(tmp_path / "nothing-here") == f"{DONE_FILE} is unreadable"


def test_a_done_file_from_before_checksums_adopts_them_and_then_checks_them(tmp_path):
    files = {"metrics.json": b"[3]", "rows.csv": b"a,b\n"}
    _finished(tmp_path, files, None)
    (tmp_path / LOCK_FILE).write_bytes(b"")
    assert changed_output(tmp_path) is None
    text = (tmp_path / DONE_FILE).read_text(encoding="utf-8")
    done = json.loads(text)
    assert text == json.dumps(done, indent=1)  # laid out as the study writes every done.json
    # Kept what it had, and recorded every output but itself and the lock.
    assert done == {"job": "x", OUTPUTS_KEY: {"metrics.json": _sha(b"[3]"),
                                              "rows.csv": _sha(b"a,b\n")}}
    (tmp_path / "rows.csv").write_bytes(b"a,c\n")
    assert changed_output(tmp_path) == "rows.csv has changed"
