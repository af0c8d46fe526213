"""The DataModule the image and flow stages train from: windows of 4 frames of one camera stream.

The dataset, its image sizes and its flow come from the ``dataset`` section
(:class:`~vipr.data.settings.DatasetSettings`, shared by every stage of a dataset); what is
loaded comes from the stage: its LightningModule's ``inputs``
(:class:`~vipr.data.settings.StageInputs`: which frames' images, whether zone features). Frames are
decoded and resized once, in :meth:`PoseDataModule.setup`, into the frame cache
(:mod:`vipr.data.frame_cache`, memory-mapped uint8 per camera stream; ``dataset.frame_cache:
false`` decodes in the workers every epoch instead); workers copy them out of it (uint8, so the
host-to-device copy is small; on a CPU trainer the training process itself, see
:meth:`PoseDataModule.loader_workers`); cropping, colour jitter and the conversion to float run on the
device in :meth:`PoseDataModule.on_after_batch_transfer` (kornia), with the same random parameters
for the frames of a sample, drawn anew every epoch.

A batch is a dict:

* ``images``: ``(B, F, 3, crop, crop)`` float in [0, 1] after the hook (F = len(image_frames));
* ``positions`` ``(B, 4, 3)`` and ``quaternions`` ``(B, 4, 4)``: the window's poses, float32,
  camera-to-world, (w, x, y, z);
* ``sequence``: B sequence names; ``start``: ``(B,)`` index of the window's first frame;
* ``zones`` ``(B, 3, 512)`` for a stage that uses them: the zone features of the pairs
  (t-1,t), (t,t+1), (t+1,t+2), from the flow cache (paper §3.2; docs/design.md, "Flow cache").

The flow cache is filled during the first epoch: a CPU backend (DIS) runs in the workers on the
pairs the cache lacks (under DDP, each rank computes its share of them in :meth:`setup` instead,
so that no pair is computed twice); a network backend (FlowNet2-S, RAFT) fills it in
:meth:`setup` on the trainer's device, in batches (under DDP on global rank 0 only, the other
ranks wait). Before that, :meth:`setup` makes sure the image index knows every frame's digest and
persists it, so that from then on (the second epoch, a resumed run, another stage) a window's zone
features come from ``os.stat`` and the entry: no image is opened or decoded. Each process keeps
the entries it has read in memory, and once every pair of a loader's windows has an entry, the
loader's zone features are read from one consolidated file
(:meth:`~vipr.flow.cache.FlowCache.load_pack`) into memory before its workers start.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from vipr.core.errors import ConfigError, DataError
from vipr.data.augmentation import WindowAugmentation
from vipr.data.frame_cache import FrameCache
from vipr.core.images import load_rgb
from vipr.data.records import WINDOW_SIZE, Sequence, Window, make_windows
from vipr.data.resumable import (ResumableDataLoader, ResumableSampler, leave_stop_signals_to_the_trainer,
                                 trainer_progress)
from vipr.data.settings import DatasetSettings, StageInputs
from vipr.data.statistics import TrainingStatistics, load_or_compute_statistics
from vipr.data.validation import read_validated
from vipr.flow.backend import FlowBackend
from vipr.flow.cache import FlowCache


class WindowDataset(Dataset):
    """Windows with the images of ``image_frames`` (indices into the window): from ``frame_cache``
    where it holds them, else decoded."""

    def __init__(self, windows: list[Window], image_frames: list[int], short_side: int | None,
                 flow_cache: FlowCache | None = None, flow_backend: FlowBackend | None = None,
                 frame_cache: FrameCache | None = None):
        self.windows = windows
        self.image_frames = image_frames
        self.short_side = short_side
        self.flow_cache = flow_cache
        self.flow_backend = flow_backend
        self.frame_cache = frame_cache
        # Per window, its pairs' flow-cache keys, derived (images stat'ed) once when the loader is
        # made (PoseDataModule._loader): every epoch then finds a window's zone features in memory
        # by them without touching a file. An image replaced during a fit is seen by the next fit.
        self.pair_keys: list[list[str]] | None = None

    def image(self, path: Path) -> torch.Tensor:
        """``(3, H, W)`` uint8 RGB of a frame, resized to ``short_side``."""
        if self.frame_cache is not None:
            return self.frame_cache.load(path)
        return load_rgb(path, self.short_side)

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index: int) -> dict:
        window = self.windows[index]
        item = {
            "positions": window.positions.float(),
            "quaternions": window.quaternions.float(),
            "sequence": window.sequence.name,
            "start": window.start,
        }
        if self.image_frames:
            item["images"] = torch.stack([self.image(window.images[i]) for i in self.image_frames])
        if self.flow_cache is not None:
            item["zones"] = self.zones(index, window)
        return item

    def zones(self, index: int, window: Window) -> torch.Tensor:
        """``(3, 2·Z²)`` zone features of the window's pairs, computed where the cache lacks them."""
        keys = self.pair_keys[index] if self.pair_keys is not None else None
        if keys is not None:
            kept = self.flow_cache.kept(keys)
            if kept is not None:
                return kept
        return self.flow_cache.zone_features_from_files(window.image_pairs, self.flow_backend, keys=keys)


def missing_data_hint(root: Path) -> str:
    """What to do about a dataset folder that is not there: the synthetic preset named like it, if any."""
    from vipr.synth.presets import PRESETS

    preset = root.name
    if preset in PRESETS:
        return f"generate it with `vipr synth --preset {preset} --out {root}`, or point --dataset.root at your data"
    return (f"point --dataset.root at your data, or generate synthetic data with `vipr synth --preset NAME --out "
            f"{root}` (presets: {', '.join(PRESETS)})")


def split_holdout(sequences: list[Sequence], fraction: float, segments: int = 1
                  ) -> tuple[list[Sequence], list[Sequence]]:
    """Hold out ``fraction`` of each training sequence for validation, as ``segments`` spread pieces.

    Contiguous pieces rather than random frames: neighbouring frames are nearly identical, so
    randomly held-out frames would measure memorisation, not generalisation. Piece i of k ends
    at frame ``(i+1)·n/k``, so the held-out frames sample the whole recording (its start, middle
    and end, every lighting and place along it) instead of only its tail; k drops until each
    piece holds at least one window. One segment is the tail. With several, each piece is a
    sequence of its own, named ``<sequence>[start:stop]``.
    """
    train, validation = [], []
    for sequence in sequences:
        n = len(sequence)
        held = int(round(n * fraction))
        pieces = max(1, min(segments, held // WINDOW_SIZE))
        length = held // pieces
        ends = [(i + 1) * n // pieces for i in range(pieces)]
        held_out = [(end - length, end) for end in ends]
        kept, previous = [], 0
        for start, stop in held_out:
            kept.append((previous, start))
            previous = stop
        kept = [(start, stop) for start, stop in kept if stop - start >= WINDOW_SIZE]
        if length < WINDOW_SIZE or not kept:
            train.append(sequence)
            continue

        def piece(start: int, stop: int, count: int) -> Sequence:
            return sequence.slice(start, stop, None if count == 1 else f"{sequence.name}[{start}:{stop}]")

        train.extend(piece(start, stop, len(kept)) for start, stop in kept)
        validation.extend(piece(start, stop, len(held_out)) for start, stop in held_out)
    return train, validation


class PoseDataModule(LightningDataModule):
    """Windows of 4 consecutive frames from a dataset in any supported format.

    Args:
        dataset: the dataset section (root, format, sizes, flow, validation split, workers).
        batch_size: windows per batch.
        stride: frames between the starts of consecutive training windows.
        augment: random crop jitter and colour jitter during training (else centre crops).
        crop_scale: random zoom range before the centre crop in training (1: the evaluation
            crop's field of view; see :mod:`vipr.data.augmentation`).
        crop_shift: largest random shift of the training crop, as a fraction of the image size.
        color_jitter: strength of brightness, contrast and saturation jitter.
        lighting: also imitate other light in training: colour temperature, a lighting gradient,
            sensor noise (:class:`~vipr.data.augmentation.WindowAugmentation`).
        image_frames: window indices (0-3) whose images to load; None: what the stage asks for
            (its ``inputs``). Give it where no stage is attached (tools, tests).
        zones: whether to load zone features; None: what the stage asks for.
    """

    def __init__(
        self,
        dataset: DatasetSettings,
        batch_size: int = 16,
        stride: int = 1,
        augment: bool = True,
        crop_scale: tuple[float, float] = (1.0, 1.1),
        crop_shift: float = 0.03,
        color_jitter: float = 0.3,
        lighting: bool = False,
        image_frames: list[int] | None = None,
        zones: bool | None = None,
    ):
        super().__init__()
        if not dataset.root:
            raise ConfigError("dataset.root is not set: give --dataset.root DIR or a dataset section "
                              "(dataset: configs/datasets/<name>.yaml)")
        if image_frames is not None and any(not 0 <= index < WINDOW_SIZE for index in image_frames):
            raise ConfigError(f"data.image_frames must be indices 0-{WINDOW_SIZE - 1}, got {image_frames}")
        if dataset.short_side is not None and dataset.crop is not None and dataset.short_side < dataset.crop:
            raise ConfigError(f"dataset.short_side ({dataset.short_side}) must be at least dataset.crop ({dataset.crop})")
        if isinstance(dataset.num_workers, bool) or not isinstance(dataset.num_workers, int) or dataset.num_workers < 0:
            raise ConfigError(f"dataset.num_workers must be a number of worker processes (0 or more), "
                              f"got {dataset.num_workers!r}")
        cached_workers = dataset.cached_workers
        if cached_workers != "auto" and (isinstance(cached_workers, bool) or not isinstance(cached_workers, int)
                                         or cached_workers < 0):
            raise ConfigError(f"dataset.cached_workers must be a number of worker processes (0 or more) or auto, "
                              f"got {cached_workers!r}")
        if not 0.0 <= dataset.holdout_fraction < 1.0:
            raise ConfigError(f"dataset.holdout_fraction must be in [0, 1), got {dataset.holdout_fraction}")
        self.dataset = dataset
        self.root = Path(dataset.root).expanduser()
        self.format = dataset.format
        self.scenes = dataset.scenes
        self.short_side = dataset.short_side
        self.crop = dataset.crop
        self.flow = dataset.flow
        self.validation = dataset.validation
        self.holdout_fraction = dataset.holdout_fraction
        self.holdout_segments = dataset.holdout_segments
        self.num_workers = dataset.num_workers
        self.cached_workers = dataset.cached_workers
        self.validate = dataset.validate
        self.cache_dir = Path(dataset.cache_dir).expanduser() if dataset.cache_dir else self.root / ".vipr-cache"
        self.batch_size = batch_size
        self.stride = stride
        self.augment = augment
        self.crop_scale = tuple(crop_scale)
        self.crop_shift = crop_shift
        self.color_jitter = color_jitter
        self.lighting = lighting
        self.image_size: list[int] | None = None  # (H, W) of the encoder's input, once read
        # The image frames and zones the config asked for (None: whatever the stage consumes).
        self.asked_for = (None if image_frames is None else tuple(image_frames), zones)
        self.image_frames = list(image_frames) if image_frames is not None else [0, 1, 2]
        self.zones = bool(zones)
        self.augmentation = WindowAugmentation(
            dataset.crop, scale=tuple(crop_scale), shift=crop_shift, brightness=color_jitter, contrast=color_jitter,
            saturation=color_jitter, hue=min(color_jitter, 0.1) / 5, lighting=lighting,
        )
        self.statistics: TrainingStatistics | None = None
        self.sequences: dict[str, list[Sequence]] = {}
        self.flow_backend: FlowBackend | None = None
        self.flow_cache: FlowCache | None = None
        self.frame_cache: FrameCache | None = None

    def dataset_identity(self) -> dict:
        return self.dataset.identity()

    def _resolve_inputs(self) -> None:
        """Load what the attached stage consumes (its ``inputs``), or what was asked for explicitly."""
        module = getattr(self.trainer, "lightning_module", None) if self.trainer is not None else None
        inputs: StageInputs | None = getattr(module, "inputs", None)
        frames, zones = self.asked_for
        if inputs is None:
            return
        if frames is not None and tuple(frames) != tuple(inputs.image_frames):
            raise ConfigError(f"data.image_frames is {list(frames)} but the {module.stage} stage uses the images "
                              f"of {list(inputs.image_frames)}; leave data.image_frames out")
        self.image_frames, self.zones = list(inputs.image_frames), bool(inputs.zones)

    # -- reading ---------------------------------------------------------------------------
    def _read(self, split: Literal["train", "test"]) -> list[Sequence]:
        if not self.root.is_dir():
            raise DataError(f"dataset.root {self.root}: no such folder ({missing_data_hint(self.root)})")
        return read_validated(self.root, self.format, split, self.scenes, self.validate, self.cache_dir)

    def setup(self, stage: str) -> None:
        self._resolve_inputs()
        if stage in ("fit", "validate") and "train" not in self.sequences:
            recorded = train = self._read("train")
            if self.validation == "holdout":
                train, validation = split_holdout(train, self.holdout_fraction, self.holdout_segments)
            elif self.validation == "test":
                validation = self._read("test")
                recorded = recorded + validation
            else:
                validation = []
            self.sequences["train"], self.sequences["validation"] = train, validation
            # Whole recordings, not the held-out pieces: a shard then serves any split of them.
            # Before the statistics, which then read the frames from the cache.
            self._prepare_frames(recorded)
            if self.statistics is None and self.image_frames:
                self.statistics = self._statistics(train)
            self._read_image_size(train)
            self._prepare_flow(["train", "validation"])
        if stage in ("test", "predict") and "test" not in self.sequences:
            self.sequences["test"] = self._read("test")
            self._prepare_frames(self.sequences["test"])
            if self.statistics is None and self.image_frames:
                # Test runs normally take statistics from the checkpoint (model buffers); these
                # are for models that have none.
                self.statistics = self._statistics(self._read("train"))
            self._prepare_flow(["test"])

    def _read_image_size(self, sequences: list[Sequence]) -> None:
        """The encoder input's ``(H, W)``: the crop, or the first frame resized (one image read)."""
        if self.image_size is None and self.image_frames and sequences:
            height, width = self._dataset().image(sequences[0].images[0]).shape[-2:]
            self.image_size = [self.crop, self.crop] if self.crop is not None else [height, width]

    def _dataset(self, windows: list[Window] | None = None) -> WindowDataset:
        return WindowDataset(windows or [], self.image_frames, self.short_side,
                             self.flow_cache if self.zones else None, self.flow_backend, self.frame_cache)

    def _prepare_frames(self, sequences: list[Sequence]) -> None:
        """Decode every frame of ``sequences`` into the frame cache that lacks it, before any worker starts."""
        if not (self.image_frames and self.dataset.frame_cache and sequences):
            return
        if self.frame_cache is None:
            self.frame_cache = FrameCache(self.cache_dir / "frames", self.short_side)
        streams = [(sequence.name, sequence.images) for sequence in sequences]
        trainer = self.trainer
        if trainer is not None and trainer.world_size > 1:
            # Each rank writes the shards of its share of the streams; then every rank checks
            # and maps all of them (and writes any a rank could not).
            self.frame_cache.prepare(streams[trainer.global_rank::trainer.world_size], self.num_workers,
                                     progress=trainer.is_global_zero)
            trainer.strategy.barrier("vipr-frame-cache")
        self.frame_cache.prepare(streams, self.num_workers, progress=trainer is None or trainer.is_global_zero)

    def _prepare_flow(self, splits: list[str]) -> None:
        """Index every frame's digest (and, for network backends, fill the cache) before any worker starts."""
        if not self.zones:
            return
        if self.flow_cache is None:
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            self.flow_backend = self.flow.build_backend()
            self.flow_cache = self.flow.build_cache(self.cache_dir / "flow", self.flow_backend)
            # Every process (main, each worker) keeps the entries it reads: later epochs then
            # read a pair's file at most once per worker.
            self.flow_cache.keep_in_memory = True
        trainer = self.trainer
        distributed = trainer is not None and trainer.world_size > 1
        first = trainer is None or trainer.is_global_zero
        # Under DDP global rank 0 hashes the images first; the other ranks then find its rows
        # in the index instead of hashing every image once per rank.
        if first:
            self._index_digests(splits)
        if distributed:
            trainer.strategy.barrier("vipr-image-index")
        if not first:
            self._index_digests(splits)
        if self.flow_backend.device_policy == "input":
            # A network backend computes on the trainer's device. Under DDP only global rank 0
            # fills the cache; the other ranks wait and then read the same entries.
            if first:
                self.fill_flow_cache(splits, device=self._device())
        elif distributed:
            # A CPU backend (DIS) normally fills the cache in the workers during epoch 1. Under
            # DDP neighbouring windows, which share two of their three pairs, land on different
            # ranks, so both would compute those pairs: instead each rank computes its share of
            # the pairs here, before the first batch, and every pair is computed once.
            self.fill_flow_cache(splits, shard=(trainer.global_rank, trainer.world_size), progress=first)
        if distributed:
            trainer.strategy.barrier("vipr-flow-cache")

    def _index_digests(self, splits: list[str]) -> None:
        for split in splits:
            for sequence in self.sequences.get(split, []):
                for path in sequence.images:
                    self.flow_cache.index.digest(path)
        self.flow_cache.flush()

    def _device(self) -> torch.device:
        trainer = self.trainer
        return trainer.strategy.root_device if trainer is not None else torch.device("cpu")

    def flow_pairs(self, splits: list[str]) -> list[tuple[Path, Path]]:
        """Every consecutive frame pair of the splits' sequences, each once."""
        pairs = {}
        for split in splits:
            for sequence in self.sequences.get(split, []):
                for pair in zip(sequence.images[:-1], sequence.images[1:]):
                    pairs[pair] = None
        return list(pairs)

    def fill_flow_cache(self, splits: list[str], device: torch.device | str = "cpu", progress: bool = True,
                        shard: tuple[int, int] = (0, 1)) -> dict:
        """Compute every missing pair of ``splits`` (``vipr cache-flow``); returns the cache counters.

        ``shard=(rank, count)`` computes only every ``count``-th pair from the ``rank``-th on.
        """
        from tqdm import tqdm

        rank, count = shard
        pairs = self.flow_pairs(splits)[rank::count]
        with tqdm(total=len(pairs), desc="flow cache", unit="pair", disable=not progress) as bar:
            def advance(done: int) -> None:
                bar.update(done - bar.n)

            return self.flow_cache.fill(pairs, self.flow_backend, batch_size=self.flow.batch_size, device=device,
                                        progress=advance)

    def _statistics(self, sequences: list[Sequence]) -> TrainingStatistics:
        try:
            self.cache_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise DataError(f"dataset.cache_dir {self.cache_dir}: cannot create it ({error.strerror}); "
                            "set --dataset.cache_dir to a writable folder") from None
        return load_or_compute_statistics(sequences, self.short_side, self.cache_dir, load=self._dataset().image)

    # -- loaders ---------------------------------------------------------------------------
    def windows(self, split: str) -> list[Window]:
        stride = self.stride if split == "train" else 1
        return make_windows(self.sequences.get(split, []), WINDOW_SIZE, stride)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        dataset = self._dataset(self.windows(split))
        cached = True
        if dataset.flow_cache is not None:
            pairs = [window.image_pairs for window in dataset.windows]
            # Overlapping windows share pairs: each pair's key once.
            keys = {pair: None for window in pairs for pair in window}
            keys = {pair: dataset.flow_cache.pair_key(*pair) for pair in keys}
            dataset.pair_keys = [[keys[pair] for pair in window] for window in pairs]
            # Once every pair is cached, their zone features go to the workers in memory
            # (inherited or pickled with the dataset), read from one file.
            cached = dataset.flow_cache.load_pack(list(keys), list(keys.values()))
        if self.image_frames:
            cached = cached and self.frame_cache is not None and all(
                window.images[i] in self.frame_cache for window in dataset.windows for i in self.image_frames)
        workers = self.loader_workers(cached)
        trainer = self.trainer
        if shuffle and (trainer is None or trainer.world_size == 1):
            # Same order in a resumed run, also after a mid-epoch checkpoint (vipr.data.resumable);
            # under DDP Lightning's DistributedSampler shuffles instead.
            sampler = ResumableSampler(len(dataset), self.batch_size, torch.initial_seed(),
                                       lambda: trainer_progress(self.trainer))
            shuffle = False
        else:
            sampler = None
        return ResumableDataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=shuffle,
            sampler=sampler,
            # Its own generator: creating an iterator mid-epoch (a resumed run) then draws nothing
            # from the global random state that augmentation and dropout use.
            generator=torch.Generator().manual_seed(torch.initial_seed() % 2**63),
            num_workers=workers,
            worker_init_fn=leave_stop_signals_to_the_trainer,
            persistent_workers=workers > 0,
            pin_memory=torch.cuda.is_available(),
            # Every window every epoch: a dropped last batch would leave its pairs out of the
            # first epoch's flow cache, and a later epoch would then open their images.
            drop_last=False,
        )

    def loader_workers(self, cached: bool) -> int:
        """Worker processes of a loader: ``dataset.cached_workers`` when its every item is cached
        (``auto``: none when training on a CPU, see :class:`~vipr.data.settings.DatasetSettings`),
        else ``dataset.num_workers``."""
        if not cached:
            return self.num_workers
        if self.cached_workers != "auto":
            return self.cached_workers
        trainer = self.trainer
        on_cpu = trainer.strategy.root_device.type == "cpu" if trainer is not None else not torch.cuda.is_available()
        return 0 if on_cpu else self.num_workers

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader | list:
        return self._loader("validation", shuffle=False) if self.sequences.get("validation") else []

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    # -- on the device ---------------------------------------------------------------------
    def on_after_batch_transfer(self, batch: dict, dataloader_idx: int) -> dict:
        if "images" in batch:
            train = self.augment and self.trainer is not None and self.trainer.training
            batch["images"] = self.augmentation(batch["images"], train=train)
        return batch

    # -- checkpoint ------------------------------------------------------------------------
    def settings(self) -> dict:
        """What a stage's inputs depend on, as plain values: stored in every stage checkpoint so
        that a later stage (PE, E2E, streaming inference) prepares frames exactly as training did."""
        return {
            "dataset": self.dataset_identity(),
            "cache_dir": str(self.cache_dir),
            "image_frames": list(self.image_frames),
            "short_side": self.short_side,
            "crop": self.crop,
            "image_size": self.image_size,
            "crop_scale": list(self.crop_scale),
            "crop_shift": self.crop_shift,
            "color_jitter": self.color_jitter,
            "lighting": self.lighting,
            "validation": self.validation,
            "holdout_fraction": self.holdout_fraction,
            "holdout_segments": self.holdout_segments,
            "flow": dataclasses.asdict(self.flow) if self.zones else None,
        }

    def state_dict(self) -> dict:
        state = {}
        if self.statistics is not None:
            state["statistics"] = self.statistics.to_json()
        return state

    def load_state_dict(self, state_dict: dict) -> None:
        if "statistics" in state_dict:
            self.statistics = TrainingStatistics.from_json(state_dict["statistics"])
