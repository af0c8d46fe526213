"""The decoded-frame cache (vipr.data.frame_cache) and the zone features served from memory (FlowCache packs):
bit-exact frames, no decoding after the set-up, invalidation, damaged files, loader workers."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from datasets import known_poses, pose_datamodule, write_seven_scenes

from vipr.core.errors import DataError
from vipr.core.files import TEMP_PREFIX
from vipr.data.frame_cache import FrameCache
from vipr.core.images import load_rgb
from vipr.flow.cache import FlowCache
from vipr.flow.index import ImageDigestIndex

SHORT_SIDE = 24


def textured(path: Path, seed: int, size: tuple[int, int] = (30, 40)) -> None:
    """A random-texture PNG of ``size`` (H, W) at ``path``: resizing and colour order both show."""
    pixels = np.random.default_rng(seed).integers(0, 256, (*size, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), cv2.GaussianBlur(pixels, (0, 0), 0.8))


@pytest.fixture
def dataset(tmp_path) -> Path:
    """Two training streams of 8 frames and one test stream of 6, textured 40×30 PNGs."""
    poses = known_poses(8)
    scene = write_seven_scenes(tmp_path / "data", {"seq-01": poses, "seq-02": poses, "seq-03": poses[:6]},
                               ["seq-01", "seq-02"], ["seq-03"], depth=False)
    for seed, path in enumerate(sorted(scene.glob("seq-*/*.color.png"))):
        textured(path, seed)
    return tmp_path / "data"


def datamodule(root: Path, cache: Path, **arguments):
    options = {"short_side": SHORT_SIDE, "crop": None, "num_workers": 0, "cache_dir": str(cache), "augment": False,
               "image_frames": [0, 1, 2], "batch_size": 4, "validation": "none"} | arguments
    return pose_datamodule(str(root), **options)


@pytest.fixture
def decodes(monkeypatch, tmp_path):
    """Counts image decodes (cv2.imdecode, which load_rgb calls) in this process and in processes forked
    from it (DataLoader workers): each call appends a byte to a file, then runs the real decoder."""
    tally = tmp_path / "decodes"
    tally.write_bytes(b"")
    real = cv2.imdecode

    def counting(*args, **kwargs):
        with open(tally, "ab") as handle:
            handle.write(b".")
        return real(*args, **kwargs)

    monkeypatch.setattr(cv2, "imdecode", counting)
    return lambda: tally.stat().st_size


def epoch_images(loader) -> list[torch.Tensor]:
    return [batch["images"] for batch in loader]


def frames_of(root: Path, sequence: str) -> list[Path]:
    return sorted((root / "scene" / sequence).glob("*.color.png"))


# -- the cache -----------------------------------------------------------------------------
def test_cached_frames_equal_decoded_ones_bit_for_bit(dataset, tmp_path):
    paths = frames_of(dataset, "seq-01")
    cache = FrameCache(tmp_path / "frames", SHORT_SIDE)
    cache.prepare([("seq-01", paths)])
    assert cache.stats["filled"] == len(paths) and all(path in cache for path in paths)
    for path in paths:
        frame = cache.load(path)
        assert frame.dtype == torch.uint8 and frame.shape == (3, 24, 32)
        assert torch.equal(frame, load_rgb(path, SHORT_SIDE))
    assert cache.stats["hits"] == len(paths) and cache.stats["decoded"] == 0
    # One (N, 3, H, W) uint8 .npy shard beside a description of it, and no temp file.
    shard = next((tmp_path / "frames").glob("*.npy"))
    assert np.load(shard, mmap_mode="r").shape == (len(paths), 3, 24, 32)
    assert shard.with_suffix(".json").is_file() and not list((tmp_path / "frames").glob(TEMP_PREFIX + "*"))


def test_no_epoch_and_no_later_run_decodes_an_image(dataset, tmp_path, decodes):
    module = datamodule(dataset, tmp_path / "cache")
    module.setup("fit")
    frames = 16
    # The set-up decoded each training frame once, into the cache; the training statistics
    # (vipr.data.statistics) read them from it.
    assert decodes() == frames
    loader = module.train_dataloader()
    first, second = epoch_images(loader), epoch_images(loader)
    assert decodes() == frames
    expected = torch.stack([torch.stack([load_rgb(window.images[i], SHORT_SIDE) for i in range(3)])
                            for window in module.windows("train")])
    # The order is shuffled per epoch; each window's frames are the decoded ones.
    assert sorted(map(bytes, torch.cat(first).flatten(1).numpy())) == sorted(map(bytes, expected.flatten(1).numpy()))
    assert sorted(map(bytes, torch.cat(second).flatten(1).numpy())) == sorted(map(bytes, expected.flatten(1).numpy()))

    before = decodes()
    later = datamodule(dataset, tmp_path / "cache")  # another run or stage on the same cache
    later.setup("fit")
    epoch_images(later.train_dataloader())
    later.setup("test")
    epoch_images(later.test_dataloader())
    assert decodes() - before == 6  # only the test stream, new to the cache
    assert later.image_size == [24, 32]


def test_frame_cache_false_decodes_every_epoch(dataset, tmp_path, decodes):
    module = datamodule(dataset, tmp_path / "cache", frame_cache=False)
    module.setup("fit")
    loader = module.train_dataloader()
    windows = len(module.windows("train"))
    start = decodes()
    epoch_images(loader)
    assert decodes() - start == 3 * windows
    assert not (tmp_path / "cache" / "frames").exists()


def test_a_changed_image_or_short_side_gets_a_new_shard(dataset, tmp_path, decodes):
    first, second = frames_of(dataset, "seq-01"), frames_of(dataset, "seq-02")
    streams = [("seq-01", first), ("seq-02", second)]
    FrameCache(tmp_path / "frames", SHORT_SIDE).prepare(streams)
    old = load_rgb(first[3], SHORT_SIDE)

    # New bytes, with the old modification time put back (what `cp -p` or `rsync -a` do).
    stat = first[3].stat()
    textured(first[3], seed=99)
    os.utime(first[3], ns=(stat.st_atime_ns, stat.st_mtime_ns))
    start = decodes()
    cache = FrameCache(tmp_path / "frames", SHORT_SIDE)
    cache.prepare(streams)
    assert decodes() - start == len(first)  # seq-01 again, seq-02 from its shard
    fresh = load_rgb(first[3], SHORT_SIDE)
    assert torch.equal(cache.load(first[3]), fresh) and not torch.equal(fresh, old)

    start = decodes()
    smaller = FrameCache(tmp_path / "frames", 12)
    smaller.prepare(streams)
    assert decodes() - start == len(first) + len(second)
    assert smaller.load(second[0]).shape == (3, 12, 16)
    assert torch.equal(smaller.load(second[0]), load_rgb(second[0], 12))
    assert len(list((tmp_path / "frames").glob("*.npy"))) == 5  # nothing is overwritten in place


def test_stale_shards_of_a_stream_are_pruned_once_unused(dataset, tmp_path):
    first, second = frames_of(dataset, "seq-01"), frames_of(dataset, "seq-02")
    folder = tmp_path / "frames"
    FrameCache(folder, SHORT_SIDE).prepare([("seq-01", first), ("seq-02", second)])
    FrameCache(folder, 12).prepare([("seq-01", first)])
    assert len(list(folder.glob("*.npy"))) == 3  # the 24-pixel shards were used just now: kept
    old = [path for path in folder.glob("*.json") if '"short_side": 24' in path.read_text()]
    assert len(old) == 2
    for manifest in old:  # as if their run ended two hours ago
        os.utime(manifest, (manifest.stat().st_atime - 7200, manifest.stat().st_mtime - 7200))
    FrameCache(folder, 12).prepare([("seq-01", first)])
    # seq-01's 24-pixel shard is gone; seq-02 was not asked for, so its shard is nobody's to judge.
    left = sorted(json.loads(path.read_text())["decoder"]["short_side"] for path in folder.glob("*.json"))
    assert left == [12, 24] and len(list(folder.glob("*.npy"))) == 2


@pytest.mark.parametrize("damage", ["truncated", "appended", "garbage", "wrong shape"])
def test_a_damaged_shard_is_ignored_and_written_again(dataset, tmp_path, damage, decodes, caplog):
    paths = frames_of(dataset, "seq-01")
    FrameCache(tmp_path / "frames", SHORT_SIDE).prepare([("seq-01", paths)])
    shard = next((tmp_path / "frames").glob("*.npy"))
    data = shard.read_bytes()
    if damage == "truncated":
        shard.write_bytes(data[: len(data) // 2])
    elif damage == "appended":
        shard.write_bytes(data + b"\x00" * 100)
    elif damage == "garbage":
        shard.write_bytes(b"\x00" * len(data))
    else:
        np.save(shard, np.zeros((len(paths) - 1, 3, 24, 32), np.uint8))
    # What a writer killed mid-shard leaves behind: never read.
    (tmp_path / "frames" / f"{TEMP_PREFIX}{shard.name}.k1ll3d").write_bytes(data[:100])

    start = decodes()
    cache = FrameCache(tmp_path / "frames", SHORT_SIDE)
    with caplog.at_level("WARNING", logger="vipr.data.frame_cache"):
        cache.prepare([("seq-01", paths)])
    assert "discarding" in caplog.text and shard.name in caplog.text and cache.stats["discarded"] == 1
    assert decodes() - start == len(paths)
    assert shard.read_bytes() == data  # written whole again
    assert all(torch.equal(cache.load(path), load_rgb(path, SHORT_SIDE)) for path in paths)
    assert cache.clean(min_age_seconds=0) == 1 and not list((tmp_path / "frames").glob(TEMP_PREFIX + "*"))


def test_frames_of_other_sizes_and_undecodable_frames(dataset, tmp_path, caplog):
    paths = frames_of(dataset, "seq-01")
    textured(paths[5], seed=7, size=(40, 40))
    cache = FrameCache(tmp_path / "frames", SHORT_SIDE)
    with caplog.at_level("WARNING", logger="vipr.data.frame_cache"):
        cache.prepare([("seq-01", paths)])
    assert "frames of different sizes" in caplog.text and paths[5].name in caplog.text
    assert not list((tmp_path / "frames").glob("*.npy")) and not list((tmp_path / "frames").glob(TEMP_PREFIX + "*"))
    assert torch.equal(cache.load(paths[5]), load_rgb(paths[5], SHORT_SIDE)) and cache.stats["decoded"] == 1

    # A PNG whose signature and end marker pass the quick validation but whose pixels are garbage.
    others = frames_of(dataset, "seq-02")
    data = bytearray(others[2].read_bytes())
    data[8:-12] = bytes(len(data) - 20)
    others[2].write_bytes(bytes(data))
    with pytest.raises(DataError, match=f"^{others[2]}: not a decodable image"):
        FrameCache(tmp_path / "frames", SHORT_SIDE).prepare([("seq-02", others)])
    assert not list((tmp_path / "frames").glob(TEMP_PREFIX + "*"))


def test_loader_workers_read_the_cache_and_decode_nothing(dataset, tmp_path, decodes):
    # cached_workers 2: the frame cache read by worker processes, as on an accelerator.
    module = datamodule(dataset, tmp_path / "cache", num_workers=2, cached_workers=2, validation="test")
    module.setup("fit")  # two workers decode, the main process writes the shards
    assert decodes() == 16 + 6  # the training streams and the test stream, once (the statistics read the cache)
    shards = sorted((tmp_path / "cache" / "frames").glob("*.npy"))
    assert len(shards) == 3
    loader = module.val_dataloader()  # the test stream, in order, through two worker processes
    assert loader.num_workers == 2
    expected = [torch.stack([load_rgb(window.images[i], SHORT_SIDE) for i in range(3)])
                for window in module.windows("validation")]
    start = decodes()
    for _ in range(2):
        assert torch.equal(torch.cat(epoch_images(loader)), torch.stack(expected))
    assert sum(len(images) for images in epoch_images(module.train_dataloader())) == len(module.windows("train"))
    assert decodes() == start


def test_a_cached_loader_runs_in_the_training_process_on_a_cpu(dataset, tmp_path, monkeypatch):
    from lightning.pytorch import Trainer

    from vipr.core.errors import ConfigError

    module = datamodule(dataset, tmp_path / "cache", num_workers=2, validation="test")
    module.setup("fit")
    # Every frame is in the frame cache: no workers on a CPU (no trainer and no CUDA here, or a CPU trainer).
    assert module.train_dataloader().num_workers == 0 and module.val_dataloader().num_workers == 0
    module.trainer = Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False)
    assert module.train_dataloader().num_workers == 0
    module.trainer = None
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # an accelerator's loader keeps its workers
    assert module.train_dataloader().num_workers == 2
    monkeypatch.undo()
    explicit = datamodule(dataset, tmp_path / "cache", num_workers=2, cached_workers=1, validation="none")
    explicit.setup("fit")
    assert explicit.train_dataloader().num_workers == 1
    decoding = datamodule(dataset, tmp_path / "cache", num_workers=2, frame_cache=False, validation="none")
    decoding.setup("fit")
    assert decoding.train_dataloader().num_workers == 2  # frames decoded every epoch: the workers do it
    for value in (-1, "some"):
        with pytest.raises(ConfigError, match=f"dataset.cached_workers must be .* or auto, got {value!r}"):
            datamodule(dataset, tmp_path / "cache", cached_workers=value)


# -- zone features from memory -------------------------------------------------------------
def zones_module(root: Path, cache: Path, **arguments):
    from vipr.flow.settings import FlowSettings

    options = {"short_side": None, "crop": None, "num_workers": 0, "cache_dir": str(cache), "image_frames": [],
               "batch_size": 4, "validation": "none",
               "flow": FlowSettings(backend="dis", short_side=None, crop=None, options={"preset": "ultrafast"})}
    return pose_datamodule(str(root), **(options | arguments))


def epoch_zones(loader) -> dict:
    return {(sequence, int(start)): zones for batch in loader
            for sequence, start, zones in zip(batch["sequence"], batch["start"], batch["zones"])}


def test_zone_features_come_from_one_pack_once_cached(dataset, tmp_path, monkeypatch):
    first = zones_module(dataset, tmp_path / "cache")
    first.setup("fit")
    pairs = first.flow_pairs(["train"])
    assert not first.flow_cache.load_pack(pairs)  # nothing cached yet: no pack
    loader = first.train_dataloader()
    computed = epoch_zones(loader)
    assert first.flow_cache.stats["misses"] == len(pairs)
    # The second epoch reads no entry file and stats no image: this process kept what it computed
    # and each window's keys.
    read, digests = [], []
    real_read, real_digest = FlowCache._read, ImageDigestIndex.digest
    monkeypatch.setattr(FlowCache, "_read", lambda self, path, check: (read.append(path), real_read(self, path, check))[1])
    monkeypatch.setattr(ImageDigestIndex, "digest", lambda self, path: (digests.append(path), real_digest(self, path))[1])
    assert all(torch.equal(epoch_zones(loader)[key], value) for key, value in computed.items())
    assert read == [] and digests == []

    uncached = zones_module(dataset, tmp_path / "other-cache", num_workers=2)
    uncached.setup("fit")
    assert uncached.train_dataloader().num_workers == 2  # the workers compute the flow
    read.clear()  # its look for a pack

    later = zones_module(dataset, tmp_path / "cache", num_workers=2)
    later.setup("fit")
    loader = later.train_dataloader()  # every pair has an entry: the pack is written from them
    assert loader.num_workers == 0  # every pair in memory, on a CPU: no worker processes
    packs = list((tmp_path / "cache" / "flow" / "packs").glob("*.zones.npz"))
    assert len(packs) == 1 and len(read) == len(pairs)
    read.clear()
    again = epoch_zones(loader)
    assert read == [] and all(torch.equal(again[key], value) for key, value in computed.items())
    assert later.flow_cache.stats == {"hits": 3 * len(computed), "misses": 0, "corrupt": 0}

    # A later run reads the pack alone; a damaged pack is deleted and written again from the entries.
    third = zones_module(dataset, tmp_path / "cache")
    third.setup("fit")
    third.train_dataloader()
    assert read == []
    packs[0].write_bytes(packs[0].read_bytes()[:-50])
    fourth = zones_module(dataset, tmp_path / "cache")
    fourth.setup("fit")
    loader = fourth.train_dataloader()
    assert fourth.flow_cache.stats["corrupt"] == 1 and len(read) == len(pairs) and packs[0].is_file()
    read.clear()
    assert all(torch.equal(epoch_zones(loader)[key], value) for key, value in computed.items()) and read == []


def test_a_pack_whose_keys_are_not_its_name_is_refused(dataset, tmp_path):
    module = zones_module(dataset, tmp_path / "cache")
    module.setup("fit")
    cache = module.flow_cache
    pairs = module.flow_pairs(["train"])
    cache.fill(pairs, module.flow_backend)
    assert cache.load_pack(pairs)
    pack = next((tmp_path / "cache" / "flow" / "packs").glob("*.zones.npz"))
    with np.load(pack) as stored:
        keys, zones = stored["keys"].copy(), stored["zones"]
    keys[0, 0] ^= 1
    np.savez(pack, keys=keys, zones=zones)
    fresh = zones_module(dataset, tmp_path / "cache")
    fresh.setup("fit")
    assert fresh.flow_cache.load_pack(pairs) and fresh.flow_cache.stats["corrupt"] == 1
    key = fresh.flow_cache.pair_key(*pairs[0])
    np.testing.assert_array_equal(fresh.flow_cache.get(key), cache.get(key))
    with pytest.raises(ValueError, match="read-only"):
        fresh.flow_cache.get(key)[0] = 1.0
