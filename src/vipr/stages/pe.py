"""PE stage (paper §3.3): the LightningModule that fuses the APR's and RPR's predictions.

Its batches come from :class:`~vipr.stages.pe_inputs.StageInputsDataModule`: for a context of
``context`` frames centred on frame t (the paper: t-1, t, t+1) the APR's poses and the RPR's
relative poses of each frame's pair, computed once from the two stage checkpoints and cached,
with the remedy against copying the APR applied there.

Two input encodings (:mod:`vipr.nets.pe`):

* ``absolute`` (the paper, 3 frames): ``[p, q, Δp_world, Δq]`` per frame, paper eq. 3.
  ``residual`` (default on), a choice the paper leaves open: the output is a correction of the
  APR's pose at t (zero-initialised, so training starts from the APR) instead of a pose from
  scratch; ``residual: false`` is the paper's absolute output.
* ``relative``: each context frame's vote for the pose of t relative to the APR's, always a
  correction of the APR's pose at t (a translation and a rotation vector, zero-initialised).
  Without absolute positions in its inputs the network cannot learn corrections tied to places
  of the training map, which do not carry over to a new path (docs/design.md §1).

Inputs are scaled per channel with the clean training inputs' statistics (buffers in the
checkpoint). Output: the pose of frame t; the loss is ``α₃‖p̂−p‖₂ + β₃‖q̂−q/‖q‖‖₂`` with β₃ = 1
(paper).
"""

from __future__ import annotations

from typing import Literal

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import nn

from vipr.core.errors import ConfigError
from vipr.core.geometry import pose_loss, quaternion_multiply, quaternion_normalize
from vipr.data.records import CENTRE
from vipr.nets.pe import (
    INPUT_SIZES,
    PoseEstimationNet,
    pose_estimation_inputs,
    relative_pose_votes,
)
from vipr.stages.base import NOT_HYPERPARAMETERS, AbsolutePoseStage
from vipr.stages.metrics import PoseEvaluation

STAGE = "pe"


class PEModule(AbsolutePoseStage):
    """Pose estimation from the APR's absolute and the RPR's relative poses.

    Args:
        hidden, layers, fc_hidden: :class:`PoseEstimationNet`'s widths (paper: 2 LSTMs, 2 FC;
            the defaults give 55,207 parameters against the paper's 55,239).
        alpha, beta: α₃ and β₃ of the loss (paper: β₃ = 1; α₃ is grid-searched).
        residual: with ``absolute`` inputs, regress a correction of the APR's pose at t.
        inputs: ``absolute`` (the paper) or ``relative`` (see the module docstring).
        context: frames of context centred on t, odd (paper: 3); more needs ``relative``.
        method: the name this run's results carry in metrics.json and the report (default: see
            :attr:`method`).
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
        inputs: Literal["absolute", "relative"] = "absolute",
        context: int = 3,
        method: str | None = None,
        learning_rate: float = 1e-3,
        optimizer: OptimizerCallable = torch.optim.Adam,
        lr_scheduler: LRSchedulerCallable | None = None,
    ):
        super().__init__(optimizer, lr_scheduler)
        if context < 3 or context % 2 != 1:
            raise ConfigError(f"model.context must be an odd number of frames ≥ 3, got {context}")
        if inputs == "absolute" and context != 3:
            raise ConfigError(f"model.context {context} needs model.inputs: relative (the paper's absolute "
                              "inputs are the three frames t-1, t, t+1)")
        self.save_hyperparameters(ignore=NOT_HYPERPARAMETERS)
        relative = inputs == "relative"
        self.network = PoseEstimationNet(input_size=INPUT_SIZES[inputs], hidden=hidden, layers=layers,
                                         fc_hidden=fc_hidden, outputs=3 if relative else 4, bidirectional=relative)
        if residual or relative:
            # Start as the APR: a zero correction.
            nn.init.zeros_(self.network.head[-1].weight)
            nn.init.zeros_(self.network.head[-1].bias)
        self.register_buffer("input_mean", torch.zeros(INPUT_SIZES[inputs]))
        self.register_buffer("input_std", torch.ones(INPUT_SIZES[inputs]))
        self.register_buffer("position_scale", torch.ones(()))
        if relative:
            self.register_buffer("rotation_scale", torch.ones(()))
        self.register_buffer("has_statistics", torch.zeros((), dtype=torch.bool))
        self.evaluation = PoseEvaluation()

    def encode(self, p, q, dp, dq, valid=None) -> torch.Tensor:
        """The network's unscaled inputs ``(B, K, channels)`` for the chosen encoding."""
        if self.hparams.inputs == "relative":
            return relative_pose_votes(p, q, dp, dq, valid)
        return pose_estimation_inputs(p, q, dp, dq)

    def estimate(self, p: torch.Tensor, q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor,
                 valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The pose of frame t from the stage outputs of its context.

        Args:
            p, q: the APR's poses of the K context frames (t at K // 2): ``(B, K, 3)`` metres,
                world; ``(B, K, 4)``.
            dp, dq: the RPR's relative pose of each context frame's pair (j, j+1): ``(B, K, 3)``
                metres in camera j's frame; ``(B, K, 4)``.
            valid: ``(B, K)`` which context frames exist (default: all).

        Returns:
            ``p_t (B, 3)`` metres and ``q_t (B, 4)``, a unit quaternion (w, x, y, z).
        """
        if p.dim() == 3 and p.shape[1] != self.hparams.context:
            raise ValueError(f"this PE reads {self.hparams.context} context frames, got {p.shape[1]}")
        centre = p.shape[1] // 2
        out_p, out_q = self.network((self.encode(p, q, dp, dq, valid) - self.input_mean) / self.input_std)
        q_t = quaternion_normalize(q[:, centre])
        if self.hparams.inputs == "relative":
            # A small rotation exp(ω) ≈ [1, ω/2], applied in the camera frame of t.
            half_angle = out_q * self.rotation_scale / 2.0
            rotation = torch.cat([torch.ones_like(half_angle[..., :1]), half_angle], dim=-1)
            return (p[:, centre] + out_p * self.position_scale,
                    quaternion_normalize(quaternion_multiply(q_t, rotation)))
        if not self.hparams.residual:
            return out_p * self.position_scale + self.input_mean[:3], quaternion_normalize(out_q)
        return p[:, centre] + out_p * self.position_scale, quaternion_normalize(q_t + out_q)

    def forward(self, p, q, dp, dq, valid=None):
        return self.estimate(p, q, dp, dq, valid)

    def set_statistics(self, contexts: dict) -> None:
        """Input scaling and output scales from the (clean) training inputs ``{p, q, dp, dq, valid}``."""
        inputs = self.encode(contexts["p"], contexts["q"], contexts["dp"], contexts["dq"], contexts["valid"])
        present = inputs[contexts["valid"] > 0]
        if self.hparams.inputs == "relative":
            # Scaled only: a zero vote (the centre, a missing frame) stays zero.
            self.input_std.copy_(present.std(dim=0).clamp_min(1e-6))
            self.input_std[-1] = 1.0
            self.position_scale.fill_(float(present[:, :3].std(dim=0).norm().clamp_min(1e-6)))
            self.rotation_scale.fill_(float(present[:, 3:6].std(dim=0).norm().clamp_min(1e-6)))
        else:
            self.input_mean.copy_(present.mean(dim=0))
            self.input_std.copy_(present.std(dim=0).clamp_min(1e-6))
            self.position_scale.fill_(float(present[:, :3].std(dim=0).norm().clamp_min(1e-6)))
        self.has_statistics.fill_(True)

    def setup(self, stage: str) -> None:
        super().setup(stage)
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if hasattr(datamodule, "use_context"):
            datamodule.use_context(self.hparams.context)

    def on_fit_start(self) -> None:
        if not bool(self.has_statistics):
            self.set_statistics(self.trainer.datamodule.training_contexts())

    def _step(self, batch: dict):
        p_hat, q_hat = self.estimate(batch["p"], batch["q"], batch["dp"], batch["dq"], batch.get("valid"))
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
        """The report's key (:mod:`vipr.methods`): ``vipr_paper`` for the paper's PE (absolute
        inputs, absolute output, no remedy), ``pe_votes`` (``pe_votes_no_remedy``) for the vote
        encoding, ``vipr_project`` for the paper's inputs with the project's residual or remedy."""
        if self.hparams.get("method"):
            return self.hparams.method
        remedy = self._inputs_settings().get("remedy")
        if self.hparams.inputs == "relative":
            return "pe_votes_no_remedy" if remedy == "none" else "pe_votes"
        return "vipr_paper" if remedy == "none" and not self.hparams.residual else "vipr_project"

    @property
    def lookahead_frames(self) -> int:
        """Frames after t whose images the pose of t needs: the window's t+2 (the RPR's pair
        (t+1, t+2)), and half the context beyond the window."""
        return 2 + (self.hparams.context // 2 if self.hparams.context > 3 else 0)

    def method_metrics(self) -> dict:
        datamodule = getattr(self.trainer, "datamodule", None)
        noise = getattr(datamodule, "noise", None)
        return {"remedy": self._inputs_settings().get("remedy"), "noise": noise.as_dict() if noise is not None else None,
                "lookahead_frames": self.lookahead_frames, "learned": True}
