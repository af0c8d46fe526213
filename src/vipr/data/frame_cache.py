"""The decoded-frame cache: every frame of a sequence decoded and resized once, then memory-mapped.

What the APR family's workers would otherwise do every epoch (:func:`vipr.core.images.load_rgb`:
decode the PNG/JPEG, resize the shorter side with the area filter, BGR → RGB) is the
deterministic part of preparing a frame; the random crop and colour jitter come after it, on the
device, and stay random per epoch (:mod:`vipr.data.augmentation`). The cache stores that
deterministic part, one **shard** per camera stream::

    <root>/<key>.npy    (N, 3, H, W) uint8 RGB: row i is load_rgb(frame i, short_side)
    <root>/<key>.json   what the shard holds (sequence, frames, shape, decoder), for people

    key = sha256 of {format, decoder (load_rgb, area filter, short_side, RGB, channels first,
                     OpenCV version), per frame (absolute path, size, mtime_ns, ctime_ns)}

so a changed, added or removed image, another ``short_side`` or another OpenCV gives another key
and never a stale frame. The image's stat identity is the one the flow cache's image index trusts
(:mod:`vipr.flow.index`: the change time catches new bytes under an old size and mtime). The crop
is not in the key: it is applied after the cache, on the device.

A shard is written by one process from start to end: the header and the rows go to a temp file
in the same folder, which is fsynced and published with ``os.replace`` only when every row is in
it, so a file under its final name is complete (a killed writer leaves a ``.tmp-*`` file that no
reader picks up). A shard whose header does not parse, does not describe ``(N, 3, H, W)`` uint8
for its N frames, or whose size is not the header's plus N·3·H·W bytes (truncated, or bytes
appended) is deleted, logged and written again.

:meth:`FrameCache.prepare` runs in the DataModule's set-up, before any training worker starts:
it checks the shards of the given streams and writes the missing ones, decoding in
``num_workers`` processes while the calling process writes each shard in order. Filling ahead of
the first epoch rather than during it keeps one writer per shard (no shared, partly written
files, no bookkeeping of which rows exist) and lets every epoch, the first included, read frames
without decoding. Readers (DataLoader workers) open each shard read-only with ``np.load(...,
mmap_mode="r")`` on first use; the operating system's page cache then serves the pixels. A shard
is never changed in place (a new one is published with ``os.replace``, which leaves the maps of
the old file intact), so a reader's map stays valid while others write.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from vipr.core.errors import DataError
from vipr.core.files import TEMP_PREFIX, atomic_write_json, canonical_json, temp_file_beside, text_sha256
from vipr.core.images import load_rgb
from vipr.data.resumable import leave_stop_signals_to_the_trainer

logger = logging.getLogger(__name__)

CACHE_FORMAT = "vipr-frame-cache-v1"
SHARD_SUFFIX = ".npy"
MANIFEST_SUFFIX = ".json"
# A stale shard (another short_side, changed images) is pruned once no run has used it for this long.
STALE_SECONDS = 3600.0


def _stream(paths: Sequence[Path]) -> tuple[str, str, int]:
    """What identifies a camera stream across cache keys: its first and last frame and its length."""
    return os.path.abspath(paths[0]), os.path.abspath(paths[-1]), len(paths)


def frame_identity(path: str | Path) -> list:
    """``[absolute path, size, mtime_ns, ctime_ns]`` of an image file (``os.stat`` only).

    Raises:
        DataError: the file is missing.
    """
    absolute = os.path.abspath(path)
    try:
        stat = os.stat(absolute)
    except FileNotFoundError:
        raise DataError(f"{path}: image file is missing") from None
    return [absolute, stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns]


class _Decode(Dataset):
    """``(shard, row, (3, H, W) uint8 or None, error message or None)`` per frame, for the fill."""

    def __init__(self, frames: list[tuple[int, int, Path]], short_side: int | None):
        self.frames = frames
        self.short_side = short_side

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int):
        shard, row, path = self.frames[index]
        try:
            return shard, row, load_rgb(path, self.short_side), None
        except DataError as error:
            # Handed back as a value: an exception raised in a worker reaches the main process
            # wrapped in a multi-line message.
            return shard, row, None, str(error)
        except OSError as error:
            return shard, row, None, f"{path}: cannot read the image ({error.strerror})"


class FrameCache:
    """Decoded, resized frames ``(3, H, W)`` uint8 RGB of image files, memory-mapped per stream.

    Args:
        root: the cache folder, e.g. ``<cache_dir>/frames`` (created when a shard is written).
        short_side: the resize of :func:`~vipr.core.images.load_rgb` (None keeps the size).

    :meth:`prepare` makes sure the shards of some streams exist and remembers where each frame
    is; :meth:`load` then returns a frame from its shard, or decodes frames no shard holds.
    ``stats`` counts, in this process, ``hits`` (frames read from a shard), ``decoded`` (frames
    :meth:`load` decoded), ``filled`` (frames decoded into new shards) and ``discarded`` (bad
    shards deleted).
    """

    def __init__(self, root: str | Path, short_side: int | None):
        self.root = Path(root)
        self.short_side = short_side
        # "reader": the decoder's module path when the first caches were written (now
        # vipr.core.images), an identifier of the same decoding kept so that caches stay valid.
        self.decoder = {"reader": "vipr.data.images.load_rgb", "resize": "area", "short_side": short_side,
                        "colour": "RGB", "layout": "(3, H, W) uint8", "opencv": cv2.__version__}
        self.stats = {"hits": 0, "decoded": 0, "filled": 0, "discarded": 0}
        self._places: dict[str, tuple[Path, int]] = {}  # absolute frame path → (shard, row)
        self._open: dict[Path, np.ndarray] = {}  # shard → its read-only memory map, per process

    def __getstate__(self) -> dict:
        # Memory maps stay in the process that opened them: pickled, they would become copies.
        return {**self.__dict__, "_open": {}}

    # -- keys ------------------------------------------------------------------------------
    def shard_key(self, identities: Sequence[list]) -> str:
        """The key of a shard of frames with these :func:`frame_identity` values, in this order."""
        return text_sha256(canonical_json({"format": CACHE_FORMAT, "decoder": self.decoder,
                                           "frames": list(identities)}))

    def shard_path(self, key: str) -> Path:
        return self.root / (key + SHARD_SUFFIX)

    # -- reading ---------------------------------------------------------------------------
    def __contains__(self, path: str | Path) -> bool:
        return os.path.abspath(path) in self._places

    def load(self, path: str | Path) -> torch.Tensor:
        """``(3, H, W)`` uint8 RGB of ``path``: :func:`~vipr.core.images.load_rgb` ``(path, short_side)``,
        from its shard when :meth:`prepare` mapped it, else decoded.

        Raises:
            DataError: (decoding only) the file is missing or not a decodable image.
        """
        place = self._places.get(os.path.abspath(path))
        if place is None:
            self.stats["decoded"] += 1
            return load_rgb(Path(path), self.short_side)
        shard, row = place
        array = self._open.get(shard)
        if array is None:
            try:
                array = self._open[shard] = np.load(shard, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as error:
                # Deleted or replaced by something unreadable since prepare() checked it.
                logger.warning("frame cache: cannot open %s (%s); decoding its frames instead", shard, error)
                self._places = {frame: place for frame, place in self._places.items() if place[0] != shard}
                return self.load(path)
        self.stats["hits"] += 1
        # A copy: the map is read-only, and the batch then owns its pixels.
        return torch.from_numpy(np.array(array[row]))

    def _check(self, path: Path, frames: int) -> bool:
        """Whether the shard at ``path`` is complete and whole for ``frames`` rows (a bad one is deleted)."""
        try:
            array = np.load(path, mmap_mode="r", allow_pickle=False)
        except FileNotFoundError:
            return False
        except Exception as error:  # noqa: BLE001 - truncated or garbled headers fail in many ways
            return self._discard(path, f"unreadable: {type(error).__name__}: {error}")
        problem = None
        if array.dtype != np.uint8 or array.ndim != 4 or array.shape[:2] != (frames, 3):
            problem = f"expected ({frames}, 3, H, W) uint8, got {array.shape} {array.dtype}"
        elif array.offset + array.nbytes != path.stat().st_size:
            problem = f"{path.stat().st_size} bytes, expected {array.offset + array.nbytes}"
        del array
        return True if problem is None else self._discard(path, problem)

    def _discard(self, path: Path, reason: str) -> bool:
        logger.warning("frame cache: discarding %s (%s); it will be written again", path, reason)
        self.stats["discarded"] += 1
        path.unlink(missing_ok=True)
        path.with_suffix(MANIFEST_SUFFIX).unlink(missing_ok=True)
        return False

    # -- filling ---------------------------------------------------------------------------
    def prepare(self, streams: Sequence[tuple[str, Sequence[Path]]], num_workers: int = 0,
                progress: bool = True) -> None:
        """Check the shard of each ``(name, frame paths)`` stream, write those missing, map their frames,
        and :meth:`prune` the stale shards of these streams.

        Missing shards are filled in stream order; ``num_workers`` processes decode (0: this
        one). A stream whose frames do not all decode to one size gets no shard (logged); its
        frames are decoded by :meth:`load` as before.

        Raises:
            DataError: a frame is missing or does not decode; the cache folder cannot be written
                (named, with the size the shard needs).
        """
        self.clean()
        missing: list[tuple[str, list[Path], Path]] = []
        seen: set[Path] = set()
        current: dict[tuple[str, str, int], Path] = {}
        for name, paths in streams:
            paths = list(paths)
            shard = self.shard_path(self.shard_key([frame_identity(path) for path in paths]))
            if not paths or shard in seen:
                continue
            seen.add(shard)
            current[_stream(paths)] = shard
            if self._check(shard, len(paths)):
                self._map(paths, shard)
            else:
                missing.append((name, paths, shard))
        if missing:
            self._fill(missing, num_workers, progress)
        self.prune(current)

    def prune(self, current: dict[tuple[str, str, int], Path], min_age_seconds: float = STALE_SECONDS) -> list[Path]:
        """Delete the shards of these streams that are not their current shard: written for another
        ``short_side``, another OpenCV, or images changed since. Returns the shards deleted.

        ``current`` maps a stream (its first and last frame's absolute path, its frame count) to
        its shard now. A current shard's manifest is touched, so that its age says when a run last
        used it; another shard is deleted only once unused for ``min_age_seconds``, which leaves the
        shards of a run with another ``short_side`` started meanwhile on the same cache alone.
        (A reader's memory map survives the deletion.)
        """
        now, removed = time.time(), []
        for shard in current.values():
            try:
                os.utime(shard.with_suffix(MANIFEST_SUFFIX))
            except FileNotFoundError:
                pass  # a stream that got no shard (frames of different sizes)
        keep = set(current.values())
        for manifest in self.root.glob("*" + MANIFEST_SUFFIX):
            shard = manifest.with_suffix(SHARD_SUFFIX)
            try:
                described = json.loads(manifest.read_text())
                stream = (os.path.abspath(described["first"]), os.path.abspath(described["last"]),
                          int(described["frames"]))
                unused = now - manifest.stat().st_mtime
            except (OSError, ValueError, KeyError, TypeError):
                continue  # another writer's, or not ours
            if stream in current and shard not in keep and unused >= min_age_seconds:
                shard.unlink(missing_ok=True)
                manifest.unlink(missing_ok=True)
                removed.append(shard)
        if removed:
            logger.info("frame cache: removed %d stale shard(s) of these sequences (another short_side, decoder "
                        "or changed images) from %s", len(removed), self.root)
        return removed

    def _map(self, paths: list[Path], shard: Path) -> None:
        for row, path in enumerate(paths):
            self._places[os.path.abspath(path)] = (shard, row)

    def _fill(self, missing: list[tuple[str, list[Path], Path]], num_workers: int, progress: bool) -> None:
        from tqdm import tqdm

        frames = [(index, row, path) for index, (_, paths, _) in enumerate(missing) for row, path in enumerate(paths)]
        # Its own generator: a loader without one draws its workers' seed from the global random
        # state, so the run that fills the cache would train on other random numbers (augmentation,
        # dropout) than every later run of the same seed. Decoding draws no random numbers.
        loader = DataLoader(_Decode(frames, self.short_side), batch_size=None, num_workers=num_workers,
                            worker_init_fn=leave_stop_signals_to_the_trainer, generator=torch.Generator())
        writer: _ShardWriter | None = None
        skipped: set[int] = set()
        try:
            with tqdm(total=len(frames), desc="frame cache", unit="frame", disable=not progress) as bar:
                for index, row, image, error in loader:
                    bar.update(1)
                    if error is not None:
                        raise DataError(error)
                    if index in skipped:
                        continue
                    name, paths, shard = missing[index]
                    if row == 0:
                        writer = _ShardWriter(shard, (len(paths), *image.shape))
                    if tuple(image.shape) != writer.shape[1:]:
                        logger.warning("frame cache: %s has frames of different sizes (%s is %s, its first frame "
                                       "%s); its frames are decoded every epoch", name, paths[row],
                                       tuple(image.shape), writer.shape[1:])
                        writer.abandon()
                        writer = None
                        skipped.add(index)
                        continue
                    writer.write(image.numpy())
                    self.stats["filled"] += 1
                    if row == len(paths) - 1:
                        writer.publish({"format": CACHE_FORMAT, "sequence": name, "frames": len(paths),
                                        "shape": list(writer.shape), "decoder": self.decoder,
                                        "first": str(paths[0]), "last": str(paths[-1])})
                        writer = None
                        self._map(paths, shard)
        except OSError as error:
            # Reading errors come back as values (_Decode): this one is the cache's own writing.
            size = (f"; these frames need about {len(frames) * writer.row_bytes / 1e6:.0f} MB"
                    if writer is not None else "")
            raise DataError(f"dataset.cache_dir: cannot write the frame cache in {self.root} ({error.strerror}{size}); "
                            "free space, set --dataset.cache_dir to a writable folder, or --dataset.frame_cache false"
                            ) from None
        finally:
            if writer is not None:
                writer.abandon()

    def clean(self, min_age_seconds: float = 3600.0) -> int:
        """Delete temp leftovers (``.tmp-*``) of killed writers older than ``min_age_seconds``; returns how many.

        The age limit leaves a shard being written by another process alone.
        """
        removed = 0
        now = time.time()
        try:
            entries = list(os.scandir(self.root))
        except FileNotFoundError:
            return 0
        for entry in entries:
            if entry.name.startswith(TEMP_PREFIX):
                try:
                    if now - entry.stat().st_mtime >= min_age_seconds:
                        os.unlink(entry.path)
                        removed += 1
                except FileNotFoundError:
                    pass  # published or removed meanwhile
        return removed


class _ShardWriter:
    """One shard ``(N, 3, H, W)`` uint8 written row by row to a temp file, published when whole.

    Plain sequential writes rather than a writable memory map: a full disk then raises ENOSPC
    instead of killing the process with SIGBUS.
    """

    def __init__(self, path: Path, shape: tuple[int, ...]):
        self.path = path
        self.shape = tuple(int(side) for side in shape)
        self.row_bytes = int(np.prod(self.shape[1:]))
        self.rows = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        descriptor, self.temp = temp_file_beside(path)
        self.handle = os.fdopen(descriptor, "wb")
        np.lib.format.write_array_header_1_0(
            self.handle, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.uint8)), "fortran_order": False,
                          "shape": self.shape})

    def write(self, row: np.ndarray) -> None:
        self.handle.write(np.ascontiguousarray(row, dtype=np.uint8).tobytes())
        self.rows += 1

    def publish(self, manifest: dict) -> None:
        if self.rows != self.shape[0]:
            raise RuntimeError(f"{self.path}: {self.rows} of {self.shape[0]} rows written")
        self.handle.flush()
        os.fsync(self.handle.fileno())
        self.handle.close()
        # The manifest first: a published shard always has its description beside it.
        atomic_write_json(self.path.with_suffix(MANIFEST_SUFFIX), manifest)
        os.replace(self.temp, self.path)

    def abandon(self) -> None:
        try:
            self.handle.close()
        except OSError:
            pass  # rows still buffered that a full disk has no room for; the file goes anyway
        Path(self.temp).unlink(missing_ok=True)
