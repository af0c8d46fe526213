"""APR stage (paper §3.1): the LightningModule that trains :class:`AbsolutePoseNet`.

Thin on purpose: it wires the network, the pose loss (α₁, β₁), the median metrics and the
optimizer. The same module is the PoseNet baseline (``frames: 1``) and the APR+LSTM baseline
(``temporal: lstm``) of the paper's Table 1.

The time-distributed APR's three heads are independent (``temporal: none``): head k learns the
pose of frame t-1+k from that frame's features alone. So a window's three frames need not be
encoded together: the stage trains on single frames, each encoded once per step, with all three
heads regressing its pose (the gradient a window batch gives, at a third of the encoder passes).
It reports the middle head's pose of frame t; the PE and streaming inference run it on frames
t-1, t, t+1 (``forward``). The APR+LSTM mixes its frames and trains on windows.
"""

from __future__ import annotations

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import nn

from vipr.core.errors import ConfigError
from vipr.core.geometry import pose_loss
from vipr.data.records import CENTRE
from vipr.data.settings import StageInputs
from vipr.data.statistics import TrainingStatistics
from vipr.nets.apr import AbsolutePoseNet
from vipr.stages import checkpoints
from vipr.stages.base import NOT_HYPERPARAMETERS, AbsolutePoseStage, encoder_and_rest
from vipr.stages.metrics import PoseEvaluation

STAGE = "apr"


class APRModule(AbsolutePoseStage):
    """Absolute pose regression on frames t-1, t, t+1 (or t alone for PoseNet).

    Args:
        network: the arguments of :class:`~vipr.nets.apr.AbsolutePoseNet` (``frames``,
            ``head_width``, ``dropout``, ``temporal``, ``lstm_hidden``, ``backbone``,
            ``pretrained_backbone``, ``normalization``), given beside the stage's own
            (``model.frames``); the network's docstring is their one description.
        alpha, beta: loss weights α₁, β₁ of ``α‖p̂−p‖₂ + β‖q̂−q/‖q‖‖₂`` (paper: 1 and 30).
        learning_rate: of the heads (and the LSTM).
        backbone_learning_rate: of the GoogLeNet encoder; None for ``learning_rate`` (a smaller
            one suits ImageNet weights).
        batchnorm_batches: training batches over which the encoder's batch-norm statistics are
            re-estimated with the epoch's final weights before each validation (0: off).
        optimizer, lr_scheduler: the optimiser class and its other arguments (Adam by default),
            and an optional learning-rate scheduler.
    """

    stage = STAGE

    def __init__(
        self,
        alpha: float = 1.0,
        beta: float = 30.0,
        learning_rate: float = 1e-4,
        backbone_learning_rate: float | None = None,
        batchnorm_batches: int = 8,
        optimizer: OptimizerCallable = torch.optim.Adam,
        lr_scheduler: LRSchedulerCallable | None = None,
        **network,
    ):
        super().__init__(optimizer, lr_scheduler)
        # ``network.get`` without a default: jsonargparse reads the network's own default and type.
        if network.get("frames") not in (None, 1, 3):
            raise ConfigError(f"model.frames must be 1 (PoseNet) or 3 (APR), got {network['frames']}")
        if network.get("pretrained_backbone") is None and backbone_learning_rate is not None and backbone_learning_rate < learning_rate:
            # A slower encoder suits ImageNet weights; a random one at that rate barely moves.
            raise ConfigError(f"model.backbone_learning_rate {backbone_learning_rate:g} is below model.learning_rate "
                              f"{learning_rate:g} for an encoder trained from scratch (no model.pretrained_backbone): "
                              "give --model.pretrained_backbone imagenet (or a weights file), or drop "
                              "backbone_learning_rate")
        self.save_hyperparameters(ignore=NOT_HYPERPARAMETERS)
        self.network = AbsolutePoseNet(**network)
        # The network holds its normalisation, so it travels in the checkpoint and later stages
        # and test runs use exactly what training used (see vipr.data.statistics).
        self.register_buffer("has_statistics", torch.zeros((), dtype=torch.bool))
        self._register_load_state_dict_pre_hook(checkpoints.earlier_network_layout)
        self.evaluation = PoseEvaluation()

    # The window indices of the frames this network sees, centred on t.
    @property
    def window_frames(self) -> list[int]:
        return [CENTRE] if self.network.frames == 1 else [CENTRE - 1, CENTRE, CENTRE + 1]

    @property
    def per_frame(self) -> bool:
        """Whether the stage trains and evaluates on single frames (independent heads, see the module docstring)."""
        return self.network.regressor.temporal is None

    @property
    def inputs(self) -> StageInputs:
        return StageInputs(image_frames=(CENTRE,) if self.per_frame else tuple(self.window_frames))

    def set_statistics(self, statistics: TrainingStatistics) -> None:
        self.network.set_statistics(statistics)
        self.has_statistics.fill_(True)

    def _take_statistics(self) -> None:
        datamodule = getattr(self.trainer, "datamodule", None)
        if not bool(self.has_statistics) and getattr(datamodule, "statistics", None) is not None:
            self.set_statistics(datamodule.statistics)

    def on_fit_start(self) -> None:
        self._take_statistics()

    def on_test_start(self) -> None:
        self._take_statistics()

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, F, 3, H, W)`` images in [0, 1] of the network's F frames → p ``(B, F, 3)`` metres, q ``(B, F, 4)``."""
        return self.network(images)

    def head_poses(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each head's pose of each single frame ``(B, 3, H, W)``: p ``(B, heads, 3)`` metres, q ``(B, heads, 4)``."""
        return self.network.head_poses(images)

    def _step(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The loss, and the predicted and true poses of the frames each head answers for."""
        if self.per_frame:
            p_hat, q_hat = self.head_poses(batch["images"][:, 0])
            heads = len(self.network.regressor.heads)
            p = batch["positions"][:, CENTRE].unsqueeze(1).expand(-1, heads, -1)
            q = batch["quaternions"][:, CENTRE].unsqueeze(1).expand(-1, heads, -1)
        else:
            p_hat, q_hat = self(batch["images"])
            p, q = batch["positions"][:, self.window_frames], batch["quaternions"][:, self.window_frames]
        loss = pose_loss(p_hat, q_hat, p, q, alpha=self.hparams.alpha, beta=self.hparams.beta) * p.shape[1]
        return loss, p_hat, q_hat, p, q

    def recalibrate_batchnorm(self) -> None:
        """Re-estimate the encoder's batch-norm running statistics on training batches.

        Running averages lag behind weights that still change quickly (short schedules, a
        network trained from scratch): evaluated with them, a network that trained well looks
        broken (docs/training.md, "APR"). A cumulative average over
        ``batchnorm_batches`` freshly augmented training batches, with the final weights, fixes
        that (as torch.optim.swa_utils.update_bn does after weight averaging).
        """
        datamodule = getattr(self.trainer, "datamodule", None)
        if self.hparams.batchnorm_batches <= 0 or datamodule is None:
            return
        norms = [module for module in self.network.encoder.modules() if isinstance(module, nn.modules.batchnorm._BatchNorm)]
        momenta = [norm.momentum for norm in norms]
        for norm in norms:
            norm.reset_running_stats()
            norm.momentum = None  # cumulative average
        was_training = self.training
        self.train()
        # The validation loop runs in inference mode; buffers updated there could not be updated
        # in place by training afterwards.
        with torch.inference_mode(False), torch.no_grad():
            for index, batch in enumerate(datamodule.train_dataloader()):
                if index == self.hparams.batchnorm_batches:
                    break
                images = datamodule.augmentation(batch["images"].to(self.device), train=datamodule.augment)
                self.network.encoder(self.network.normalise(images.flatten(0, 1)))
        for norm, momentum in zip(norms, momenta):
            norm.momentum = momentum
        self.train(was_training)

    def on_validation_epoch_start(self) -> None:
        super().on_validation_epoch_start()
        if self.trainer.state.fn == "fit" and not self.trainer.sanity_checking:
            self.recalibrate_batchnorm()

    def _evaluate(self, batch: dict, prefix: str) -> None:
        loss, p_hat, q_hat, p, q = self._step(batch)
        self.log(f"{prefix}/loss", loss, batch_size=len(batch["sequence"]))
        # The pose of frame t: the middle head's (the only one of PoseNet).
        t = len(self.network.regressor.heads) // 2
        self.evaluation.update(batch["sequence"], batch["start"] + CENTRE, p_hat[:, t], q_hat[:, t], p[:, t], q[:, t])

    @property
    def method(self) -> str:
        """The method's name in reports: ``posenet``, ``apr`` or ``apr_lstm`` (Table 1)."""
        if self.network.frames == 1:
            return "posenet"
        return "apr" if self.per_frame else "apr_lstm"

    def parameter_groups(self) -> list[dict]:
        """The encoder at ``backbone_learning_rate``, the heads (and LSTM) at ``learning_rate``."""
        return encoder_and_rest(self, self.network.encoder, self.hparams.backbone_learning_rate or self.hparams.learning_rate,
                                self.hparams.learning_rate)
