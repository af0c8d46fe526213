"""The flow cache under faults: writers SIGKILLed mid-write while others write overlapping keys, a reader
throughout; bytes replaced under an unchanged size and mtime; a changed backend setting. Never a corrupt or
stale entry served."""

from __future__ import annotations

import multiprocessing
import os
import random
import signal
import struct
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import torch
from test_flow_cache import RAW, consecutive_pairs, write_stream

from vipr.flow import DisBackend, FlowCache, flow_from_files, zone_features
from vipr.core.files import TEMP_PREFIX

from datasets import pose_datamodule


def _write_forever(root: str, paths: list[str], seed: int) -> None:
    """Write (put) entries of a random window of the pairs, again and again, until killed."""
    torch.set_num_threads(1)
    backend = DisBackend("ultrafast")
    cache = FlowCache(root, backend=backend, preprocessing=RAW)
    pairs = consecutive_pairs([Path(p) for p in paths])
    chooser = random.Random(seed)
    while True:
        start = chooser.randrange(len(pairs) - 4)
        batch = pairs[start:start + 4]
        for pair, features in zip(batch, zone_features(flow_from_files(backend, batch, RAW))):
            cache.put(cache.pair_key(*pair), features)
        cache.flush()


def test_killed_and_concurrent_writers_leave_no_corrupt_entry(tmp_path):
    paths = [str(p) for p in write_stream(tmp_path / "seq-01", frames=30)]
    pairs = consecutive_pairs([Path(p) for p in paths])
    root = str(tmp_path / "cache")
    backend = DisBackend("ultrafast")
    reader = FlowCache(root, backend=backend, preprocessing=RAW)
    keys = [reader.pair_key(*pair) for pair in pairs]
    context = multiprocessing.get_context("fork")
    chooser = random.Random(0)
    writers = [context.Process(target=_write_forever, args=(root, paths, seed)) for seed in range(3)]
    for writer in writers:
        writer.start()
    kills, reads = 0, 0
    try:
        for round_ in range(12):
            deadline = time.monotonic() + chooser.uniform(0.05, 0.4)
            while time.monotonic() < deadline:  # read while they write: whole entries or none
                for key in keys:
                    reads += reader.get(key) is not None
            victim = chooser.randrange(len(writers))
            os.kill(writers[victim].pid, signal.SIGKILL)
            writers[victim].join()
            kills += 1
            writers[victim] = context.Process(target=_write_forever, args=(root, paths, 100 + round_))
            writers[victim].start()
    finally:
        for writer in writers:
            writer.kill()
            writer.join()
    assert kills == 12 and reads > 0
    assert reader.stats["corrupt"] == 0
    # Every published entry is whole and right; leftovers of killed writers are never read.
    expected = zone_features(flow_from_files(backend, pairs, RAW)).numpy()
    check = FlowCache(root, backend=backend, preprocessing=RAW)
    entries = list(Path(root).rglob("*.zones.npy"))
    for key, features in zip(keys, expected):
        stored = check.get(key)
        if stored is not None:
            np.testing.assert_allclose(stored, features, rtol=0, atol=1e-6)
    assert check.stats["corrupt"] == 0 and len(entries) > len(keys) // 2
    leftovers = list(Path(root).rglob(TEMP_PREFIX + "*"))
    assert check.clean(min_age_seconds=0) == len(leftovers)
    assert not list(Path(root).rglob(TEMP_PREFIX + "*"))
    filled = check.zone_features_from_files(pairs, backend)
    np.testing.assert_allclose(filled.numpy(), expected, rtol=0, atol=1e-6)
    print(f"cache faults: {kills} writer kills, {len(leftovers)} temp leftovers, {len(entries)} entries checked, "
          f"{reads} concurrent reads")


def test_new_bytes_under_the_same_size_and_mtime_are_not_served_stale(tmp_path):
    stream = write_stream(tmp_path / "seq-01", frames=4)
    pairs = consecutive_pairs(stream)
    backend = DisBackend("ultrafast")
    cache = FlowCache(tmp_path / "cache", backend=backend, preprocessing=RAW)
    before = cache.zone_features_from_files(pairs, backend)
    cache.flush()
    # Replace frame 1 with other content of exactly the same size, and put its mtime back
    # (what `cp -p`, `rsync -a` or `touch -r` do).
    image = stream[1]
    stat = image.stat()
    pixels = cv2.imread(str(image))
    pixels[:, 32:] = 128  # half the frame flat: other flow, and a smaller PNG to pad to the old size
    data = same_size_png(pixels, stat.st_size)
    image.write_bytes(data)
    os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert (image.stat().st_size, image.stat().st_mtime_ns) == (stat.st_size, stat.st_mtime_ns)

    again = FlowCache(tmp_path / "cache", backend=backend, preprocessing=RAW)  # as a new process would
    after = again.zone_features_from_files(pairs, backend)
    fresh = zone_features(flow_from_files(backend, pairs, RAW))
    torch.testing.assert_close(after, fresh)
    assert not torch.equal(after[0], before[0]) and not torch.equal(after[1], before[1])
    torch.testing.assert_close(after[2], before[2])  # the pair without frame 1 is still a hit
    assert again.stats["misses"] == 2 and again.stats["hits"] == 1


def same_size_png(pixels: np.ndarray, size: int) -> bytes:
    """``pixels`` as a PNG of exactly ``size`` bytes: a tEXt chunk before IEND pads it."""
    data = cv2.imencode(".png", pixels, [cv2.IMWRITE_PNG_COMPRESSION, 9])[1].tobytes()
    padding = size - len(data) - 12  # a chunk adds length (4) + type (4) + data + crc (4)
    assert padding >= 4, "the replacement image is too large to pad"
    body = b"tEXt" + b"pad\x00" + b"x" * (padding - 4)
    chunk = struct.pack(">I", len(body) - 4) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    return data[:-12] + chunk + data[-12:]


def test_a_changed_backend_setting_never_gets_the_old_entries(synthetic_root, tmp_path):
    from vipr.flow.settings import FlowSettings

    def features(preset: str):
        datamodule = pose_datamodule(str(synthetic_root), image_frames=[], short_side=None, crop=32, batch_size=64,
                                    num_workers=0, cache_dir=str(tmp_path / "cache"), augment=False,
                                    flow=FlowSettings(backend="dis", options={"preset": preset}))
        datamodule.setup("fit")
        batch = next(iter(datamodule.val_dataloader()))
        return batch["zones"], datamodule.flow_cache.stats

    ultrafast, first = features("ultrafast")
    medium, second = features("medium")
    assert first["misses"] > 0 and second["misses"] == first["misses"] and second["hits"] == 0
    assert not torch.allclose(ultrafast, medium)
    _, third = features("ultrafast")
    assert third["misses"] == 0 and third["hits"] == first["misses"]
