"""The flow cache (docs/design.md §4): zone features (and optionally flow fields) per frame pair.

Filled during the first epoch (or by ``vipr cache-flow``); later epochs read it and never decode
an image for RPR. One immutable entry per frame pair, named by its **key**::

    key = sha256(fingerprint, sha256(image1 bytes), sha256(image2 bytes))
    fingerprint = sha256 of the configuration: the backend's identity (name, sha256 of its weights
                  file, settings), the preprocessing (resize, crop), the zone count and units

so a changed image, backend, weights file, backend setting, preprocessing or zone setting gives
new keys and never a stale entry. Image digests come from the :class:`ImageDigestIndex`, which
knows them from ``os.stat`` alone once an image has been hashed.

Layout under ``root``::

    entries/<key[:2]>/<key>.zones.npy   (2·Z²,) float32 zone features (vipr.flow.zones layout)
    entries/<key[:2]>/<key>.flow.npy    (2, h, w) float16 flow in pixels, only with store_flow
    packs/<name>.zones.npz              the entries of a set of keys in one file (see below)
    configs/<fingerprint>.json          the configuration behind a fingerprint (for people)
    index/                              the image index

256 shard folders keep any one folder to a few thousand files per million entries. Entries are
``.npy`` written by :func:`vipr.core.files.atomic_save_npy` (temp file in the same folder, fsync,
``os.replace``), read with ``allow_pickle=False``. Processes writing the same key at once write
identical bytes and the last ``os.replace`` wins, so readers see a whole entry or none. An
entry that does not load, has the wrong shape or dtype, or holds non-finite values counts as
missing: it is deleted, logged and recomputed. Temp leftovers of killed writers (``.tmp-*``)
are never read and :meth:`FlowCache.clean` removes them.

Served from memory: with :attr:`FlowCache.keep_in_memory` a process keeps every entry it reads or
computes (keys name content, so a kept entry is never stale), and :meth:`FlowCache.load_pack`
reads the entries of a whole set of pairs (a DataLoader's) from one **pack** instead of one file
per pair: ``keys`` ``(P, 32)`` uint8 (the keys' bytes, sorted) and ``zones`` ``(P, 2·Z²)``
float32, named ``sha256(fingerprint, the sorted keys)``. A pack is written (atomically) once
every pair of its set has an entry, and is checked like an entry when read: its keys must hash
to its name, and its values be finite; a bad pack is deleted and written again from the entries.
"""

from __future__ import annotations

import io
import logging
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from vipr.core.files import canonical_json, text_sha256
from vipr.flow.backend import FlowBackend
from vipr.flow.index import ImageDigestIndex
from vipr.flow.preprocessing import FlowPreprocessing, ImagePair, flow_from_files
from vipr.flow.zones import UNITS, ZONES, Units, feature_size, zone_features
from vipr.core.files import TEMP_PREFIX, atomic_save_npy, atomic_write_bytes, atomic_write_json

logger = logging.getLogger(__name__)

CACHE_FORMAT = "vipr-flow-cache-v1"
ZONES_SUFFIX = ".zones.npy"
FLOW_SUFFIX = ".flow.npy"
PACK_SUFFIX = ".zones.npz"

#: ``compute(missing)`` gets indices into the ``pairs`` given to :meth:`FlowCache.zone_features_for`
#: and returns their flow ``(len(missing), 2, h, w)`` in pixels (tensor on any device, or array).
ComputeFlow = Callable[[list[int]], "torch.Tensor | np.ndarray"]


class FlowCache:
    """Zone features of frame pairs, keyed by image content and configuration.

    Args:
        root: the cache folder (created as needed), e.g. ``<data root>/.vipr-cache/flow``.
        backend: the flow backend whose results are cached (only its :meth:`identity` is kept).
        preprocessing: how frames become backend input (part of the key).
        zones: zones per side (paper: 16).
        units: ``"pixels"`` or ``"fraction"`` of the image size, see :mod:`vipr.flow.zones`.
        store_flow: also store each pair's full flow field (float16) beside its zone features.

    Three ways to use it: :meth:`zone_features_from_files` (DataLoader workers with a CPU backend,
    flow computed from the files on a miss), :meth:`fill` (``vipr cache-flow`` and the
    DataModule's set-up, any backend, e.g. on the GPU before training) and
    :meth:`zone_features_for` with your own ``compute``; :meth:`pair_key`, :meth:`get` and
    :meth:`put` are the pieces they are made of.

    ``stats`` counts ``hits``, ``misses`` (computed), ``corrupt`` (deleted bad entries or packs);
    the index's counters are in ``index.stats``.

    Attributes:
        keep_in_memory: keep every entry this process reads, computes or loads from a pack in
            memory (``2·Z²`` floats per pair), so that it reads each file at most once. Off by
            default; entries loaded by :meth:`load_pack` are kept either way.
    """

    def __init__(self, root: str | Path, *, backend: FlowBackend, preprocessing: FlowPreprocessing,
                 zones: int = ZONES, units: Units = "pixels", store_flow: bool = False):
        if units not in UNITS:
            raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
        if zones < 1:
            raise ValueError(f"zones must be positive, got {zones}")
        self.root = Path(root)
        self.preprocessing = preprocessing
        self.zones = zones
        self.units = units
        self.store_flow = store_flow
        self.configuration = {
            "format": CACHE_FORMAT,
            "flow": backend.identity(),
            "preprocessing": preprocessing.to_dict(),
            "zones": zones,
            "units": units,
        }
        self.fingerprint = text_sha256(canonical_json(self.configuration))
        self.index = ImageDigestIndex(self.root / "index")
        self.stats = {"hits": 0, "misses": 0, "corrupt": 0}
        self.keep_in_memory = False
        self._memory: dict[str, np.ndarray] = {}  # key → read-only zone features
        self._configuration_written = False

    @property
    def feature_size(self) -> int:
        return feature_size(self.zones)

    # -- keys ------------------------------------------------------------------------------
    def key_for_digests(self, digest1: str, digest2: str) -> str:
        """The entry key of a pair whose images have these sha256 digests (order matters)."""
        return text_sha256(f"{self.fingerprint}\n{digest1}\n{digest2}")

    def pair_key(self, image1: str | Path, image2: str | Path) -> str:
        """The entry key of the pair (image1 → image2); stats both files, hashes those not indexed."""
        return self.key_for_digests(self.index.digest(image1), self.index.digest(image2))

    def zones_path(self, key: str) -> Path:
        return self.root / "entries" / key[:2] / (key + ZONES_SUFFIX)

    def flow_path(self, key: str) -> Path:
        return self.root / "entries" / key[:2] / (key + FLOW_SUFFIX)

    # -- entries ---------------------------------------------------------------------------
    def _discard(self, path: Path, reason: str) -> None:
        logger.warning("flow cache: discarding %s (%s); it will be recomputed", path, reason)
        self.stats["corrupt"] += 1
        path.unlink(missing_ok=True)

    def _read(self, path: Path, check: Callable[[np.ndarray], str | None]) -> np.ndarray | None:
        try:
            array = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            return None
        except Exception as error:  # noqa: BLE001 - truncated or garbled files fail in many ways
            self._discard(path, f"unreadable: {type(error).__name__}: {error}")
            return None
        problem = check(array)
        if problem is None and not np.isfinite(array).all():
            problem = "non-finite values"
        if problem is not None:
            self._discard(path, problem)
            return None
        return array

    def _check_zones(self, array: np.ndarray) -> str | None:
        if array.dtype != np.float32 or array.shape != (self.feature_size,):
            return f"expected ({self.feature_size},) float32, got {array.shape} {array.dtype}"
        return None

    @staticmethod
    def _check_flow(array: np.ndarray) -> str | None:
        if array.dtype != np.float16 or array.ndim != 3 or array.shape[0] != 2:
            return f"expected (2, h, w) float16, got {array.shape} {array.dtype}"
        return None

    def get(self, key: str) -> np.ndarray | None:
        """The zone features ``(2·Z²,)`` float32 of ``key`` (read-only when from memory); None if
        missing or bad (a bad entry is deleted)."""
        kept = self._memory.get(key)
        if kept is not None:
            return kept
        features = self._read(self.zones_path(key), self._check_zones)
        if features is not None and self.keep_in_memory:
            self._keep(key, features)
        return features

    def _keep(self, key: str, features: np.ndarray) -> None:
        features.flags.writeable = False
        self._memory[key] = features

    def get_flow(self, key: str) -> np.ndarray | None:
        """The stored flow field ``(2, h, w)`` float16 of ``key``; None if none was stored or it is bad."""
        return self._read(self.flow_path(key), self._check_flow)

    def put(self, key: str, zones: np.ndarray | torch.Tensor, flow: np.ndarray | torch.Tensor | None = None) -> None:
        """Store an entry: zone features ``(2·Z²,)``, and the flow ``(2, h, w)`` if given (as float16).

        The flow is written first, so that a visible zones file implies its flow file is complete.
        """
        zones = np.asarray(torch.as_tensor(zones).detach().cpu(), dtype=np.float32)
        problem = self._check_zones(zones)
        if problem is not None or not np.isfinite(zones).all():
            raise ValueError(f"flow cache put({key[:12]}…): zone features {problem or 'are not finite'}")
        if flow is not None:
            flow16 = torch.as_tensor(flow).detach().cpu().to(torch.float16).numpy()
            problem = self._check_flow(flow16)
            if problem is not None or not np.isfinite(flow16).all():
                raise ValueError(f"flow cache put({key[:12]}…): flow {problem or 'is not finite in float16'}")
            atomic_save_npy(self.flow_path(key), flow16)
        atomic_save_npy(self.zones_path(key), zones)
        if self.keep_in_memory:
            self._keep(key, zones.copy())  # a copy: the caller's array stays writeable
        if not self._configuration_written:
            self._write_configuration()

    def _write_configuration(self) -> None:
        path = self.root / "configs" / f"{self.fingerprint}.json"
        if not path.exists():
            atomic_write_json(path, self.configuration)
        self._configuration_written = True

    # -- packs -----------------------------------------------------------------------------
    def pack_path(self, keys: Sequence[str]) -> Path:
        """Where the pack of these keys lives (their order and repeats do not matter)."""
        name = text_sha256("\n".join([self.fingerprint, *sorted(set(keys))]))
        return self.root / "packs" / (name + PACK_SUFFIX)

    def load_pack(self, pairs: Sequence[ImagePair], keys: Sequence[str] | None = None) -> bool:
        """Put the zone features of ``pairs`` in memory from their pack; returns whether all are there.

        Reads the pack of their keys; where there is none (or a bad one), writes it from the
        entries if every pair has one. With a pair not cached yet it stops at the first such
        pair and returns False (nothing is computed: the pairs are filled as usual). Hashes the
        images the index does not know, like :meth:`pair_key`; ``keys``: the pairs' keys, when
        the caller has just derived them.
        """
        keys = sorted(set(keys) if keys is not None else {self.pair_key(image1, image2) for image1, image2 in pairs})
        if not keys:
            return True
        path = self.pack_path(keys)
        # All in memory already (this process computed or read them): only a missing pack to write.
        in_memory = all(key in self._memory for key in keys)
        if in_memory and path.exists():
            return True
        zones = None if in_memory else self._read_pack(path, keys)
        if zones is None:
            entries = []
            for key in keys:
                entry = self._memory.get(key)
                entry = entry if entry is not None else self._read(self.zones_path(key), self._check_zones)
                if entry is None:
                    return False
                entries.append(entry)
            zones = np.stack(entries)
            buffer = io.BytesIO()
            np.savez(buffer, keys=np.frombuffer(bytes.fromhex("".join(keys)), np.uint8).reshape(len(keys), 32),
                     zones=zones)
            atomic_write_bytes(path, buffer.getvalue())
        zones.flags.writeable = False
        for key, row in zip(keys, zones):
            self._memory[key] = row
        self.index.maybe_flush()
        return True

    def _read_pack(self, path: Path, keys: list[str]) -> np.ndarray | None:
        """The ``(P, 2·Z²)`` zone features of a pack of the sorted ``keys``; None if missing or bad (deleted)."""
        try:
            with np.load(path, allow_pickle=False) as pack:
                stored, zones = pack["keys"], pack["zones"]
        except FileNotFoundError:
            return None
        except Exception as error:  # noqa: BLE001 - truncated or garbled files fail in many ways
            self._discard(path, f"unreadable: {type(error).__name__}: {error}")
            return None
        if stored.dtype != np.uint8 or stored.shape != (len(keys), 32) or [row.tobytes().hex() for row in stored] != keys:
            problem = "its keys are not the ones it is named for"
        elif zones.dtype != np.float32 or zones.shape != (len(keys), self.feature_size):
            problem = f"expected ({len(keys)}, {self.feature_size}) float32, got {zones.shape} {zones.dtype}"
        elif not np.isfinite(zones).all():
            problem = "non-finite values"
        else:
            return zones
        self._discard(path, problem)
        return None

    # -- the one call the data pipeline makes ----------------------------------------------
    def zone_features_for(self, pairs: Sequence[ImagePair], compute: ComputeFlow,
                          keys: Sequence[str] | None = None) -> torch.Tensor:
        """Zone features ``(N, 2·Z²)`` float32 (CPU) of ``pairs``, computing only what the cache lacks.

        For each pair: (a) the image digests come from the index (``os.stat`` only) or, for
        images not indexed yet, from hashing the files; (b) the entry is read; (c) the pairs
        without a valid entry are computed with one ``compute(missing)`` call, turned into zone
        features on the flow's device, and stored (with the flow if ``store_flow``).

        Args:
            pairs: ``(image1, image2)`` paths; the flow goes from image1 to image2.
            compute: ``compute(missing) -> flow (len(missing), 2, h, w)`` in pixels for the pairs
                at those indices, e.g. ``lambda missing: flow_from_files(backend, [pairs[i] for
                i in missing], preprocessing)``, or a slice of a batch already on the GPU.
            keys: the pairs' :meth:`pair_key` values, when the caller has just derived them.
        """
        keys = list(keys) if keys is not None else [self.pair_key(image1, image2) for image1, image2 in pairs]
        features: list[np.ndarray | None] = [self.get(key) for key in keys]
        missing = [i for i, feature in enumerate(features) if feature is None]
        self.stats["hits"] += len(pairs) - len(missing)
        if missing:
            flow = torch.as_tensor(compute(missing))
            if flow.dim() != 4 or flow.shape[:2] != (len(missing), 2):
                raise ValueError(f"compute({len(missing)} pairs) must return flow ({len(missing)}, 2, h, w), "
                                 f"got {tuple(flow.shape)}")
            computed = zone_features(flow, self.zones, self.units).cpu().numpy()
            for row, i in enumerate(missing):
                self.put(keys[i], computed[row], flow[row] if self.store_flow else None)
                features[i] = computed[row]
            self.stats["misses"] += len(missing)
        self.index.maybe_flush()
        if not features:
            return torch.zeros(0, self.feature_size)
        return torch.from_numpy(np.stack(features))

    def kept(self, keys: Sequence[str]) -> torch.Tensor | None:
        """Zone features ``(N, 2·Z²)`` float32 of entries this process holds in memory, by key; None
        unless all are held (no file is read, no image stat'ed)."""
        features = [self._memory.get(key) for key in keys]
        if not features or any(feature is None for feature in features):
            return None
        self.stats["hits"] += len(keys)
        return torch.from_numpy(np.stack(features))

    def _check_backend(self, backend: FlowBackend) -> None:
        if backend.identity() != self.configuration["flow"]:
            raise ValueError(f"backend {backend!r} is not the one this cache was built for "
                             f"({self.configuration['flow']['backend']}, fingerprint {self.fingerprint[:12]}…)")

    def zone_features_from_files(self, pairs: Sequence[ImagePair], backend: FlowBackend,
                                 device: torch.device | str = "cpu", keys: Sequence[str] | None = None) -> torch.Tensor:
        """:meth:`zone_features_for` with the missing pairs' flow computed from their files.

        The files are read with this cache's :attr:`preprocessing` (so the key and the flow
        agree) and given to ``backend``, on ``device`` for torch backends. This is the call for
        DataLoader workers (CPU backends) and for filling the cache.

        Raises:
            ValueError: ``backend`` is not the backend this cache was built with.
        """
        self._check_backend(backend)
        return self.zone_features_for(
            pairs, lambda missing: flow_from_files(backend, [pairs[i] for i in missing], self.preprocessing, device),
            keys,
        )

    def fill(self, pairs: Sequence[ImagePair], backend: FlowBackend, *, batch_size: int = 32,
             device: torch.device | str = "cpu", progress: Callable[[int], None] | None = None) -> dict:
        """Compute and store every pair the cache lacks (``vipr cache-flow``); returns the counters.

        Pairs go to the backend ``batch_size`` at a time; ``progress(done)`` is called after each
        batch. At the end the image index is flushed and compacted.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        for start in range(0, len(pairs), batch_size):
            self.zone_features_from_files(pairs[start:start + batch_size], backend, device)
            if progress is not None:
                progress(min(start + batch_size, len(pairs)))
        self.index.flush()
        self.index.compact()
        return {**self.stats, **self.index.stats}

    # -- housekeeping ----------------------------------------------------------------------
    def flush(self) -> None:
        """Persist the image-index rows this process added (also happens every few hundred rows)."""
        self.index.flush()

    def clean(self, min_age_seconds: float = 3600.0) -> int:
        """Delete temp leftovers (``.tmp-*``) older than ``min_age_seconds``; returns how many.

        The age limit keeps a write in progress in another process intact (a temp file lives
        for milliseconds); pass 0 when no other process uses the cache.
        """
        removed = 0
        now = time.time()
        for folder, _, names in os.walk(self.root):
            for name in names:
                if not name.startswith(TEMP_PREFIX):
                    continue
                path = Path(folder) / name
                try:
                    if now - path.stat().st_mtime >= min_age_seconds:
                        path.unlink()
                        removed += 1
                except FileNotFoundError:
                    pass  # published or removed meanwhile
        return removed
