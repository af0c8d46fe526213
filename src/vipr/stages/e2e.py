"""E2E stage (paper §6, "Influence of RPR"): ViPR as one network, fine-tuned end to end.

The concatenated architecture (:class:`~vipr.nets.e2e.EndToEndPoseNet`) is initialised from the
APR and RPR stage checkpoints (``model.apr_checkpoint``, ``model.rpr_checkpoint``) on the first
fit and then trained end to end on images and zone features, with its own learning rate for
the GoogLeNet encoder (``backbone_learning_rate``) and for the rest. It starts out predicting
exactly what the APR predicts (the heads' RPR inputs start at zero weight).

Its data section must prepare frames as both stages did (images as the APR's, ``flow`` as the
RPR's); a mismatch is refused, naming the key.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable

from vipr.core.errors import ConfigError
from vipr.core.geometry import pose_loss
from vipr.data.records import CENTRE
from vipr.data.settings import StageInputs
from vipr.flow.settings import FlowSettings
from vipr.flow.zones import ZONES, feature_size
from vipr.nets.apr import Backbone
from vipr.nets.e2e import EndToEndPoseNet
from vipr.stages import checkpoints
from vipr.stages.apr import APRModule
from vipr.stages.base import NOT_HYPERPARAMETERS, AbsolutePoseStage, encoder_and_rest
from vipr.stages.metrics import PoseEvaluation
from vipr.stages.rpr import RPRModule, check_zones

STAGE = "e2e"
WINDOW_FRAMES = [0, 1, 2]


class E2EModule(AbsolutePoseStage):
    """The end-to-end concatenated ViPR variant.

    Args:
        apr_checkpoint, rpr_checkpoint: the stage checkpoints it starts from.
        head_width, dropout, rpr_hidden, rpr_layers: widths; None (the default): the stage
            checkpoints' (given ones must match them).
        zones: flow zones per side of the RPR input (paper §6 tries 3 × 3 beside 16 × 16); None:
            the RPR checkpoint's. ``vipr fit`` sets it from the dataset's ``flow.zones``, which
            must match the RPR's.
        alpha, beta: loss weights on the poses of t-1, t, t+1 (as the APR's α₁, β₁).
        learning_rate: of the heads and the RPR LSTM.
        backbone_learning_rate: of the GoogLeNet encoder (smaller: it is already trained).
        imagenet_input: the encoder applies torchvision's ImageNet input transform (set from
            the APR checkpoint on initialisation).
        backbone: the APR's encoder network; None: the APR checkpoint's.
        normalization: the APR's image normalisation (set from the APR checkpoint on initialisation).
        optimizer, lr_scheduler: the optimiser class and its other arguments (Adam by default),
            and an optional learning-rate scheduler.
    """

    stage = STAGE
    inputs = StageInputs(image_frames=(0, 1, 2), zones=True)

    def __init__(
        self,
        apr_checkpoint: str,
        rpr_checkpoint: str,
        head_width: int | None = None,
        dropout: float | None = None,
        rpr_hidden: int | None = None,
        rpr_layers: int | None = None,
        zones: int | None = None,
        alpha: float = 1.0,
        beta: float = 30.0,
        learning_rate: float = 1e-4,
        backbone_learning_rate: float = 1e-5,
        imagenet_input: bool = False,
        backbone: Backbone | None = None,
        normalization: Literal["dataset", "image"] = "dataset",
        optimizer: OptimizerCallable = torch.optim.Adam,
        lr_scheduler: LRSchedulerCallable | None = None,
    ):
        super().__init__(optimizer, lr_scheduler)
        self.save_hyperparameters(ignore=NOT_HYPERPARAMETERS)
        given = {"head_width": head_width, "dropout": dropout, "rpr_hidden": rpr_hidden, "rpr_layers": rpr_layers,
                 "zones": zones, "backbone": backbone}
        checkpoint_widths = stage_widths(apr_checkpoint, rpr_checkpoint) if None in given.values() else {}
        # Stored resolved, so that a checkpoint of this stage rebuilds without the stage checkpoints.
        self.hparams.update({name: checkpoint_widths[name] if value is None else value for name, value in given.items()})
        self.network = EndToEndPoseNet(head_width=self.hparams.head_width, dropout=self.hparams.dropout,
                                       rpr_hidden=self.hparams.rpr_hidden, rpr_layers=self.hparams.rpr_layers,
                                       zone_features=feature_size(self.hparams.zones), backbone=self.hparams.backbone,
                                       normalization=normalization)
        if self.hparams.backbone == "googlenet":
            self.network.encoder.network.transform_input = imagenet_input
        for name, value in (("input_scale", torch.ones(())), ("initialised", torch.zeros((), dtype=torch.bool))):
            self.register_buffer(name, value)
        self._register_load_state_dict_pre_hook(checkpoints.earlier_network_layout)
        self.evaluation = PoseEvaluation()

    @property
    def method(self) -> str:
        """``e2e`` on the paper's 16 × 16 zones; ``e2e_zones<Z>`` on Z × Z (§6's 3 × 3), a row of its own."""
        return "e2e" if self.hparams.zones == ZONES else f"e2e_zones{self.hparams.zones}"

    def _checkpoint(self, stage: str) -> Path:
        return Path(self.hparams[f"{stage}_checkpoint"]).expanduser()

    def _check_data(self, datamodule) -> None:
        ours = datamodule.settings()
        for stage, keys in (("apr", ("short_side", "crop")), ("rpr", ("flow",))):
            key, path = f"model.{stage}_checkpoint", self._checkpoint(stage)
            theirs = checkpoints.data_settings(checkpoints.read_stage_checkpoint(path, stage, key=key), key=key, path=path)
            if isinstance(theirs.get("flow"), dict):  # an older RPR's record lacks the newer keys' defaults
                theirs = {**theirs, "flow": dataclasses.asdict(FlowSettings(**theirs["flow"]))}
            for name in keys:
                if ours[name] != theirs[name]:
                    raise ConfigError(f"dataset.{name} is {ours[name]!r} but the {stage.upper()} at {path} "
                                      f"was trained with {theirs[name]!r}; the E2E variant needs the same")

    def setup(self, stage: str) -> None:
        super().setup(stage)
        check_zones(self, self.hparams.zones, "model.zones")
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if stage != "fit" or datamodule is None:
            return
        self._check_data(datamodule)
        if bool(self.initialised):
            return
        apr = checkpoints.load_stage(self._checkpoint("apr"), APRModule, key="model.apr_checkpoint")
        rpr = checkpoints.load_stage(self._checkpoint("rpr"), RPRModule, key="model.rpr_checkpoint")
        if apr.network.frames != 3 or not apr.per_frame:
            raise ConfigError(f"model.apr_checkpoint {self.hparams.apr_checkpoint}: the E2E variant starts from "
                              "the 3-frame APR without LSTM")
        theirs = widths_of(apr.hparams, rpr.hparams)
        ours = {name: self.hparams[name] for name in theirs if name != "dropout"}
        if ours != {name: theirs[name] for name in ours}:
            raise ConfigError(f"model.{', '.join(ours)} must match the stage checkpoints: "
                              f"{ours} here, {theirs} there")
        self.network.initialise_from(apr.network, rpr.network)
        if self.hparams.backbone == "googlenet":
            imagenet = bool(apr.network.encoder.network.transform_input)
            self.network.encoder.network.transform_input = imagenet
            self.hparams.imagenet_input = imagenet
        self.hparams.normalization = apr.network.normalise.mode
        self.input_scale.fill_(rpr.hparams.input_scale)
        self.initialised.fill_(True)

    def forward(self, images: torch.Tensor, zones: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 3, 3, H, W)`` images in [0, 1], ``(B, 3, 2·zones²)`` zones → p ``(B, 3, 3)`` metres, q ``(B, 3, 4)``."""
        return self.network(images, zones * self.input_scale)

    def _step(self, batch: dict):
        p_hat, q_hat = self(batch["images"], batch["zones"])
        p, q = batch["positions"][:, WINDOW_FRAMES], batch["quaternions"][:, WINDOW_FRAMES]
        loss = pose_loss(p_hat, q_hat, p, q, alpha=self.hparams.alpha, beta=self.hparams.beta) * len(WINDOW_FRAMES)
        return loss, p_hat, q_hat, p, q

    def _evaluate(self, batch: dict, prefix: str) -> None:
        loss, p_hat, q_hat, p, q = self._step(batch)
        self.log(f"{prefix}/loss", loss, batch_size=len(batch["sequence"]))
        self.evaluation.update(batch["sequence"], batch["start"] + CENTRE, p_hat[:, CENTRE], q_hat[:, CENTRE],
                               p[:, CENTRE], q[:, CENTRE])

    def parameter_groups(self) -> list[dict]:
        """The encoder at ``backbone_learning_rate``, the rest at ``learning_rate``."""
        return encoder_and_rest(self, self.network.encoder, self.hparams.backbone_learning_rate,
                                self.hparams.learning_rate)


def widths_of(apr: dict, rpr: dict) -> dict:
    """The E2E network's widths from the APR's and RPR's hyperparameters (older checkpoints: the defaults)."""
    return {"head_width": apr.get("head_width", 2048), "dropout": apr.get("dropout", 0.5),
            "rpr_hidden": rpr.get("hidden", 64), "rpr_layers": rpr.get("layers", 3), "zones": rpr.get("zones", ZONES),
            "backbone": apr.get("backbone", "googlenet")}


def stage_widths(apr_checkpoint: str, rpr_checkpoint: str) -> dict:
    """:func:`widths_of` the stage checkpoints; a checkpoint not there yet counts as the defaults
    (``setup`` then refuses it with the missing file's name)."""
    found = []
    for stage, path in (("apr", Path(apr_checkpoint).expanduser()), ("rpr", Path(rpr_checkpoint).expanduser())):
        found.append(checkpoints.read_checkpoint(path, key=f"model.{stage}_checkpoint", mmap=True).get("hyper_parameters", {})
                     if path.is_file() else {})
    return widths_of(*found)
