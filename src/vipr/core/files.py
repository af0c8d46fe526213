"""Files: atomic writes, content digests, safe YAML reading.

Writes go to a temp file in the target's own folder, are fsynced and published with
``os.replace``: readers never see a half-written file, and a killed process leaves at most a
``.tmp-*`` file that no reader picks up (docs/design.md, "Files"). The temp file sits in the
target folder because ``os.replace`` is atomic only within one filesystem.

Digests (sha256 of bytes, of canonical JSON) name cache entries and identify weights.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from vipr.core.errors import DiskFull

TEMP_PREFIX = ".tmp-"
FULL = (errno.ENOSPC, errno.EDQUOT)


def is_disk_full(error: BaseException) -> bool:
    """Whether ``error`` (or what caused it) is a write that found no space: ENOSPC or a quota, or
    torch's zip writer reporting a failed write (it raises RuntimeError, not OSError)."""
    while error is not None:
        if isinstance(error, OSError) and error.errno in FULL:
            return True
        if isinstance(error, RuntimeError) and "file write failed" in str(error):
            return True
        error = error.__cause__ or error.__context__
    return False


def no_space(path: str | Path) -> DiskFull:
    """The error for a write of ``path`` that found the disk full, with the space left there."""
    path = Path(path)
    folder = next((parent for parent in (path, *path.parents) if parent.exists()), Path("."))
    try:
        free = f"{shutil.disk_usage(folder).free / 1e6:.1f} MB free there"
    except OSError:
        free = "free space unknown"
    return DiskFull(f"{path}: no space left on device ({free}); nothing was half-written: free some space and "
                    "run the command again (a fit with --ckpt_path last): it goes on from the last complete write")


def created_mode(folder: bool = False) -> int:
    """The permission bits a new file (``open()``, 0o666) or folder (``mkdir()``, 0o777) gets in
    this process: those less its umask."""
    return (0o777 if folder else 0o666) & ~process_umask()


def process_umask() -> int:
    try:
        # Linux states the umask; os.umask can only read it by setting it, which another
        # thread creating a file at that moment would see.
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def temp_folder_beside(parent: Path, prefix: str, suffix: str = "") -> Path:
    """A new temp folder in ``parent``, to be published with ``os.replace`` (a dataset, a cache
    entry). mkdtemp makes it its owner's alone (0o700); it gets the mode ``mkdir()`` gives
    instead, so that a dataset generated on a cluster is as readable to the group as one copied there."""
    folder = Path(tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=parent))
    folder.chmod(created_mode(folder=True))
    return folder


def temp_file_beside(path: Path, suffix: str = "") -> tuple[int, str]:
    """``(descriptor, name)`` of a new temp file in ``path``'s folder, to be published as ``path``.

    mkstemp makes it readable by its owner alone (0o600); the published file gets the mode any
    new file of this process gets instead, so that a run's reports, exports and caches are as
    readable to a group or a deployment account as the checkpoints beside them.
    """
    descriptor, name = tempfile.mkstemp(prefix=TEMP_PREFIX + path.name + ".", suffix=suffix, dir=path.parent)
    os.fchmod(descriptor, created_mode())
    return descriptor, name


def atomic_write_by(path: str | Path, write: Callable[[str], None]) -> Path:
    """Publish what ``write(name)`` writes to the file ``name`` as ``path``, atomically.

    For writers that take a file name rather than bytes (``torch.export.save``,
    ``torch.onnx.export``): they write a temp file beside ``path`` that ends as ``path`` does,
    which is fsynced and published with ``os.replace``; when ``write`` fails or is interrupted the
    temp file goes, and ``path`` is as it was. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temp_name = temp_file_beside(path, suffix=path.suffix)
    os.close(descriptor)
    try:
        write(temp_name)
        with open(temp_name, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(temp_name, path)
    except BaseException as error:
        Path(temp_name).unlink(missing_ok=True)
        if is_disk_full(error):
            raise no_space(path) from None
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parents created); returns ``path``."""
    return atomic_write_by(path, lambda name: Path(name).write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, value) -> Path:
    """Write ``value`` as indented JSON to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(value, indent=2, sort_keys=False) + "\n")


def atomic_save_npy(path: str | Path, array: np.ndarray) -> Path:
    """Save ``array`` as ``.npy`` (never a pickle: object arrays are refused) atomically."""
    array = np.asarray(array)
    if array.dtype == object:
        raise ValueError(f"{path}: refusing to save an object array (it would need pickle)")
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return atomic_write_bytes(path, buffer.getvalue())


# Digests already taken in this process, by the file's identity and version: a pipeline keys the
# PE inputs of every stage built on the APR by the APR's checkpoint, a large file, and hashing it
# again for each key cost more than the stage's own work on small data. A write or a touch
# changes a file's ctime (which, unlike its mtime, no one can set back); a file published by
# os.replace (atomic writes) is another inode.
_digests: dict[tuple, str] = {}


def file_version(path: str | Path) -> tuple:
    """The file at ``path`` and its version: resolved path, device, inode, size, mtime and ctime.
    Equal tuples mean the same bytes (see above), the key of what a process remembers of a file."""
    status = os.stat(path)
    return (os.path.realpath(path), status.st_dev, status.st_ino, status.st_size, status.st_mtime_ns,
            status.st_ctime_ns)


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """sha256 hex of a file's bytes, read in chunks (once per process for an unchanged file)."""
    identity = file_version(path)
    if identity in _digests:
        return _digests[identity]
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    if file_version(path) == identity:  # not remembered if it changed while read
        _digests[identity] = digest.hexdigest()
    return digest.hexdigest()


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace: equal values give equal text (and hashes)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
