"""PE stage (paper §3.3): the LightningModule that fuses the APR's and RPR's predictions.

Its batches come from :class:`~vipr.data.stage_inputs.StageInputsDataModule`: the APR's poses of
frames t-1, t, t+1 and the RPR's relative poses of the window's three pairs, computed once from
the two stage checkpoints and cached, with the remedy against copying the APR applied there.

Input per window ``(B, 3, 14)``: ``[p, q, Δp_world, Δq]`` for the frames t-1, t, t+1
(:func:`~vipr.nets.pe.pose_estimation_inputs`, paper eq. 3), standardised per channel with the
training inputs' mean and standard deviation (buffers in the checkpoint). Output: the pose of
frame t; the loss is ``α₃‖p̂−p‖₂ + β₃‖q̂−q/‖q‖‖₂`` with β₃ = 1 (paper).

``residual`` (default on), a choice the paper leaves open: the network's output is a correction
of the APR's pose at t (zero-initialised, so training starts from the APR) instead of a pose from
scratch. With the few thousand windows of a recording this converges quickly and cannot do worse
than the APR at initialisation; ``residual: false`` is the paper's absolute output.
"""

from __future__ import annotations

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import nn

from vipr.core.geometry import pose_loss, quaternion_normalize
from vipr.nets.pe import INPUT_SIZE, PoseEstimationNet, pose_estimation_inputs
from vipr.stages.base import NOT_HYPERPARAMETERS, AbsolutePoseStage
from vipr.stages.metrics import PoseEvaluation

STAGE = "pe"
# Window index of frame t (the window is t-1, t, t+1, t+2).
CENTRE = 1


class PEModule(AbsolutePoseStage):
    """Pose estimation from the APR's absolute and the RPR's relative poses.

    Args:
        hidden, layers, fc_hidden: :class:`PoseEstimationNet`'s widths (paper: 2 LSTMs, 2 FC;
            the defaults give 55,207 parameters against the paper's 55,239).
        alpha, beta: α₃ and β₃ of the loss (paper: β₃ = 1; α₃ is grid-searched).
        residual: regress a correction of the APR's pose at t (see the module docstring).
        learning_rate: the optimiser's learning rate.
        optimizer, lr_scheduler: the optimiser class and its other arguments (Adam by default),
            and an optional learning-rate scheduler.
    """

    stage = STAGE
    cpu_threads = 1

    def __init__(
        self,
        hidden: int = 64,
        layers: int = 2,
        fc_hidden: int = 20,
        alpha: float = 1.0,
        beta: float = 1.0,
        residual: bool = True,
        learning_rate: float = 1e-3,
        optimizer: OptimizerCallable = torch.optim.Adam,
        lr_scheduler: LRSchedulerCallable | None = None,
    ):
        super().__init__(optimizer, lr_scheduler)
        self.save_hyperparameters(ignore=NOT_HYPERPARAMETERS)
        self.network = PoseEstimationNet(hidden=hidden, layers=layers, fc_hidden=fc_hidden)
        if residual:
            # Start as the APR: a zero correction.
            nn.init.zeros_(self.network.head[-1].weight)
            nn.init.zeros_(self.network.head[-1].bias)
        self.register_buffer("input_mean", torch.zeros(INPUT_SIZE))
        self.register_buffer("input_std", torch.ones(INPUT_SIZE))
        self.register_buffer("position_scale", torch.ones(()))
        self.register_buffer("has_statistics", torch.zeros((), dtype=torch.bool))
        self.evaluation = PoseEvaluation()

    def estimate(self, p: torch.Tensor, q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """The pose of frame t from the stage outputs of its window.

        Args:
            p, q: the APR's poses of frames t-1, t, t+1: ``(B, 3, 3)`` metres, world; ``(B, 3, 4)``.
            dp, dq: the RPR's relative poses of (t-1,t), (t,t+1), (t+1,t+2): ``(B, 3, 3)`` metres
                in each pair's first camera frame; ``(B, 3, 4)``.

        Returns:
            ``p_t (B, 3)`` metres and ``q_t (B, 4)``, a unit quaternion (w, x, y, z).
        """
        inputs = pose_estimation_inputs(p, q, dp, dq)
        out_p, out_q = self.network((inputs - self.input_mean) / self.input_std)
        if not self.hparams.residual:
            return out_p * self.position_scale + self.input_mean[:3], quaternion_normalize(out_q)
        q_t = quaternion_normalize(q[:, CENTRE])
        return p[:, CENTRE] + out_p * self.position_scale, quaternion_normalize(q_t + out_q)

    def forward(self, p, q, dp, dq):
        return self.estimate(p, q, dp, dq)

    def set_statistics(self, predictions) -> None:
        """Standardisation of the 14 input channels from the (clean) training predictions."""
        inputs = pose_estimation_inputs(predictions.p, predictions.q, predictions.dp, predictions.dq).reshape(-1, INPUT_SIZE)
        self.input_mean.copy_(inputs.mean(dim=0))
        self.input_std.copy_(inputs.std(dim=0).clamp_min(1e-6))
        self.position_scale.fill_(float(inputs[:, :3].std(dim=0).norm().clamp_min(1e-6)))
        self.has_statistics.fill_(True)

    def on_fit_start(self) -> None:
        if not bool(self.has_statistics):
            self.set_statistics(self.trainer.datamodule.training_predictions())

    def _step(self, batch: dict):
        p_hat, q_hat = self.estimate(batch["p"], batch["q"], batch["dp"], batch["dq"])
        p, q = batch["positions"][:, CENTRE], batch["quaternions"][:, CENTRE]
        loss = pose_loss(p_hat, q_hat, p, q, alpha=self.hparams.alpha, beta=self.hparams.beta)
        return loss, p_hat, q_hat, p, q

    def _evaluate(self, batch: dict, prefix: str) -> None:
        loss, p_hat, q_hat, p, q = self._step(batch)
        self.log(f"{prefix}/loss", loss, batch_size=len(batch["sequence"]))
        self.evaluation.update(batch["sequence"], batch["start"] + CENTRE, p_hat, q_hat, p, q)

    def _inputs_settings(self) -> dict:
        datamodule = getattr(self.trainer, "datamodule", None)
        return datamodule.settings() if hasattr(datamodule, "settings") else {}

    @property
    def method(self) -> str:
        return "vipr_no_remedy" if self._inputs_settings().get("remedy") == "none" else "vipr"

    def test_extra(self) -> dict:
        datamodule = getattr(self.trainer, "datamodule", None)
        noise = getattr(datamodule, "noise", None)
        return {"remedy": self._inputs_settings().get("remedy"), "noise": noise.as_dict() if noise is not None else None}
