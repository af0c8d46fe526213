"""The flow cache and its image index (docs/design.md §4): keys, atomic entries, corruption, concurrency."""

from __future__ import annotations

import builtins
import io
import json
import multiprocessing
import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import vipr.flow.index as index_module
from vipr.flow import DisBackend, FlowCache, FlowPreprocessing, RaftBackend, flow_from_files, zone_features
from vipr.flow.index import ImageDigestIndex
from vipr.core.files import atomic_save_npy

RAW = FlowPreprocessing(short_side=None, crop=None)  # 64 × 64 files go to the backend as they are


def texture(size: int, seed: int) -> np.ndarray:
    noise = np.random.default_rng(seed).uniform(0, 255, (size + 8, size + 8, 3)).astype(np.float32)
    return cv2.GaussianBlur(noise, (0, 0), 1.5)


def write_stream(folder: Path, frames: int, seed: int = 0, size: int = 64) -> list[Path]:
    """A camera stream panning right over a texture: the content moves 1 px left per frame (PNG files)."""
    folder.mkdir(parents=True, exist_ok=True)
    big = texture(size + frames, seed)
    paths = []
    for index in range(frames):
        image = np.clip(big[4:4 + size, index:index + size], 0, 255).astype(np.uint8)
        path = folder / f"frame-{index:06d}.color.png"
        cv2.imwrite(str(path), image)
        paths.append(path)
    return paths


def consecutive_pairs(paths: list[Path]) -> list[tuple[Path, Path]]:
    return list(zip(paths[:-1], paths[1:]))


class CountingCompute:
    """``compute(missing)`` for FlowCache: flow of the given pairs from their files, counted."""

    def __init__(self, backend, pairs, preprocessing=RAW):
        self.backend, self.pairs, self.preprocessing = backend, pairs, preprocessing
        self.computed: list[int] = []

    def __call__(self, missing: list[int]) -> torch.Tensor:
        self.computed.extend(missing)
        return flow_from_files(self.backend, [self.pairs[i] for i in missing], self.preprocessing)


@pytest.fixture(scope="module")
def dis() -> DisBackend:
    return DisBackend("ultrafast")


@pytest.fixture
def stream(tmp_path) -> list[Path]:
    return write_stream(tmp_path / "seq-01", frames=6)


def replace_bytes(path: Path, seed: int) -> None:
    """New image bytes under the same name, with a clearly different mtime."""
    stat = path.stat()
    cv2.imwrite(str(path), np.clip(texture(64, seed)[:64, :64], 0, 255).astype(np.uint8))
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 5_000_000_000))


# -- round trip ----------------------------------------------------------------------------
def test_round_trip_computes_once_and_reads_back(tmp_path, stream, dis):
    pairs = consecutive_pairs(stream)
    cache = FlowCache(tmp_path / "cache", backend=dis, preprocessing=RAW, store_flow=True)
    compute = CountingCompute(dis, pairs)
    first = cache.zone_features_for(pairs, compute)
    assert first.shape == (5, 512) and first.dtype == torch.float32
    assert compute.computed == [0, 1, 2, 3, 4]
    expected_flow = flow_from_files(dis, pairs, RAW)
    torch.testing.assert_close(first, zone_features(expected_flow))
    # The content moves 1 px left per frame: mean u ≈ -1 in the interior zones, v ≈ 0.
    assert first[:, :256].view(5, 16, 16)[:, 4:12, 4:12].mean().item() == pytest.approx(-1.0, abs=0.15)
    assert first[:, 256:].view(5, 16, 16)[:, 4:12, 4:12].mean().item() == pytest.approx(0.0, abs=0.15)

    again = FlowCache(tmp_path / "cache", backend=dis, preprocessing=RAW)
    compute_again = CountingCompute(dis, pairs)
    torch.testing.assert_close(again.zone_features_for(pairs, compute_again), first, rtol=0, atol=0)
    assert compute_again.computed == [] and again.stats["hits"] == 5

    key = cache.pair_key(*pairs[2])
    stored = cache.get_flow(key)
    assert stored.dtype == np.float16 and stored.shape == (2, 64, 64)
    np.testing.assert_allclose(stored.astype(np.float32), expected_flow[2].numpy(), atol=2e-2)
    zones_file = cache.zones_path(key)
    assert zones_file.parent.name == key[:2] and zones_file.name == key + ".zones.npy"
    assert len(key) == 64 and int(key, 16) >= 0
    assert json.loads((tmp_path / "cache" / "configs" / f"{cache.fingerprint}.json").read_text())["zones"] == 16


def test_fill_then_read_from_files(tmp_path, stream, dis):
    pairs = consecutive_pairs(stream)
    cache = FlowCache(tmp_path / "cache", backend=dis, preprocessing=FlowPreprocessing(short_side=None, crop=48))
    done = []
    stats = cache.fill(pairs, dis, batch_size=2, progress=done.append)
    assert done == [2, 4, 5] and stats["misses"] == 5 and stats["hashed"] == 6
    assert [p.name for p in (tmp_path / "cache" / "index").iterdir()] == ["images.json"]
    later = FlowCache(tmp_path / "cache", backend=dis, preprocessing=FlowPreprocessing(short_side=None, crop=48))
    features = later.zone_features_from_files(pairs, dis)
    assert later.stats == {"hits": 5, "misses": 0, "corrupt": 0} and later.index.stats["hashed"] == 0
    crops = [(FlowPreprocessing(short_side=None, crop=48).load(a), FlowPreprocessing(short_side=None, crop=48).load(b))
             for a, b in pairs]
    expected = zone_features(dis(torch.stack([a for a, _ in crops]), torch.stack([b for _, b in crops])))
    torch.testing.assert_close(features, expected)
    with pytest.raises(ValueError, match="not the one this cache was built for"):
        later.zone_features_from_files(pairs, DisBackend("fast"))


def test_put_refuses_bad_values_and_get_of_missing_is_none(tmp_path, dis):
    cache = FlowCache(tmp_path / "cache", backend=dis, preprocessing=RAW)
    assert cache.get("ab" * 32) is None and cache.get_flow("ab" * 32) is None
    with pytest.raises(ValueError, match=r"\(512,\) float32"):
        cache.put("ab" * 32, np.zeros(10, np.float32))
    with pytest.raises(ValueError, match="not finite"):
        cache.put("ab" * 32, np.full(512, np.nan, np.float32))
    assert not cache.zones_path("ab" * 32).exists()


# -- keys ----------------------------------------------------------------------------------
def test_key_follows_content_not_names(tmp_path, stream, dis):
    cache = FlowCache(tmp_path / "cache", backend=dis, preprocessing=RAW)
    key = cache.pair_key(*stream[:2])
    copies = tmp_path / "copies"
    copies.mkdir()
    for path in stream[:2]:
        (copies / ("renamed-" + path.name)).write_bytes(path.read_bytes())
    assert cache.pair_key(copies / ("renamed-" + stream[0].name), copies / ("renamed-" + stream[1].name)) == key
    assert cache.pair_key(stream[1], stream[0]) != key  # the direction of the flow matters

    replace_bytes(stream[1], seed=99)
    assert cache.pair_key(*stream[:2]) != key


def test_key_changes_with_backend_weights_parameters_preprocessing_and_zones(tmp_path, stream, dis):
    def key(**changes) -> str:
        options = {"backend": dis, "preprocessing": RAW, "zones": 16, "units": "pixels"} | changes
        return FlowCache(tmp_path / "cache", **options).pair_key(*stream[:2])

    torch.manual_seed(0)
    raft_a = RaftBackend("small", random_weights=True)
    torch.manual_seed(1)
    raft_b = RaftBackend("small", random_weights=True)
    keys = {
        "base": key(),
        "backend": key(backend=raft_a),
        "weights": key(backend=raft_b),
        "backend setting": key(backend=RaftBackend("small", random_weights=True, num_flow_updates=4)),
        "backend parameter": key(backend=DisBackend("ultrafast", patch_size=12)),
        "preset": key(backend=DisBackend("fast")),
        "preprocessing": key(preprocessing=FlowPreprocessing(short_side=None, crop=48)),
        "resize": key(preprocessing=FlowPreprocessing(short_side=80, crop=None)),
        "zones": key(zones=8),
        "units": key(units="fraction"),
    }
    assert len(set(keys.values())) == len(keys), keys
    assert key() == keys["base"]  # and it is stable
    assert key(store_flow=True) == keys["base"]  # storing the flow field is not part of the content


def test_weights_file_identity_is_its_hash(tmp_path):
    torch.manual_seed(0)
    state = RaftBackend("small", random_weights=True).network.state_dict()
    torch.save(state, tmp_path / "a.pth")
    (tmp_path / "b.pth").write_bytes((tmp_path / "a.pth").read_bytes())
    identity_a = RaftBackend("small", tmp_path / "a.pth").identity()
    assert identity_a == RaftBackend("small", tmp_path / "b.pth").identity()  # same bytes, other path
    state["update_block.flow_head.conv2.bias"] += 1.0
    torch.save(state, tmp_path / "a.pth")
    assert RaftBackend("small", tmp_path / "a.pth").identity() != identity_a


# -- bad entries ---------------------------------------------------------------------------
@pytest.mark.parametrize("damage", ["truncated", "wrong shape", "wrong dtype", "not finite", "garbage"])
def test_bad_entry_is_deleted_reported_and_recomputed(tmp_path, stream, dis, damage, caplog):
    pairs = consecutive_pairs(stream)[:3]
    cache = FlowCache(tmp_path / "cache", backend=dis, preprocessing=RAW)
    good = cache.zone_features_for(pairs, CountingCompute(dis, pairs))
    path = cache.zones_path(cache.pair_key(*pairs[1]))
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "wrong shape":
        atomic_save_npy(path, np.zeros(256, np.float32))
    elif damage == "wrong dtype":
        atomic_save_npy(path, np.zeros(512, np.float64))
    elif damage == "not finite":
        atomic_save_npy(path, np.full(512, np.inf, np.float32))
    else:
        path.write_bytes(b"\x00" * 100)

    compute = CountingCompute(dis, pairs)
    with caplog.at_level("WARNING", logger="vipr.flow.cache"):
        again = cache.zone_features_for(pairs, compute)
    assert compute.computed == [1]
    assert cache.stats["corrupt"] == 1
    assert "discarding" in caplog.text and path.name in caplog.text
    torch.testing.assert_close(again, good)
    assert cache.get(cache.pair_key(*pairs[1])) is not None  # rewritten whole


def test_temp_leftovers_are_ignored_and_cleaned(tmp_path, stream, dis):
    pairs = consecutive_pairs(stream)[:2]
    cache = FlowCache(tmp_path / "cache", backend=dis, preprocessing=RAW)
    key = cache.pair_key(*pairs[0])
    shard = cache.zones_path(key).parent
    shard.mkdir(parents=True)
    # What a writer killed between mkstemp and os.replace leaves behind.
    leftover = shard / f".tmp-{key}.zones.npy.k1ll3d"
    leftover.write_bytes(b"\x93NUMPY half")
    fresh = shard / f".tmp-{key}.flow.npy.wr1t1ng"
    fresh.write_bytes(b"in progress")
    old = time.time() - 7200
    os.utime(leftover, (old, old))

    assert cache.get(key) is None and cache.stats["corrupt"] == 0
    compute = CountingCompute(dis, pairs)
    cache.zone_features_for(pairs, compute)
    assert compute.computed == [0, 1]
    assert cache.clean() == 1  # only the old one: a fresh temp file may belong to a live writer
    assert not leftover.exists() and fresh.exists()
    assert cache.clean(min_age_seconds=0) == 1 and not fresh.exists()
    assert cache.get(key) is not None


# -- concurrency ---------------------------------------------------------------------------
def _fill(root: str, paths: list[str], order: int, rounds: int) -> dict:
    # As in a DataLoader worker: OpenMP's thread pool does not survive fork().
    torch.set_num_threads(1)
    backend = DisBackend("ultrafast")
    cache = FlowCache(root, backend=backend, preprocessing=RAW)
    pairs = consecutive_pairs([Path(p) for p in paths])
    if order:
        pairs = pairs[::-1]
    for _ in range(rounds):
        for start in range(0, len(pairs), 3):
            batch = pairs[start:start + 3]
            # Write every entry, hit or not, to maximise overlapping os.replace calls.
            flow = flow_from_files(backend, batch, RAW)
            for pair, features in zip(batch, zone_features(flow)):
                cache.put(cache.pair_key(*pair), features)
        cache.zone_features_for(pairs, CountingCompute(backend, pairs))
    cache.flush()
    return cache.stats


def test_two_processes_writing_the_same_keys_leave_no_corrupt_entry(tmp_path, dis):
    paths = [str(p) for p in write_stream(tmp_path / "seq-01", frames=25)]
    root = str(tmp_path / "cache")
    context = multiprocessing.get_context("fork")
    with context.Pool(2) as pool:
        results = [pool.apply_async(_fill, (root, paths, order, 3)) for order in (0, 1)]
        # Read while they write: an entry is either absent or whole, never half-written.
        reader = FlowCache(root, backend=dis, preprocessing=RAW)
        keys = [reader.pair_key(*pair) for pair in consecutive_pairs([Path(p) for p in paths])]
        deadline = time.monotonic() + 120
        while not all(result.ready() for result in results) and time.monotonic() < deadline:
            for key in keys:
                reader.get(key)
        stats = [result.get(timeout=120) for result in results]
    assert reader.stats["corrupt"] == 0 and all(s["corrupt"] == 0 for s in stats)
    leftovers = [p for p in Path(root).rglob(".tmp-*")]
    assert leftovers == []
    expected = zone_features(flow_from_files(dis, consecutive_pairs([Path(p) for p in paths]), RAW))
    check = FlowCache(root, backend=dis, preprocessing=RAW)
    for key, features in zip(keys, expected):
        stored = check.get(key)
        assert stored is not None
        np.testing.assert_allclose(stored, features.numpy(), rtol=0, atol=1e-6)
    assert check.stats["corrupt"] == 0
    # Both processes' image-index rows were persisted as segments and merge into one index.
    index = ImageDigestIndex(Path(root) / "index")
    assert all(index.lookup(path) is not None for path in paths)


# -- the index -----------------------------------------------------------------------------
def test_index_hit_opens_and_hashes_no_image(tmp_path, stream, dis, monkeypatch):
    pairs = consecutive_pairs(stream)
    root = tmp_path / "cache"
    first = FlowCache(root, backend=dis, preprocessing=RAW)
    expected = first.zone_features_for(pairs, CountingCompute(dis, pairs))
    assert first.index.stats["hashed"] == 6  # each frame once, though 4 of them are in two pairs
    first.flush()

    image_paths = {str(path) for path in stream}
    opened: list[str] = []
    real_open, real_io_open = builtins.open, io.open

    def watching(real):
        def wrapper(file, *args, **kwargs):
            opened.append(os.fspath(file) if isinstance(file, (str, os.PathLike)) else repr(file))
            return real(file, *args, **kwargs)
        return wrapper

    def forbidden(*args, **kwargs):
        raise AssertionError("an image was decoded or hashed on an index hit")

    monkeypatch.setattr(builtins, "open", watching(real_open))
    monkeypatch.setattr(io, "open", watching(real_io_open))
    monkeypatch.setattr(index_module, "file_sha256", forbidden)
    monkeypatch.setattr(cv2, "imread", forbidden)
    monkeypatch.setattr(cv2, "imdecode", forbidden)

    later = FlowCache(root, backend=dis, preprocessing=RAW)  # a later epoch's fresh process state
    features = later.zone_features_for(pairs, forbidden)
    torch.testing.assert_close(features, expected, rtol=0, atol=0)
    assert later.index.stats == {"index_hits": 10, "hashed": 0}
    assert not image_paths & {os.path.abspath(path) for path in opened}
    assert opened  # the watch works: the index and entries were read through open

    # A changed image (same name, new bytes, new mtime) invalidates its row: rehashed, recomputed.
    monkeypatch.setattr(index_module, "file_sha256", real_file_sha256)
    monkeypatch.setattr(cv2, "imdecode", real_imdecode)
    replace_bytes(stream[3], seed=77)
    compute = CountingCompute(dis, pairs)
    later.zone_features_for(pairs, compute)
    assert later.index.stats["hashed"] == 1
    assert compute.computed == [2, 3]  # the pairs (2, 3) and (3, 4)


real_file_sha256 = index_module.file_sha256
real_imdecode = cv2.imdecode


def test_index_rows_persist_merge_and_compact(tmp_path, stream):
    folder = tmp_path / "index"
    writer_a = ImageDigestIndex(folder, flush_every=2, max_segments=3)
    writer_b = ImageDigestIndex(folder, flush_every=100)
    digests = {path: writer_a.digest(path) for path in stream[:3]}
    writer_a.maybe_flush()
    assert writer_a.pending == 0 and len(list(folder.glob("images-*.json"))) == 1
    writer_b.digest(stream[3])
    writer_b.flush()

    reader = ImageDigestIndex(folder)
    assert {path: reader.lookup(path) for path in stream[:3]} == digests
    assert reader.lookup(stream[3]) is not None and reader.lookup(stream[4]) is None
    reader.compact()
    assert [p.name for p in folder.iterdir()] == ["images.json"]
    assert ImageDigestIndex(folder).lookup(stream[0]) == digests[stream[0]]

    # More segments than max_segments: the flush that sees them compacts.
    for path in stream[3:6]:
        writer_a.digest(path)
        writer_a.flush()
    assert len(list(folder.glob("images-*.json"))) <= 3
    assert all(ImageDigestIndex(folder).lookup(path) is not None for path in stream)

    # A stale row (file changed since) is never used.
    replace_bytes(stream[0], seed=5)
    assert ImageDigestIndex(folder).lookup(stream[0]) is None


def test_index_ignores_an_unreadable_index_file(tmp_path, stream, caplog):
    folder = tmp_path / "index"
    folder.mkdir()
    (folder / "images.json").write_text("{not json")
    with caplog.at_level("WARNING", logger="vipr.flow.index"):
        assert ImageDigestIndex(folder).lookup(stream[0]) is None
    assert "ignoring unreadable image index" in caplog.text
    index = ImageDigestIndex(folder)
    index.digest(stream[0])
    index.compact()
    assert ImageDigestIndex(folder).lookup(stream[0]) is not None


def test_preprocessing_resize_and_crop(tmp_path):
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), np.zeros((120, 160, 3), np.uint8))
    assert FlowPreprocessing(short_side=96, crop=64).load(path).shape == (3, 64, 64)
    assert FlowPreprocessing(short_side=96, crop=None).load(path).shape == (3, 96, 128)
    from vipr.core.errors import ConfigError, DataError

    with pytest.raises(DataError, match="smaller than the flow crop"):
        FlowPreprocessing(short_side=None, crop=128).load(path)
    with pytest.raises(ConfigError, match="must not exceed"):
        FlowPreprocessing(short_side=64, crop=128)
