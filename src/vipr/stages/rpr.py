"""RPR stage (paper §3.2): the LightningModule that trains :class:`RelativePoseNet` on zone features.

Targets are the relative poses of the window's three pairs, each in the first camera's frame
(docs/design.md §2): ``Δp = R_nᵀ (p_{n+1} − p_n)``, ``Δq = q_n⁻¹ ⊗ q_{n+1}``. The loss is
``α₂‖Δp̂ − Δp‖₂ + β₂‖Δq̂ − Δq/‖Δq‖‖₂`` (paper eq. 4); β₂ is the weight users grid-search.
"""

from __future__ import annotations

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable

from vipr.core.errors import ConfigError
from vipr.core.geometry import pose_loss, relative_pose
from vipr.data.settings import StageInputs
from vipr.flow.zones import ZONES, feature_size
from vipr.nets.rpr import RelativePoseNet
from vipr.stages.base import NOT_HYPERPARAMETERS, StageModule
from vipr.stages.metrics import RelativeEvaluation

STAGE = "rpr"


def window_relative_poses(positions: torch.Tensor, quaternions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Relative poses of consecutive frames: ``(B, 4, 3), (B, 4, 4)`` → ``Δp (B, 3, 3)``, ``Δq (B, 3, 4)``."""
    return relative_pose(positions[:, :-1], quaternions[:, :-1], positions[:, 1:], quaternions[:, 1:])


class RPRModule(StageModule):
    """Relative pose regression from the zone features of a window's three frame pairs.

    Args:
        hidden, layers, fc_hidden, dropout: :class:`RelativePoseNet`'s widths (paper: 3 LSTMs, 2 FC).
        zones: flow zones per side of its input (``2 · zones²`` features per pair). None: the
            dataset's ``flow.zones``, which ``vipr fit`` fills in (16 outside the CLI); a value
            that differs from the data module's is refused when training starts.
        alpha, beta: α₂, β₂ of the loss (paper: α₂ = 1; β₂ grid-searched).
        input_scale: zone features (pixels) are multiplied by this before the LSTMs, to bring
            them near unit range.
        learning_rate: the optimiser's learning rate.
        optimizer, lr_scheduler: the optimiser class and its other arguments (Adam by default),
            and an optional learning-rate scheduler.
    """

    stage = STAGE
    inputs = StageInputs(zones=True)
    cpu_threads = 1

    def __init__(
        self,
        hidden: int = 64,
        layers: int = 3,
        fc_hidden: int = 16,
        dropout: float = 0.0,
        zones: int | None = None,
        alpha: float = 1.0,
        beta: float = 10.0,
        input_scale: float = 0.1,
        learning_rate: float = 1e-3,
        optimizer: OptimizerCallable = torch.optim.Adam,
        lr_scheduler: LRSchedulerCallable | None = None,
    ):
        super().__init__(optimizer, lr_scheduler)
        self.save_hyperparameters(ignore=NOT_HYPERPARAMETERS)
        # Stored resolved, so that the checkpoint rebuilds its network without the dataset.
        self.hparams.zones = ZONES if zones is None else zones
        self.network = RelativePoseNet(input_size=feature_size(self.hparams.zones), hidden=hidden, layers=layers,
                                       fc_hidden=fc_hidden, dropout=dropout)
        self.evaluation = RelativeEvaluation()

    def setup(self, stage: str) -> None:
        super().setup(stage)
        check_zones(self, self.hparams.zones, "model.zones")

    def forward(self, zones: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 3, 2·zones²)`` zone features → ``Δp (B, 3, 3)`` metres, ``Δq (B, 3, 4)``."""
        return self.network(zones * self.hparams.input_scale)

    def _step(self, batch: dict):
        dp_hat, dq_hat = self(batch["zones"])
        dp, dq = window_relative_poses(batch["positions"], batch["quaternions"])
        loss = pose_loss(dp_hat, dq_hat, dp, dq, alpha=self.hparams.alpha, beta=self.hparams.beta) * dp.shape[1]
        return loss, dp_hat, dq_hat, dp, dq

    def training_step(self, batch: dict, batch_index: int) -> torch.Tensor:
        loss, dp_hat, _, dp, _ = self._step(batch)
        size = len(batch["sequence"])
        self.log("train/loss", loss, prog_bar=True, batch_size=size)
        self.log("train/displacement_error_m", (dp_hat - dp).norm(dim=-1).mean(), batch_size=size)
        return loss

    def _evaluate(self, batch: dict, prefix: str) -> None:
        loss, dp_hat, dq_hat, dp, dq = self._step(batch)
        self.log(f"{prefix}/loss", loss, batch_size=len(batch["sequence"]))
        # Each window's middle pair (t, t+1) once, so that every pair of a sequence counts once.
        self.evaluation.update(batch["sequence"], batch["start"] + 1, dp_hat[:, 1], dq_hat[:, 1], dp[:, 1], dq[:, 1])

    def on_validation_epoch_end(self) -> None:
        if len(self.evaluation):
            summary = self.evaluation.summary()
            self.log("val/displacement_median_m", summary["displacement_median_m"], prog_bar=True)
            self.log("val/rotation_median_deg", summary["rotation_median_deg"], prog_bar=True)

    def on_test_epoch_end(self) -> None:
        summary = self.evaluation.write(self.trainer.default_root_dir, "test", {**self.run_identity(), "method": "rpr"})
        self.log("test/displacement_median_m", summary["displacement_median_m"])
        self.log("test/rotation_median_deg", summary["rotation_median_deg"])
        for axis, value in summary["displacement_axis_median_m"].items():
            self.log(f"test/displacement_{axis}_median_m", value)


def check_zones(module, zones: int, key: str) -> None:
    """Refuse a network built for ``zones`` zones per side on data of another zone count."""
    datamodule = getattr(module.trainer, "datamodule", None) if module._trainer is not None else None
    flow = getattr(datamodule, "flow", None)
    if flow is not None and flow.zones != zones:
        raise ConfigError(f"{key} is {zones} but dataset.flow.zones is {flow.zones}: the network reads "
                          f"{feature_size(zones)} zone features per pair, the data module serves "
                          f"{feature_size(flow.zones)}")
