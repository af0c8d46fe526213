"""Training-set statistics the APR normalises with, computed once and kept beside the data.

The paper subtracts the mean image before the absolute network (§3, Fig. 2); we subtract the
per-channel mean and divide by the per-channel standard deviation of the training images (a
per-pixel mean image would not line up with random crops). Positions are regressed relative to
the training trajectory's centre and spread, so that the heads start in the right range.
The values travel in every APR checkpoint (model buffers), so a later stage or a test run never
recomputes them.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from vipr.core.images import load_rgb
from vipr.data.records import Sequence
from vipr.core.files import atomic_write_json

SAMPLE_FRAMES = 256


@dataclass(frozen=True)
class TrainingStatistics:
    """Per-channel RGB mean and std in [0, 1] units; position mean (3,) and scale (a float, m)."""

    image_mean: tuple[float, float, float]
    image_std: tuple[float, float, float]
    position_mean: tuple[float, float, float]
    position_scale: float

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, values: dict) -> "TrainingStatistics":
        return cls(
            image_mean=tuple(float(v) for v in values["image_mean"]),
            image_std=tuple(float(v) for v in values["image_std"]),
            position_mean=tuple(float(v) for v in values["position_mean"]),
            position_scale=float(values["position_scale"]),
        )


def statistics_key(sequences: list[Sequence], short_side: int | None) -> str:
    """A key over the training frames (paths, sizes, modification times) and the resize."""
    digest = hashlib.sha256(f"v1 short_side={short_side}".encode())
    for sequence in sequences:
        for path in sequence.images:
            stat = path.stat()
            digest.update(f"{path}:{stat.st_size}:{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:20]


def compute_statistics(sequences: list[Sequence], short_side: int | None,
                       load: Callable[[Path], torch.Tensor] | None = None) -> TrainingStatistics:
    """Mean and std over up to ``SAMPLE_FRAMES`` evenly spaced training images; position
    mean and scale (the largest per-axis standard deviation, at least 1 cm) over all frames.

    ``load`` gives a frame's ``(3, H, W)`` uint8 RGB at ``short_side`` (default: decode it; the
    DataModule passes its frame cache's reader, so a first run decodes each frame once)."""
    load = load or (lambda path: load_rgb(path, short_side))
    paths = [path for sequence in sequences for path in sequence.images]
    step = max(1, len(paths) // SAMPLE_FRAMES)
    total = torch.zeros(3, dtype=torch.float64)
    total_squares = torch.zeros(3, dtype=torch.float64)
    count = 0
    for path in paths[::step]:
        pixels = load(path).flatten(1).double() / 255.0
        total += pixels.sum(1)
        total_squares += (pixels * pixels).sum(1)
        count += pixels.shape[1]
    mean = total / count
    std = (total_squares / count - mean * mean).clamp_min(1e-6).sqrt()
    positions = torch.cat([sequence.positions for sequence in sequences])
    return TrainingStatistics(
        image_mean=tuple(mean.tolist()),
        image_std=tuple(std.tolist()),
        position_mean=tuple(positions.mean(0).tolist()),
        position_scale=max(float(positions.std(0).max()), 0.01) if len(positions) > 1 else 1.0,
    )


def load_or_compute_statistics(
    sequences: list[Sequence], short_side: int | None, cache_dir: Path,
    load: Callable[[Path], torch.Tensor] | None = None,
) -> TrainingStatistics:
    """:func:`compute_statistics`, cached as ``cache_dir/statistics-<key>.json``."""
    path = cache_dir / f"statistics-{statistics_key(sequences, short_side)}.json"
    if path.is_file():
        try:
            return TrainingStatistics.from_json(json.loads(path.read_text()))
        except (ValueError, KeyError, TypeError):
            pass  # a damaged cache entry is recomputed and replaced
    statistics = compute_statistics(sequences, short_side, load)
    atomic_write_json(path, statistics.to_json())
    return statistics
