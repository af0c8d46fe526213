"""The sample types every dataset reader yields (docs/design.md §3).

A reader turns a dataset on disk into :class:`Sequence` records, one per camera stream, with
poses already in our convention (camera-to-world, camera centre in metres, unit quaternions
(w, x, y, z) with w >= 0). :func:`make_windows` cuts them into :class:`Window` s of 4
consecutive frames (t-1, t, t+1, t+2), the unit that APR, RPR and PE train on.
Nothing here opens an image: records hold paths, so that building a dataset index is cheap.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from vipr.core.camera import Intrinsics
from vipr.core.errors import DataError

WINDOW_SIZE = 4
#: Window index of frame t (the window is t-1, t, t+1, t+2): the frame every stage reports.
CENTRE = 1


@dataclass(frozen=True, eq=False)
class Sequence:
    """One camera stream: consecutive frames of one camera, with their poses.

    Attributes:
        name: unique within a dataset, e.g. ``"warehouse/seq-03"``.
        scene: the scene (7-Scenes) or dataset folder the stream belongs to.
        camera: camera name (``"cam0"`` where a format has none).
        images: N image paths in temporal order.
        positions: ``(N, 3)`` float64 camera centres, world frame, metres.
        quaternions: ``(N, 4)`` float64 camera-to-world unit quaternions (w, x, y, z), w >= 0.
        depths: N depth paths (uint16 mm PNG) or None.
        timestamps: ``(N,)`` float64 seconds, or None.
        intrinsics: the camera's intrinsics, or None where the format does not say.
        metadata: extra per-sequence facts (e.g. from sequences.json: trajectory, effects).
    """

    name: str
    scene: str
    camera: str
    images: tuple[Path, ...]
    positions: torch.Tensor
    quaternions: torch.Tensor
    depths: tuple[Path, ...] | None = None
    timestamps: torch.Tensor | None = None
    intrinsics: Intrinsics | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.images)
        if self.positions.shape != (n, 3) or self.quaternions.shape != (n, 4):
            raise ValueError(
                f"sequence {self.name}: {n} images need positions (N, 3) and quaternions (N, 4), "
                f"got {tuple(self.positions.shape)} and {tuple(self.quaternions.shape)}"
            )
        if self.depths is not None and len(self.depths) != n:
            raise ValueError(f"sequence {self.name}: {len(self.depths)} depth paths for {n} images")

    def __len__(self) -> int:
        return len(self.images)

    def slice(self, start: int, stop: int, name: str | None = None) -> "Sequence":
        """Frames ``start … stop-1`` as a sequence of their own (e.g. a held-out tail)."""
        return Sequence(
            name=name or self.name,
            scene=self.scene,
            camera=self.camera,
            images=self.images[start:stop],
            positions=self.positions[start:stop],
            quaternions=self.quaternions[start:stop],
            depths=None if self.depths is None else self.depths[start:stop],
            timestamps=None if self.timestamps is None else self.timestamps[start:stop],
            intrinsics=self.intrinsics,
            metadata=self.metadata,
        )


@dataclass(frozen=True)
class Window:
    """``size`` consecutive frames ``start … start+size-1`` of one sequence.

    With the default size 4 these are t-1, t, t+1, t+2 (paper Fig. 2): the APR sees the first
    three, the RPR the three pairs, and the PE outputs the pose of frame t = ``start + 1``.
    """

    sequence: Sequence
    start: int
    size: int = WINDOW_SIZE

    @property
    def indices(self) -> range:
        return range(self.start, self.start + self.size)

    @property
    def images(self) -> tuple[Path, ...]:
        return self.sequence.images[self.start : self.start + self.size]

    @property
    def image_pairs(self) -> list[tuple[Path, Path]]:
        """The consecutive frame pairs (t-1, t), (t, t+1), (t+1, t+2) as image paths (the flow of each
        is one RPR input; :func:`vipr.flow.zones.window_pairs` pairs a batch's frame tensors alike)."""
        return list(zip(self.images[:-1], self.images[1:]))

    @property
    def positions(self) -> torch.Tensor:
        """``(size, 3)`` camera centres."""
        return self.sequence.positions[self.start : self.start + self.size]

    @property
    def quaternions(self) -> torch.Tensor:
        """``(size, 4)`` camera-to-world quaternions (w, x, y, z)."""
        return self.sequence.quaternions[self.start : self.start + self.size]


def make_windows(sequences: list[Sequence], size: int = WINDOW_SIZE, stride: int = 1) -> list[Window]:
    """All windows of ``size`` consecutive frames of each sequence, every ``stride`` frames.

    A window never spans two sequences (two camera streams, or two recordings).
    """
    if size < 1 or stride < 1:
        raise ValueError(f"window size and stride must be >= 1, got {size} and {stride}")
    return [
        Window(sequence, start, size)
        for sequence in sequences
        for start in range(0, len(sequence) - size + 1, stride)
    ]
