"""The image index: which sha256 a file has, known from ``os.stat`` alone.

A row maps an image's absolute path, file size, modification time (``st_mtime_ns``) and inode
change time (``st_ctime_ns``) to the sha256 of its bytes. A lookup stats the file and, when all
three match the row, returns the stored digest without opening the file; otherwise (new file, or
the same name with new bytes) it hashes the file and records a new row. The change time is there
because size and mtime can stay the same while the bytes change (``cp -p``, ``rsync -a``,
``touch -r``, a coarse-mtime filesystem); no tool sets it back, since setting the mtime changes it.
The flow cache keys entries by the digests of both frames (:mod:`vipr.flow.cache`), so later
epochs find a pair's entry without reading either image.

Rows are per image, not per pair: a frame belongs to two pairs of a stream, and the digests do
not depend on the flow configuration, so one index serves every backend and setting.

On disk (``folder``)::

    images.json              compacted rows {"format": …, "rows": {path: [size, mtime_ns, sha256, ctime_ns]}}
    images-<pid>-<id>.json   a segment: rows one process added since its last flush

Several processes (DataLoader workers) add rows at once, so each flush writes its new rows as
a new segment (atomically, :mod:`vipr.core.files`) instead of rewriting a shared file; readers merge
the main file and all segments, preferring the row with the newer mtime; :meth:`compact`
folds segments into ``images.json``. A row lost to a race (two processes compacting at once)
or never flushed (a killed worker) only costs hashing that image again: rows are checked
against ``os.stat`` on every use, and a wrong digest cannot come from a lost row.
"""

from __future__ import annotations

import json
import logging
import os
import time
import uuid
from pathlib import Path

from vipr.core.files import file_sha256
from vipr.core.files import TEMP_PREFIX, atomic_write_json

logger = logging.getLogger(__name__)

INDEX_FORMAT = "vipr-image-index-v2"
MAIN_FILE = "images.json"
SEGMENT_PREFIX = "images-"

Row = tuple[int, int, str, int]  # (size, mtime_ns, sha256, ctime_ns)


def _matches(row: "Row | None", stat: os.stat_result) -> bool:
    """Whether ``row`` was recorded for the file as ``stat`` shows it now."""
    return row is not None and (row[0], row[1], row[3]) == (stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns)


class ImageDigestIndex:
    """``(absolute path, size, mtime_ns, ctime_ns) → sha256`` of image files, persisted in ``folder``.

    Args:
        folder: where ``images.json`` and its segments live (created on the first flush).
        flush_every: :meth:`maybe_flush` writes a segment once this many new rows are pending …
        flush_seconds: … or once this long has passed since the last flush with rows pending.
        max_segments: a flush that sees more segments than this compacts them.

    ``stats`` counts ``index_hits`` (digest from the index) and ``hashed`` (file read and hashed).
    """

    def __init__(self, folder: str | Path, *, flush_every: int = 256, flush_seconds: float = 30.0,
                 max_segments: int = 64):
        self.folder = Path(folder)
        self.flush_every = flush_every
        self.flush_seconds = flush_seconds
        self.max_segments = max_segments
        self.stats = {"index_hits": 0, "hashed": 0}
        self._rows: dict[str, Row] = {}
        self._pending: dict[str, Row] = {}
        self._read_files: dict[str, tuple[int, int]] = {}  # name → (mtime_ns, size) when read
        self._folder_mtime: int | None = None
        self._last_flush = time.monotonic()

    # -- reading ---------------------------------------------------------------------------
    def _merge(self, rows: dict[str, Row]) -> None:
        for path, row in rows.items():
            current = self._rows.get(path)
            if current is None or (row[1], row[3]) >= (current[1], current[3]):
                self._rows[path] = row

    def _read_file(self, path: Path) -> dict[str, Row]:
        try:
            content = json.loads(path.read_text())
            if content.get("format") != INDEX_FORMAT:
                raise ValueError(f"format {content.get('format')!r} is not {INDEX_FORMAT!r}")
            return {key: (int(size), int(mtime), str(digest), int(ctime))
                    for key, (size, mtime, digest, ctime) in content["rows"].items()}
        except FileNotFoundError:
            return {}  # compacted away by another process between listing and reading
        except (OSError, ValueError, TypeError, KeyError, AttributeError) as error:
            logger.warning("flow cache: ignoring unreadable image index file %s (%s)", path, error)
            return {}

    def _index_files(self) -> list[os.DirEntry]:
        try:
            with os.scandir(self.folder) as entries:
                return [entry for entry in entries
                        if entry.name.endswith(".json") and not entry.name.startswith(TEMP_PREFIX)
                        and (entry.name == MAIN_FILE or entry.name.startswith(SEGMENT_PREFIX))]
        except FileNotFoundError:
            return []

    def refresh(self) -> None:
        """Read index files that are new or changed since the last read (cheap when none are).

        A changed folder mtime says that files were added, replaced or removed; only then is the
        folder listed again.
        """
        try:
            folder_mtime = os.stat(self.folder).st_mtime_ns
        except FileNotFoundError:
            return
        if folder_mtime == self._folder_mtime:
            return
        self._folder_mtime = folder_mtime
        for entry in sorted(self._index_files(), key=lambda item: item.name != MAIN_FILE):
            try:
                stat = entry.stat()
            except FileNotFoundError:
                continue
            identity = (stat.st_mtime_ns, stat.st_size)
            if self._read_files.get(entry.name) != identity:
                self._merge(self._read_file(Path(entry.path)))
                self._read_files[entry.name] = identity

    # -- lookups ---------------------------------------------------------------------------
    def _indexed(self, key: str, stat: os.stat_result) -> str | None:
        row = self._rows.get(key)
        if not _matches(row, stat):
            self.refresh()  # another process may have recorded it since
            row = self._rows.get(key)
        return row[2] if _matches(row, stat) else None

    def lookup(self, path: str | Path) -> str | None:
        """The digest of ``path`` if a row matches its current size, mtime and ctime, else None (stat only)."""
        key = os.path.abspath(path)
        return self._indexed(key, os.stat(key))

    def digest(self, path: str | Path) -> str:
        """sha256 of the file at ``path``: from the index when size and mtime match, else hashed.

        Raises:
            FileNotFoundError: no such file.
        """
        key = os.path.abspath(path)
        # stat before hashing: if the file changes meanwhile, the row carries the old stat and
        # the next lookup sees a mismatch and hashes again, never a stale digest.
        stat = os.stat(key)
        digest = self._indexed(key, stat)
        if digest is not None:
            self.stats["index_hits"] += 1
            return digest
        digest = file_sha256(key)
        self.stats["hashed"] += 1
        row = (stat.st_size, stat.st_mtime_ns, digest, stat.st_ctime_ns)
        self._rows[key] = row
        self._pending[key] = row
        return digest

    # -- writing ---------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Rows added in this process and not yet written."""
        return len(self._pending)

    def maybe_flush(self) -> None:
        """:meth:`flush` if enough rows are pending or enough time has passed."""
        if self._pending and (len(self._pending) >= self.flush_every
                              or time.monotonic() - self._last_flush >= self.flush_seconds):
            self.flush()

    def flush(self) -> Path | None:
        """Write pending rows as a new segment; returns its path (None when nothing was pending)."""
        self._last_flush = time.monotonic()
        if not self._pending:
            return None
        name = f"{SEGMENT_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:12]}.json"
        path = atomic_write_json(self.folder / name, {"format": INDEX_FORMAT, "rows": self._pending})
        self._pending = {}
        if sum(entry.name != MAIN_FILE for entry in self._index_files()) > self.max_segments:
            self.compact()
        return path

    def compact(self) -> None:
        """Fold every segment (and pending rows) into ``images.json`` and delete the folded segments.

        Only segments read here are deleted, so a segment another process writes meanwhile
        survives for the next compaction.
        """
        self._folder_mtime = None
        self.refresh()
        folded = [name for name in self._read_files if name != MAIN_FILE]
        self._pending = {}
        atomic_write_json(self.folder / MAIN_FILE, {"format": INDEX_FORMAT, "rows": self._rows})
        for name in folded:
            (self.folder / name).unlink(missing_ok=True)
            del self._read_files[name]
        self._folder_mtime = None
