"""The online PE's data: each camera stream's APR poses and RPR steps as one track, frame by frame.

The APR's and RPR's predictions come from :class:`~vipr.stages.pe_inputs.StageInputsDataModule`
(the same cached ``pe-inputs`` files as the paper's PE and the EKF). A window starting at s gives
frame f = s + 1 (its centre) the APR's pose of that frame alone and the RPR's relative pose of the
pair (f, f+1) (the RPR's LSTM is causal, so this needs frames up to f+1 only). A **track** is a
run of consecutive centre frames of one stream (a held-out piece cuts a training stream into
several); step n of a track reads the APR's pose of frame n and the RPR's pair (n-1, n).

Training (:class:`TrackDataModule`) draws stretches of ``stretch`` consecutive frames from the
training tracks, a fixed number per epoch, each a function of (seed, epoch, index) so that a
resumed run sees the same ones. Against the trap of training on the APR's own training images,
where it is far better than on a new path (docs/design.md §1):

* the APR poses of a stretch are those of an augmented view (``remedy: augmented``), and
* with probability ``synthetic_fraction`` (default: all) they are replaced by the truth plus a
  slowly varying error drawn from the APR's error model measured on the held-out validation
  frames, each stretch's sizes and correlation time scaled by a random factor
  (:func:`synthetic_apr_errors`, the project's own remedy): the APR's errors on frames it never
  trained on, not on its own training images, are what the fusion meets on a new path;
* and then their RPR steps get a mean error of their own, drawn per stretch from how much the
  RPR's mean error changes from one held-out piece to the next (:func:`synthetic_rpr_bias`): on a
  new path the RPR's bias is not the one the error model removed, and the filter does not know it.

Validation and test serve whole tracks, one per batch, in order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.utils.data import Dataset

from vipr.core.errors import ConfigError
from vipr.core.geometry import (
    quaternion_exp,
    quaternion_hemisphere,
    quaternion_multiply,
    quaternion_normalize,
)
from vipr.core.noise import NoiseModel, noise_from_residuals
from vipr.data.records import CENTRE, Window
from vipr.data.resumable import ResumableDataLoader, ResumableSampler, trainer_progress
from vipr.stages.pe_inputs import (
    StageInputsDataModule,
    WindowPredictions,
    consecutive_runs,
)

IDENTITY = (1.0, 0.0, 0.0, 0.0)


@dataclass
class Track:
    """T consecutive frames of one stream.

    Attributes:
        sequence: the stream's name; ``frames (T,)`` frame indices.
        z_p, z_q: the APR's poses ``(T, 3)`` metres (world), ``(T, 4)``.
        dp, dq: the RPR's relative pose frame n-1 → n ``(T, 3)`` (camera n-1's frame), ``(T, 4)``;
            row 0 is the identity (no step into a track's first frame).
        positions, quaternions: the true poses ``(T, 3)``, ``(T, 4)``.
    """

    sequence: str
    frames: torch.Tensor
    z_p: torch.Tensor
    z_q: torch.Tensor
    dp: torch.Tensor
    dq: torch.Tensor
    positions: torch.Tensor
    quaternions: torch.Tensor

    def __len__(self) -> int:
        return len(self.frames)

    def slice(self, start: int, stop: int) -> Track:
        values = {name: getattr(self, name)[start:stop] for name in
                  ("frames", "z_p", "z_q", "dp", "dq", "positions", "quaternions")}
        values["dp"], values["dq"] = values["dp"].clone(), values["dq"].clone()
        values["dp"][0] = 0.0
        values["dq"][0] = torch.tensor(IDENTITY)
        return Track(self.sequence, **values)

    def as_item(self) -> dict:
        return {"sequence": self.sequence, "frames": self.frames, "z_p": self.z_p, "z_q": self.z_q, "dp": self.dp,
                "dq": self.dq, "positions": self.positions, "quaternions": self.quaternions}


def make_tracks(predictions: WindowPredictions, windows: list[Window]) -> list[Track]:
    """The tracks of a split: its windows' centre frames, one track per run of consecutive windows.

    Args:
        predictions: the split's APR and RPR outputs (rows in any order).
        windows: each row's window (:meth:`StageInputsDataModule.paired`), for the truth.
    """
    by_sequence: dict[str, list[int]] = {}
    for row, name in enumerate(predictions.sequences):
        by_sequence.setdefault(name, []).append(row)
    tracks = []
    for name in sorted(by_sequence):
        rows = sorted(by_sequence[name], key=lambda row: int(predictions.starts[row]))
        for indices in consecutive_runs([int(predictions.starts[row]) for row in rows]):
            run = [rows[i] for i in indices]
            index = torch.tensor(run)
            dp = torch.zeros(len(run), 3)
            dq = torch.tensor(IDENTITY).repeat(len(run), 1)
            # Step into frame n: the pair (n-1, n), the centre pair of the previous window.
            dp[1:], dq[1:] = predictions.dp[index[:-1], CENTRE], predictions.dq[index[:-1], CENTRE]
            tracks.append(Track(
                sequence=name, frames=predictions.starts[index] + CENTRE,
                z_p=predictions.p[index, CENTRE].float(), z_q=quaternion_normalize(predictions.q[index, CENTRE].float()),
                dp=dp, dq=quaternion_normalize(dq),
                positions=torch.stack([windows[row].positions[CENTRE] for row in run]).float(),
                quaternions=torch.stack([windows[row].quaternions[CENTRE] for row in run]).float()))
    return tracks


def synthetic_apr_errors(positions: torch.Tensor, quaternions: torch.Tensor, generator: torch.Generator,
                         noise: NoiseModel | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The true poses ``(T, 3)``, ``(T, 4)`` plus an APR-like error: slowly varying, of random size.

    With ``noise`` (the APR's errors measured on held-out frames) the sizes (the position's per
    world axis), correlation and white share are the measured ones, each size and the correlation
    time scaled by a factor drawn log-uniformly in [1/2, 2] per stretch; without, a position
    deviation in [0.1, 3] m and a rotation deviation in [1°, 20°] with a correlation time of 5 to
    100 frames. Either way an AR(1) process plus a white part, and with probability 1/2 the sizes
    change once at a random frame (an APR right in one place and lost in the next). Rotation
    errors are world-frame rotation vectors applied on the left.
    """
    steps = len(positions)

    def uniform(low: float, high: float) -> float:
        return low + (high - low) * float(torch.rand((), generator=generator))

    def log_uniform(low: float, high: float) -> float:
        return math.exp(uniform(math.log(low), math.log(high)))

    if noise is None:
        axes = torch.ones(3)
        sizes = lambda: (log_uniform(0.1, 3.0), math.radians(log_uniform(1.0, 20.0)))
        time_constant, white = log_uniform(5.0, 100.0), uniform(0.0, 0.5)
    else:
        # Sizes are of the 3-vector (√3 σ for σ per component); the measured σ differ by axis.
        axes = torch.tensor(noise.absolute_position_std, dtype=positions.dtype) * math.sqrt(3.0)
        rotation_std = math.sqrt(3.0) * noise.absolute_rotation_std
        sizes = lambda: (log_uniform(0.5, 2.0), rotation_std * log_uniform(0.5, 2.0))
        phi = min(max(noise.position_correlation, 0.5), 0.999)
        time_constant = -1.0 / math.log(phi) * log_uniform(0.5, 2.0)
        white = 1.0 - noise.position_correlated_fraction
    scale = torch.empty(steps, 2)
    change = int(uniform(0, steps)) if uniform(0, 1) < 0.5 else steps
    for first, last in ((0, change), (change, steps)):
        scale[first:last, 0], scale[first:last, 1] = sizes()
    phi = math.exp(-1.0 / time_constant)
    noise_draws = torch.randn(steps, 6, generator=generator)
    correlated = torch.empty(steps, 6)
    correlated[0] = noise_draws[0]
    innovation = math.sqrt(1.0 - phi * phi)
    for index in range(1, steps):
        correlated[index] = phi * correlated[index - 1] + innovation * noise_draws[index]
    error = (math.sqrt(1.0 - white) * correlated + math.sqrt(white) * torch.randn(steps, 6, generator=generator))
    error[:, :3] *= scale[:, :1] * axes / math.sqrt(3.0)
    error[:, 3:] *= scale[:, 1:] / math.sqrt(3.0)
    z_q = quaternion_hemisphere(quaternion_normalize(quaternion_multiply(quaternion_exp(error[:, 3:]), quaternions)))
    return positions + error[:, :3], z_q


def synthetic_rpr_bias(dp: torch.Tensor, dq: torch.Tensor, generator: torch.Generator, noise: NoiseModel
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """The RPR's steps ``(T, 3)``, ``(T, 4)`` with a mean error of their own, as on a new path: one
    draw per stretch from a normal of the spread of the held-out pieces' means
    (``noise.relative_*_bias_spread``), added to every Δp and applied on the right of every Δq
    (the error convention of :mod:`vipr.core.noise`)."""
    spread = torch.tensor([*noise.relative_position_bias_spread, *noise.relative_rotation_bias_spread],
                          dtype=dp.dtype)
    bias = spread * torch.randn(6, generator=generator).to(dp.dtype)
    turned = quaternion_multiply(dq, quaternion_exp(bias[3:]).expand_as(dq))
    return dp + bias[:3], quaternion_normalize(turned)


class StretchDataset(Dataset):
    """``size`` random stretches of ``length`` frames a training epoch (see the module docstring);
    ``length`` is cut to the longest training track's where every track is shorter."""

    def __init__(self, views: list[list[Track]], size: int, length: int, synthetic_fraction: float, seed: int,
                 epoch_of, noise: NoiseModel | None = None):
        longest = max((len(track) for track in views[0]), default=0)
        if longest < 2:
            raise ConfigError(f"the training split has no two consecutive windows (longest track: {longest} frames)")
        length = min(length, longest)
        eligible = [[track for track in tracks if len(track) >= length] for tracks in views]
        self.views, self.size, self.length = eligible, size, length
        self.synthetic_fraction, self.seed, self.epoch_of, self.noise = synthetic_fraction, seed, epoch_of, noise
        self.weights = [torch.tensor([len(track) - length + 1 for track in tracks], dtype=torch.float64)
                        for tracks in eligible]

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, index: int) -> dict:
        generator = torch.Generator().manual_seed(((self.seed * 1_000_003 + self.epoch_of()) * 100_003 + index)
                                                  % (2 ** 63))
        view = int(torch.randint(len(self.views), (), generator=generator))
        track_index = int(torch.multinomial(self.weights[view], 1, generator=generator))
        track = self.views[view][track_index]
        start = int(torch.randint(len(track) - self.length + 1, (), generator=generator))
        stretch = track.slice(start, start + self.length)
        if float(torch.rand((), generator=generator)) < self.synthetic_fraction:
            stretch.z_p, stretch.z_q = synthetic_apr_errors(stretch.positions, stretch.quaternions, generator, self.noise)
            if self.noise is not None:
                stretch.dp, stretch.dq = synthetic_rpr_bias(stretch.dp, stretch.dq, generator, self.noise)
        return stretch.as_item()


class TrackDataset(Dataset):
    """Whole tracks, one item each."""

    def __init__(self, tracks: list[Track]):
        self.tracks = tracks

    def __len__(self) -> int:
        return len(self.tracks)

    def __getitem__(self, index: int) -> dict:
        return self.tracks[index].as_item()


class TrackDataModule(StageInputsDataModule):
    """The APR's and RPR's predictions as tracks, for the online PE (see the module docstring).

    Args (besides :class:`StageInputsDataModule`'s; ``batch_size`` is stretches per batch):
        stretch: frames per training stretch.
        stretches_per_epoch: training stretches an epoch.
        synthetic_fraction: the share of stretches whose APR poses are replaced by the truth
            plus a synthetic APR error (0 to 1).
    """

    def __init__(self, *args, stretch: int = 96, stretches_per_epoch: int = 128, synthetic_fraction: float = 1.0,
                 **kwargs):
        super().__init__(*args, **kwargs)
        if stretch < 2:
            raise ConfigError(f"data.stretch must be at least 2 frames, got {stretch}")
        if stretches_per_epoch < 1:
            raise ConfigError(f"data.stretches_per_epoch must be at least 1, got {stretches_per_epoch}")
        if not 0.0 <= synthetic_fraction <= 1.0:
            raise ConfigError(f"data.synthetic_fraction must be between 0 and 1, got {synthetic_fraction}")
        self.stretch, self.stretches_per_epoch, self.synthetic_fraction = stretch, stretches_per_epoch, synthetic_fraction
        self.tracks: dict[str, list[list[Track]]] = {}
        self._noise: NoiseModel | None = None

    def setup(self, stage: str) -> None:
        super().setup(stage)
        for split, views in self.predictions.items():
            if split not in self.tracks:
                windows = {(window.sequence.name, window.start): window for window in self.windows[split]}
                self.tracks[split] = [make_tracks(view, [windows[(name, int(start))] for name, start in
                                                         zip(view.sequences, view.starts)]) for view in views]

    def training_tracks(self) -> list[Track]:
        """The clean training tracks (the stage scales its inputs with them)."""
        return self.tracks["train"][0]

    def validation_tracks(self) -> list[Track]:
        return self.tracks.get("validation", [[]])[0]

    def noise_model(self) -> NoiseModel:
        """The APR's and RPR's errors on the held-out validation windows (the EKF's model): the
        online PE starts as its filter, and the synthetic APR errors follow it."""
        if self._noise is None:
            if not self.validation_tracks():
                raise ConfigError("the online PE measures the APR's and RPR's errors on held-out frames: set "
                                  "dataset.validation: holdout (with holdout_fraction > 0)")
            self._noise = noise_from_residuals(*self.validation_residuals(),
                                               source=f"validation windows (holdout) of {self.apr_checkpoint} and "
                                                      f"{self.rpr_checkpoint}")
        return self._noise

    def _track_loader(self, split: str):
        views = self.tracks.get(split)
        if not views or not views[0]:
            raise ConfigError(f"no APR/RPR predictions for the {split} split (its windows are empty)")
        return ResumableDataLoader(TrackDataset(views[0]), batch_size=1, shuffle=False, num_workers=0,
                                   collate_fn=_single)

    def train_dataloader(self):
        views = self.tracks.get("train")
        if not views or not views[0]:
            raise ConfigError("no APR/RPR predictions for the train split (its windows are empty)")
        # The augmented views replace the clean one in training, as for the paper's PE.
        training = views[1:] if len(views) > 1 else views
        epoch_of = lambda: self.trainer.current_epoch if self.trainer is not None else 0
        dataset = StretchDataset(training, self.stretches_per_epoch, self.stretch, self.synthetic_fraction,
                                 torch.initial_seed(), epoch_of, self.noise_model())
        sampler = None
        if self.trainer is None or self.trainer.world_size == 1:
            sampler = ResumableSampler(len(dataset), self.batch_size, torch.initial_seed(),
                                       lambda: trainer_progress(self.trainer))
        return ResumableDataLoader(dataset, batch_size=self.batch_size, sampler=sampler,
                                   shuffle=sampler is None, num_workers=0)

    def val_dataloader(self):
        return self._track_loader("validation") if self.tracks.get("validation", [[]])[0] else []

    def test_dataloader(self):
        return self._track_loader("test")

    def predict_dataloader(self):
        return self._track_loader("test")

    def settings(self) -> dict:
        return {**super().settings(), "stretch": self.stretch, "stretches_per_epoch": self.stretches_per_epoch,
                "synthetic_fraction": self.synthetic_fraction}


def _single(items: list[dict]) -> dict:
    """A batch of one whole track: tensors get a batch dimension of 1."""
    (item,) = items
    return {key: value[None] if isinstance(value, torch.Tensor) else [value] for key, value in item.items()}
