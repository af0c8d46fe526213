"""vipr.core.files: a file's digest is taken once per process and never outlives a change of the file;
an atomic write publishes a file with the mode a plain write would give it."""

import hashlib
import os
import stat
import time
from pathlib import Path

import pytest

from vipr.core import files


def test_a_digest_is_remembered_until_the_file_changes_even_under_the_same_size_and_mtime(tmp_path, monkeypatch):
    path = tmp_path / "weights.bin"
    path.write_bytes(b"a" * 4096)
    assert files.file_sha256(path) == hashlib.sha256(b"a" * 4096).hexdigest()

    def unread(*args, **kwargs):
        raise AssertionError("an unchanged file was read again")

    monkeypatch.setattr(files, "open", unread, raising=False)
    assert files.file_sha256(path) == hashlib.sha256(b"a" * 4096).hexdigest()
    monkeypatch.undo()

    # The same bytes' count written in place, and the mtime set back: the ctime still moves (once the
    # kernel's timestamp tick, a few milliseconds, has passed since the last change).
    time.sleep(0.05)
    status = os.stat(path)
    with open(path, "r+b") as handle:
        handle.write(b"b")
    os.utime(path, ns=(status.st_atime_ns, status.st_mtime_ns))
    assert files.file_sha256(path) == hashlib.sha256(b"b" + b"a" * 4095).hexdigest()
    # A file published over it by os.replace, as the atomic writes do.
    files.atomic_write_bytes(path, b"c" * 4096)
    assert files.file_sha256(path) == hashlib.sha256(b"c" * 4096).hexdigest()


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_an_atomic_write_gets_the_mode_a_new_file_gets(tmp_path, umask):
    """mkstemp's temp files are 0o600 whatever the umask; the published report, export or cache is
    as readable as a file ``open()`` creates (0o644 under the usual umask 022)."""
    previous = os.umask(umask)
    try:
        written = files.atomic_write_json(tmp_path / "report.json", {"a": 1})
        plain = tmp_path / "plain"
        plain.write_bytes(b"")
    finally:
        os.umask(previous)
    assert stat.S_IMODE(written.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o666 & ~umask


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_a_temp_folder_gets_the_mode_a_new_folder_gets(tmp_path, umask):
    """mkdtemp's folders are 0o700 whatever the umask; a published dataset or cache entry is as
    readable as a folder ``mkdir()`` creates (0o755 under the usual umask 022)."""
    previous = os.umask(umask)
    try:
        folder = files.temp_folder_beside(tmp_path, prefix=".data.", suffix=".partial")
        plain = tmp_path / "plain"
        plain.mkdir()
    finally:
        os.umask(previous)
    assert folder.parent == tmp_path and folder.name.startswith(".data.") and folder.name.endswith(".partial")
    assert stat.S_IMODE(folder.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o777 & ~umask


def test_a_file_written_by_name_is_published_whole_or_not_at_all(tmp_path):
    """atomic_write_by: torch.export.save and torch.onnx.export write a file by its name."""
    target = tmp_path / "export" / "pe_step.onnx"
    seen = []

    def write(name):
        seen.append(name)
        Path(name).write_bytes(b"graph")

    assert files.atomic_write_by(target, write) == target
    # The writer's file is a temp file beside the target that ends as the target does.
    assert Path(seen[0]).parent == target.parent and seen[0].endswith(".onnx") and seen[0] != str(target)
    assert target.read_bytes() == b"graph" and sorted(p.name for p in target.parent.iterdir()) == ["pe_step.onnx"]

    def fail_halfway(name):
        Path(name).write_bytes(b"half a gr")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        files.atomic_write_by(target, fail_halfway)
    assert target.read_bytes() == b"graph" and sorted(p.name for p in target.parent.iterdir()) == ["pe_step.onnx"]
