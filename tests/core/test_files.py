"""vipr.core.files: a file's digest is taken once per process and never outlives a change of the file."""

import hashlib
import os
import time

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
