"""The PE's data (paper §3.3): every window's APR and RPR predictions, computed once and cached.

The PE fuses the outputs of two finished stages, named by ``apr_checkpoint`` and
``rpr_checkpoint``. :class:`StageInputsDataModule` loads both (weights-only, stage checked), runs
them once, in eval mode, over every window of the splits a command needs, and caches the results
as ``.npz`` files of plain arrays under ``<cache_dir>/pe-inputs/``, keyed by both checkpoint
files' bytes, the windows and how frames were prepared: a retrained stage or other data never
serve stale predictions, and a damaged file is recomputed. Frames are prepared exactly as each
stage was trained: image sizes and crop from the APR checkpoint, the flow from the RPR's
(:mod:`vipr.stages.checkpoints`); the dataset and its validation split come from the ``dataset``
section, which must split as the APR did. Under DDP global rank 0 computes, the other ranks wait
and read the same files.

The PE, the EKF baseline (:mod:`vipr.baselines.fusion`, on the validation windows) and the
calibrated-noise remedy read the predictions from here.

The remedy against the PE learning to copy the APR on the APR's own training images (which it
predicts better than unseen ones), the project's own (the paper has none; ``none`` is the paper's):

* ``augmented`` (default): the training windows' predictions are of randomly augmented views
  (``augmented_views`` of them, one per epoch in turn);
* ``noise``: noise calibrated on the held-out validation frames is added to the APR's training
  poses (:mod:`vipr.data.input_noise`);
* ``both``; ``none`` reproduces the trap.

A batch holds the PE's context of K frames centred on each window's frame t (``context``, set by
the PE; the paper's K = 3 is the window itself): ``p (B, K, 3)``, ``q (B, K, 4)`` (the APR's poses
of frames t-K//2 … t+K//2), ``dp (B, K, 3)``, ``dq (B, K, 4)`` (the RPR's of the pairs (j, j+1)),
``valid (B, K)`` (whether each context frame exists), the window's true ``positions (B, 4, 3)``
and ``quaternions (B, 4, 4)``, ``sequence`` and ``start``. A context beyond the window is read
from the neighbouring windows' centre predictions; frames past a sequence's ends, or past a
missing window, are marked invalid.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import Dataset

from vipr.core.errors import ConfigError
from vipr.core.files import atomic_write_bytes, canonical_json, file_sha256
from vipr.core.geometry import quaternion_to_matrix, relative_pose
from vipr.data.datamodule import PoseDataModule
from vipr.data.input_noise import InputNoise, calibrate
from vipr.data.records import Window
from vipr.data.resumable import ResumableDataLoader, ResumableSampler, trainer_progress
from vipr.data.settings import DatasetSettings
from vipr.flow.settings import FlowSettings

FORMAT_VERSION = 2
Remedy = Literal["augmented", "noise", "both", "none"]
SPLITS = {"fit": ["train", "validation"], "validate": ["validation"], "test": ["test"], "predict": ["test"]}


@dataclass
class WindowPredictions:
    """APR and RPR outputs of N windows (frames t-1, t, t+1, t+2 of one sequence).

    Attributes:
        sequences: N sequence names; ``starts``: ``(N,)`` index of each window's first frame.
        p, q: the APR's poses of frames t-1, t, t+1: ``(N, 3, 3)`` metres (world), ``(N, 3, 4)``
            (w, x, y, z, unnormalised as the APR outputs them).
        dp, dq: the RPR's relative poses of the pairs (t-1,t), (t,t+1), (t+1,t+2): ``(N, 3, 3)``
            metres in each pair's first camera frame, ``(N, 3, 4)``.
    """

    sequences: list[str]
    starts: torch.Tensor
    p: torch.Tensor
    q: torch.Tensor
    dp: torch.Tensor
    dq: torch.Tensor

    def __len__(self) -> int:
        return len(self.sequences)

    def find(self, sequence: str, start: int) -> int | None:
        """The row of window ``(sequence, start)``, None if there is none."""
        if not hasattr(self, "_rows"):
            self._rows = {(name, int(first)): row for row, (name, first) in enumerate(zip(self.sequences, self.starts))}
        return self._rows.get((sequence, int(start)))

    def row(self, sequence: str, start: int) -> int:
        """The row of window ``(sequence, start)``; an unknown window is a ConfigError."""
        row = self.find(sequence, start)
        if row is None:
            raise ConfigError(f"no cached APR/RPR prediction for window {(sequence, int(start))}")
        return row

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        np.savez(buffer, version=np.array(FORMAT_VERSION), sequences=np.array(self.sequences, dtype=str),
                 starts=self.starts.numpy(), p=self.p.numpy(), q=self.q.numpy(), dp=self.dp.numpy(),
                 dq=self.dq.numpy())
        return buffer.getvalue()

    @classmethod
    def load(cls, path: Path) -> "WindowPredictions":
        with np.load(path, allow_pickle=False) as arrays:
            if int(arrays["version"]) != FORMAT_VERSION:
                raise ValueError(f"version {int(arrays['version'])}")
            values = {name: torch.from_numpy(arrays[name].copy()) for name in ("starts", "p", "q", "dp", "dq")}
            return cls(sequences=[str(name) for name in arrays["sequences"]], **values)


def cache_key(checkpoints: list[Path], split: str, windows: list[tuple[str, int]], preparation: dict) -> str:
    """A digest over both stage checkpoints' bytes, the windows and the frames' preparation."""
    description = {
        "version": FORMAT_VERSION,
        "checkpoints": [file_sha256(path) for path in checkpoints],
        "split": split,
        "windows": hashlib.sha256(canonical_json(windows).encode()).hexdigest(),
        "preparation": preparation,
    }
    return hashlib.sha256(canonical_json(description).encode()).hexdigest()[:32]


@torch.no_grad()
def compute_window_predictions(apr, rpr, loader, augmentation, device: torch.device, *, augment: bool = False,
                               progress: bool = True, description: str = "PE inputs") -> WindowPredictions:
    """Run the APR and RPR (eval mode) over every batch of ``loader``.

    Args:
        apr, rpr: the stage LightningModules (:class:`~vipr.stages.apr.APRModule`, ``RPRModule``).
        loader: batches of images of t-1, t, t+1 and zone features (a :class:`PoseDataModule`'s).
        augmentation: that DataModule's :class:`~vipr.data.augmentation.WindowAugmentation`.
        augment: random crops and colour jitter (as in training) instead of centre crops.
    """
    from tqdm import tqdm

    apr.eval().to(device)
    rpr.eval().to(device)
    parts: dict[str, list] = {name: [] for name in ("sequences", "starts", "p", "q", "dp", "dq")}
    # An APR without a temporal model sees each frame on its own: a frame shared by three
    # windows goes through the encoder once (each head's pose of it kept), not three times.
    frames: dict[tuple[str, int], tuple[torch.Tensor, torch.Tensor]] | None = {} if apr.per_frame else None
    for batch in tqdm(loader, desc=description, unit="batch", disable=not progress, leave=False):
        if frames is None:
            p, q = apr(augmentation(batch["images"].to(device), train=augment))
        else:
            p, q = _per_frame_poses(apr, batch, augmentation, device, augment, frames)
        dp, dq = rpr(batch["zones"].to(device))
        parts["sequences"].extend(batch["sequence"])
        parts["starts"].append(batch["start"].long())
        for name, value in (("p", p), ("q", q), ("dp", dp), ("dq", dq)):
            parts[name].append(value.float().cpu())
    return WindowPredictions(sequences=parts["sequences"],
                             **{name: torch.cat(parts[name]) for name in ("starts", "p", "q", "dp", "dq")})


def _per_frame_poses(apr, batch: dict, augmentation, device: torch.device, augment: bool,
                     frames: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The APR's poses ``(B, 3, 3)``, ``(B, 3, 4)`` of a batch of windows, each new frame encoded once.

    ``frames`` maps (sequence, frame index) to every head's pose of that frame; head k answers for
    window frame k. With ``augment`` each frame gets its own random augmentation.
    """
    images = batch["images"]
    keys = [[(name, int(start) + k) for k in range(images.shape[1])] for name, start in zip(batch["sequence"],
                                                                                              batch["start"])]
    new = {}
    for row, window in enumerate(keys):
        for k, key in enumerate(window):
            if key not in frames and key not in new:
                new[key] = images[row, k]
    if new:
        stacked = augmentation(torch.stack(list(new.values()))[:, None].to(device), train=augment)[:, 0]
        p_heads, q_heads = apr.head_poses(stacked)
        frames.update({key: (p_heads[i], q_heads[i]) for i, key in enumerate(new)})
    p = torch.stack([torch.stack([frames[key][0][k] for k, key in enumerate(window)]) for window in keys])
    q = torch.stack([torch.stack([frames[key][1][k] for k, key in enumerate(window)]) for window in keys])
    return p, q


def load_or_compute(path: Path, compute: Callable[[], WindowPredictions]) -> WindowPredictions:
    """The cached predictions at ``path``, or ``compute()`` published there atomically.

    A damaged file (truncated, another format) is recomputed and replaced.
    """
    if path.is_file():
        try:
            return WindowPredictions.load(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            path.unlink(missing_ok=True)
    predictions = compute()
    atomic_write_bytes(path, predictions.to_bytes())
    return predictions


def context_rows(predictions: WindowPredictions, frames: int) -> torch.Tensor:
    """For each row, the rows of the windows centred on the K = ``frames`` context frames.

    Returns ``(N, K)`` row indices, -1 where the context frame has no window or lies beyond a
    missing one (the context is one unbroken run of frames around the centre).
    """
    half = frames // 2
    rows = torch.full((len(predictions), frames), -1, dtype=torch.long)
    for row, (name, start) in enumerate(zip(predictions.sequences, predictions.starts.tolist())):
        rows[row, half] = row
        for direction in (-1, 1):
            for offset in range(1, half + 1):
                neighbour = predictions.find(name, start + direction * offset)
                if neighbour is None:
                    break
                rows[row, half + direction * offset] = neighbour
    return rows


def gather_context(predictions: WindowPredictions, rows: torch.Tensor) -> dict[str, torch.Tensor]:
    """The centre predictions of the windows ``rows (*, K)`` (-1: missing), with ``valid (*, K)``."""
    valid = rows >= 0
    index = rows.clamp_min(0)
    return {"p": predictions.p[index, 1], "q": predictions.q[index, 1], "dp": predictions.dp[index, 1],
            "dq": predictions.dq[index, 1], "valid": valid.float()}


def pe_inputs(predictions: WindowPredictions, rows, context_table: torch.Tensor | None) -> dict[str, torch.Tensor]:
    """The PE's inputs of the windows ``rows`` (an index or a tensor of them): with no
    ``context_table`` the windows' own three frames, else the context gathered through the table
    (:func:`context_rows`)."""
    if context_table is not None:
        return gather_context(predictions, context_table[rows])
    p = predictions.p[rows]
    return {"p": p, "q": predictions.q[rows], "dp": predictions.dp[rows], "dq": predictions.dq[rows],
            "valid": torch.ones(p.shape[:-1])}


def consecutive_runs(starts: list[int]) -> list[list[int]]:
    """Indices into ``starts`` (sorted) grouped into runs of consecutive values."""
    runs: list[list[int]] = []
    for index, start in enumerate(starts):
        if runs and start == starts[runs[-1][-1]] + 1:
            runs[-1].append(index)
        else:
            runs.append([index])
    return runs


class WindowPredictionsDataset(Dataset):
    """The windows of a split with their predictions: the clean view, or the training epoch's view.

    ``context`` frames per item (odd): 3 is the window's own frames, more are gathered from the
    neighbouring windows (:func:`context_rows`).
    """

    def __init__(self, windows: list[Window], views: list[WindowPredictions], view_of: Callable[[], int],
                 context: int = 3):
        self.windows, self.views, self.view_of, self.context = windows, views, view_of, context
        self.rows = [context_rows(view, context) for view in views] if context != 3 else None

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index: int) -> dict:
        window = self.windows[index]
        number = self.view_of()
        view = self.views[number]
        row = view.row(window.sequence.name, window.start)
        inputs = pe_inputs(view, row, None if self.rows is None else self.rows[number])
        return {**inputs, "positions": window.positions.float(), "quaternions": window.quaternions.float(),
                "sequence": window.sequence.name, "start": window.start}


class StageInputsDataModule(LightningDataModule):
    """The APR's and RPR's predictions of every window, for the PE (see the module docstring).

    Args:
        dataset: the dataset section; its ``validation`` split must be the APR's.
        apr_checkpoint, rpr_checkpoint: the stage checkpoints (``runs/<name>/checkpoints/last.ckpt``).
        batch_size: windows per PE batch.
        remedy: ``augmented``, ``noise``, ``both`` or ``none``.
        augmented_views: augmented views of the training windows with ``augmented``/``both``.
        noise_scale: multiplies the calibrated noise with ``noise``/``both`` (1: as measured).
        prediction_batch_size: windows per batch when running the APR and RPR.
    """

    def __init__(self, dataset: DatasetSettings, apr_checkpoint: str, rpr_checkpoint: str, batch_size: int = 32,
                 remedy: Remedy = "augmented", augmented_views: int = 2, noise_scale: float = 1.0,
                 prediction_batch_size: int = 64):
        super().__init__()
        if not dataset.root:
            raise ConfigError("dataset.root is not set: give --dataset.root DIR or a dataset section "
                              "(dataset: configs/datasets/<name>.yaml)")
        self.dataset = dataset
        self.apr_checkpoint, self.rpr_checkpoint = Path(apr_checkpoint).expanduser(), Path(rpr_checkpoint).expanduser()
        self.batch_size = batch_size
        self.remedy = remedy
        self.augmented_views = augmented_views
        self.noise_scale = noise_scale
        self.prediction_batch_size = prediction_batch_size
        self.device: torch.device | None = None  # default: the trainer's, else the CPU
        self.predictions: dict[str, list[WindowPredictions]] = {}
        self.windows: dict[str, list[Window]] = {}
        self.noise = InputNoise.none()
        self.noise_generator = torch.Generator().manual_seed(0)
        self._frames: PoseDataModule | None = None
        self.context = 3  # frames per PE input, set by the PE (use_context)

    def use_context(self, frames: int) -> None:
        """Serve ``frames`` (odd, ≥ 3) context frames per window (the PE's ``context``)."""
        if frames < 3 or frames % 2 != 1:
            raise ConfigError(f"model.context must be an odd number of frames ≥ 3, got {frames}")
        self.context = frames

    def dataset_identity(self) -> dict:
        return self.dataset.identity()

    # -- the stages and their frames ---------------------------------------------------------
    def stage_settings(self) -> tuple[dict, dict]:
        """How the APR and the RPR prepared their inputs (read from their checkpoints)."""
        from vipr.stages.checkpoints import data_settings, read_stage_checkpoint

        found = []
        for stage, path in (("apr", self.apr_checkpoint), ("rpr", self.rpr_checkpoint)):
            key = f"data.{stage}_checkpoint"
            checkpoint = read_stage_checkpoint(path, stage, key=key)
            frames = checkpoint.get("hyper_parameters", {}).get("frames", 3)
            found.append({**data_settings(checkpoint, key=key, path=path), "frames": frames})
        return found[0], found[1]

    def frames(self) -> PoseDataModule:
        """The images-and-flow DataModule over this dataset, prepared as the two stages were trained."""
        if self._frames is not None:
            return self._frames
        apr, rpr = self.stage_settings()
        split = (self.dataset.validation, self.dataset.holdout_fraction, self.dataset.holdout_segments)
        trained = (apr["validation"], apr["holdout_fraction"], apr.get("holdout_segments", 1))
        if split != trained:
            # The remedy and the EKF's noise need frames the APR never trained on.
            raise ConfigError("dataset.validation/holdout_fraction/holdout_segments are {}/{}/{} but the APR at "
                              "{} was trained with {}/{}/{}; use the same split".format(*split, self.apr_checkpoint,
                                                                                       *trained))
        if rpr.get("flow") is None:
            raise ConfigError(f"data.rpr_checkpoint {self.rpr_checkpoint}: a stage trained without zone features")
        if apr.get("frames", 3) != 3:
            raise ConfigError(f"data.apr_checkpoint {self.apr_checkpoint}: a {apr['frames']}-frame model; "
                              "the PE needs the 3-frame APR (model.frames: 3)")
        settings = DatasetSettings(**{**self.dataset.to_dict(), "short_side": apr["short_side"], "crop": apr["crop"],
                                      "flow": FlowSettings(**rpr["flow"])})
        self._frames = PoseDataModule(settings, batch_size=self.prediction_batch_size, augment=False,
                                      crop_scale=tuple(apr["crop_scale"]), crop_shift=apr["crop_shift"],
                                      color_jitter=apr["color_jitter"], lighting=apr.get("lighting", False),
                                      image_frames=[0, 1, 2], zones=True)
        return self._frames

    def _device(self) -> torch.device:
        if self.device is not None:
            return torch.device(self.device)
        return self.trainer.strategy.root_device if self.trainer is not None else torch.device("cpu")

    def _views(self, split: str) -> list[tuple[bool, int]]:
        views = [(False, 0)]
        if split == "train" and self.remedy in ("augmented", "both"):
            views += [(True, view) for view in range(self.augmented_views)]
        return views

    def _compute(self, splits: list[str]) -> None:
        from vipr.stages.apr import APRModule
        from vipr.stages.checkpoints import load_stage
        from vipr.stages.rpr import RPRModule

        frames = self.frames()
        for stage in sorted({"test" if split == "test" else "fit" for split in splits}):
            frames.setup(stage)
        stages: list = []
        folder = frames.cache_dir / "pe-inputs"
        for split in splits:
            self.windows[split] = frames.windows(split)
            keys = [(window.sequence.name, window.start) for window in self.windows[split]]
            if not keys:
                continue

            def compute(augment: bool, view: int, split: str = split):
                if not stages:
                    stages.extend([load_stage(self.apr_checkpoint, APRModule, key="data.apr_checkpoint",
                                              map_location=self._device()),
                                   load_stage(self.rpr_checkpoint, RPRModule, key="data.rpr_checkpoint",
                                              map_location=self._device())])
                device = self._device()
                # Reproducible views: kornia draws its parameters from torch's global generator, so
                # it is seeded for the view, and restored afterwards. Left at the view's seed, the
                # stage would train on other random numbers (dropout, its stretches) in the run that
                # computes the views than in every later run, which reads them from the cache.
                with torch.random.fork_rng(devices=[device] if device.type == "cuda" else [], enabled=augment):
                    if augment:
                        torch.manual_seed(1000 + view)
                    return compute_window_predictions(*stages, frames._loader(split, shuffle=False),
                                                      frames.augmentation, device, augment=augment,
                                                      description=f"PE inputs {split}{f' view {view}' if augment else ''}")

            self.predictions[split] = []
            for augment, view in self._views(split):
                preparation = {**frames.settings(), "augment": augment, "view": view}
                path = folder / f"{cache_key([self.apr_checkpoint, self.rpr_checkpoint], split, keys, preparation)}.npz"
                self.predictions[split].append(load_or_compute(path, lambda a=augment, v=view: compute(a, v)))

    def setup(self, stage: str) -> None:
        splits = [split for split in SPLITS.get(stage, ["test"]) if split not in self.predictions]
        trainer = self.trainer
        distributed = trainer is not None and trainer.world_size > 1
        # Under DDP the predictions are computed once, on global rank 0; the other ranks wait and
        # then read the same cached files.
        if distributed and not trainer.is_global_zero:
            trainer.strategy.barrier("vipr-pe-inputs")
        self._compute(splits)
        if distributed and trainer.is_global_zero:
            trainer.strategy.barrier("vipr-pe-inputs")
        if stage == "fit" and self.remedy in ("noise", "both") and not self.noise.is_set():
            self.noise = self._calibrated_noise()

    # -- what the PE, the EKF and the remedy read ---------------------------------------------
    def training_predictions(self) -> WindowPredictions:
        """The clean predictions of the training windows."""
        return self.predictions["train"][0]

    def training_contexts(self) -> dict[str, torch.Tensor]:
        """The clean training windows' PE inputs, stacked as in a batch (the PE standardises with them)."""
        predictions = self.training_predictions()
        table = context_rows(predictions, self.context) if self.context != 3 else None
        return pe_inputs(predictions, slice(None), table)

    def paired(self, split: str) -> tuple[WindowPredictions, list[Window]]:
        """The clean predictions of ``split`` and each row's window (its truth)."""
        predictions = self.predictions.get(split, [None])[0]
        if predictions is None:
            raise ConfigError(f"no APR/RPR predictions for the {split} split (its windows are empty)")
        windows = {(window.sequence.name, window.start): window for window in self.windows[split]}
        return predictions, [windows[(name, int(start))] for name, start in zip(predictions.sequences, predictions.starts)]

    def _calibrated_noise(self) -> InputNoise:
        if "validation" not in self.predictions:
            raise ConfigError("data.remedy noise calibrates on the held-out validation frames: set "
                              "dataset.validation: holdout, or data.remedy: augmented|none")

        def apr_and_truth(split: str):
            predictions, windows = self.paired(split)
            p = torch.stack([window.positions[:3] for window in windows]).float()
            q = torch.stack([window.quaternions[:3] for window in windows]).float()
            return predictions.p, predictions.q, p, q

        return calibrate(apr_and_truth("train"), apr_and_truth("validation")).scaled(self.noise_scale)

    def validation_residuals(self) -> tuple[list, list]:
        """Per run of consecutive validation windows: APR (centre frame) and RPR (middle pair) with the truth,
        as :func:`vipr.core.noise.noise_from_residuals` takes them (the EKF's and the online PE's error model)."""
        predictions, windows = self.paired("validation")
        by_sequence: dict[str, list[int]] = {}
        for row, name in enumerate(predictions.sequences):
            by_sequence.setdefault(name, []).append(row)
        absolute, relative = [], []
        for rows in by_sequence.values():
            rows.sort(key=lambda row: int(predictions.starts[row]))
            for run in consecutive_runs([int(predictions.starts[row]) for row in rows]):
                index = torch.tensor([rows[i] for i in run])
                positions = torch.stack([windows[row].positions for row in index.tolist()]).double()
                quaternions = torch.stack([windows[row].quaternions for row in index.tolist()]).double()
                absolute.append((predictions.p[index, 1], quaternion_to_matrix(predictions.q[index, 1].double()),
                                 positions[:, 1], quaternion_to_matrix(quaternions[:, 1])))
                dp, dq = relative_pose(positions[:, 1], quaternions[:, 1], positions[:, 2], quaternions[:, 2])
                relative.append((predictions.dp[index, 1], quaternion_to_matrix(predictions.dq[index, 1].double()),
                                 dp, quaternion_to_matrix(dq)))
        return absolute, relative

    # -- loaders -----------------------------------------------------------------------------
    def _loader(self, split: str, shuffle: bool):
        views = self.predictions.get(split)
        if not views:
            raise ConfigError(f"no APR/RPR predictions for the {split} split (its windows are empty)")
        windows = self.windows[split]

        def view_of() -> int:
            # The augmented views (views[1:]) replace the clean one in training, one per epoch.
            if not shuffle or len(views) == 1:
                return 0
            return 1 + (self.trainer.current_epoch if self.trainer is not None else 0) % (len(views) - 1)

        dataset = WindowPredictionsDataset(windows, views, view_of, self.context)
        sampler = None
        if shuffle and (self.trainer is None or self.trainer.world_size == 1):
            # Same order in a resumed run, also mid-epoch (vipr.data.resumable).
            sampler = ResumableSampler(len(dataset), self.batch_size, torch.initial_seed(),
                                       lambda: trainer_progress(self.trainer))
        # In memory: no workers.
        return ResumableDataLoader(dataset, batch_size=self.batch_size, sampler=sampler,
                                   shuffle=shuffle and sampler is None, num_workers=0)

    def train_dataloader(self):
        return self._loader("train", shuffle=True)

    def val_dataloader(self):
        return self._loader("validation", shuffle=False) if self.predictions.get("validation") else []

    def test_dataloader(self):
        return self._loader("test", shuffle=False)

    def predict_dataloader(self):
        return self._loader("test", shuffle=False)

    def on_after_batch_transfer(self, batch: dict, dataloader_idx: int) -> dict:
        if self.trainer is not None and self.trainer.training and self.noise.is_set():
            batch["p"], batch["q"] = self.noise.apply(batch["p"], batch["q"], self.noise_generator)
        return batch

    # -- checkpoint --------------------------------------------------------------------------
    def settings(self) -> dict:
        """What the PE's inputs were (recorded in its checkpoint: streaming inference finds the stages here)."""
        return {"dataset": self.dataset_identity(), "apr_checkpoint": str(self.apr_checkpoint),
                "rpr_checkpoint": str(self.rpr_checkpoint), "remedy": self.remedy,
                "validation": self.dataset.validation, "holdout_fraction": self.dataset.holdout_fraction,
                "holdout_segments": self.dataset.holdout_segments}

    def state_dict(self) -> dict:
        # The noise (as calibrated at the first fit) and its generator: a resumed run adds the
        # noise the uninterrupted run would have added.
        return {"noise": self.noise.to_state(), "noise_generator": self.noise_generator.get_state()}

    def load_state_dict(self, state_dict: dict) -> None:
        if "noise" in state_dict:
            self.noise = InputNoise.from_state(state_dict["noise"])
        if "noise_generator" in state_dict:
            self.noise_generator.set_state(state_dict["noise_generator"])
