"""The dataset section shared by every stage, and what a stage asks its DataModule to load.

``dataset:`` is a top-level section of every stage config (LightningCLI links it into the data
module's ``dataset`` argument), usually a file of ``configs/datasets/``::

    # configs/datasets/quickstart.yaml
    root: data/quickstart
    short_side: 48          # images resized so that the shorter side is 48 px (64×48) …
    crop: null              # … and seen whole by the APR family (an int: a square centre crop)
    flow: {backend: dis, options: {preset: medium}}
    num_workers: 2

so that a dataset's root, image sizes and flow are stated once for all its stages, and
``--dataset.root DIR`` points every stage of a run at other data.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

from vipr.data.readers import Format
from vipr.flow.settings import FlowSettings

Validation = Literal["holdout", "test", "none"]


@dataclass
class DatasetSettings:
    """A dataset and how its frames are prepared, for every stage that reads it.

    Attributes:
        root: dataset folder.
        format: ``7scenes`` (also the synthetic data), ``cambridge``, ``csv``, ``tum`` or
            ``rosbag`` (:mod:`vipr.data.rosbag`).
        scenes: scenes (sub-folders) to use; None for all.
        short_side: images are resized so that their shorter side has this length (pixels);
            None keeps the stored size.
        crop: side of the square centre crop the APR family sees (paper: 224); None: the whole
            resized frame.
        flow: the RPR's optical flow (backend, weights, preprocessing); None: the default
            backend (DIS) on whole frames.
        validation: ``holdout`` (pieces of each training sequence), ``test`` (the test split,
            as much of the PoseNet literature does) or ``none``.
        holdout_fraction: fraction of each training sequence held out with ``validation=holdout``.
        holdout_segments: the held-out frames are this many contiguous pieces spread along each
            sequence (1: its tail); see :func:`vipr.data.datamodule.split_holdout`.
        num_workers: DataLoader worker processes that decode images and compute flow (and that
            fill the frame cache in set-up).
        cached_workers: worker processes for a loader whose every item is cached (each frame in
            the frame cache, each pair's zone features in memory from a pack), where a worker
            only copies arrays: ``auto`` runs such a loader in the trainer's process when it
            trains on a CPU (the copy costs less than handing a batch between processes, and the
            training step already uses every core) and with ``num_workers`` otherwise.
        cache_dir: where statistics, flow and stage predictions are cached; default
            ``<root>/.vipr-cache``.
        frame_cache: keep the decoded, resized frames of the image stages in ``<cache_dir>/frames``
            (:mod:`vipr.data.frame_cache`), so that no epoch after the set-up decodes an image.
        validate: start-up check of every frame and pose (:mod:`vipr.data.validation`):
            ``quick`` (file signatures and end markers, pose values, frame gaps; no decoding),
            ``decode`` (also decodes every image) or ``off``.
    """

    root: str = ""
    format: Format = "7scenes"
    scenes: list[str] | None = None
    short_side: int | None = 256
    crop: int | None = 224
    flow: FlowSettings = field(default_factory=FlowSettings)
    validation: Validation = "holdout"
    holdout_fraction: float = 0.1
    holdout_segments: int = 3
    num_workers: int = 2
    cached_workers: int | Literal["auto"] = "auto"
    cache_dir: str | None = None
    frame_cache: bool = True
    validate: Literal["quick", "decode", "off"] = "quick"

    @classmethod
    def from_dict(cls, values: dict) -> "DatasetSettings":
        """From plain values (a dataset YAML file, a checkpoint's record); ``flow`` may be a dict."""
        flow = values.get("flow")
        return cls(**{**values, "flow": flow if isinstance(flow, FlowSettings) else FlowSettings(**(flow or {}))})

    def identity(self) -> dict:
        """Which data: root, format and scenes (what ``metrics.json`` records)."""
        return {"root": self.root, "format": self.format, "scenes": self.scenes}

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class StageInputs:
    """What a stage's LightningModule consumes from the frames of a window t-1, t, t+1, t+2.

    Attributes:
        image_frames: window indices whose images are loaded (the APR: 0, 1, 2; PoseNet: 1).
        zones: the zone features of the window's three frame pairs (paper §3.2).
    """

    image_frames: tuple[int, ...] = ()
    zones: bool = False
