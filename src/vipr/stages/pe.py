"""PE stage (paper §3.3): the LightningModule that fuses the APR's and RPR's predictions.

The PE trains on the outputs of two finished stages, named by ``model.apr_checkpoint`` and
``model.rpr_checkpoint``. On ``setup`` it loads them (``weights_only=True``, stage checked),
runs them once over every window of the splits it needs and caches the results
(:mod:`vipr.data.stage_inputs`); the PE's own DataModule therefore loads no images and no flow
(``image_frames: []``, no ``flow`` section): its batches carry only the true poses and the
window keys (sequence, start) that select the cached predictions.

Input per window ``(B, 3, 14)``: ``[p, q, Δp_world, Δq]`` for the frames t-1, t, t+1
(:func:`~vipr.nets.pe.pose_estimation_inputs`, paper eq. 3), standardised per channel with the
training inputs' mean and standard deviation (buffers in the checkpoint). Output: the pose of
frame t; the loss is ``α₃‖p̂−p‖₂ + β₃‖q̂−q/‖q‖‖₂`` with β₃ = 1 (paper).

Two choices the paper leaves open, both configurable:

* ``residual`` (default on): the network's output is a correction of the APR's pose at t
  (zero-initialised, so training starts from the APR), instead of a pose from scratch. With the
  few thousand windows of a recording this converges in seconds and cannot do worse than the
  APR at initialisation.
* ``remedy`` against the PE learning to copy the APR on its own training images:
  ``augmented`` (default) uses APR predictions of randomly augmented training views
  (``augmented_views`` of them, one per epoch in turn); ``noise`` adds noise calibrated on the
  held-out validation frames (:mod:`vipr.data.input_noise`); ``both``; ``none`` reproduces the
  trap. On the quickstart data ``augmented`` gave the lowest test position error of the four in
  two runs (README, PE section).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
from torch import nn

from vipr.core.errors import ConfigError
from vipr.stages.metrics import PoseEvaluation
from vipr.core.geometry import pose_loss, position_error, quaternion_normalize
from vipr.data.stage_inputs import (WindowPredictions, cache_key, compute_window_predictions, load_or_compute,
                                   stage_data_settings)
from vipr.data.input_noise import InputNoise, calibrate
from vipr.stages.base import AbsolutePoseStage
from vipr.nets.pe import INPUT_SIZE, PoseEstimationNet, pose_estimation_inputs

STAGE = "pe"
# Window index of frame t (the window is t-1, t, t+1, t+2).
CENTRE = 1
SPLITS = {"fit": ["train", "validation"], "validate": ["validation"], "test": ["test"], "predict": ["test"]}


def missing_checkpoint_message(key: str, path: str, stage: str) -> str:
    """The error for a PE config whose stage run does not exist yet, naming the command that makes it."""
    run = Path(path).parent.parent if Path(path).parent.name == "checkpoints" else Path(path).parent
    family = run.parent.name if run.parent.name else "quickstart"
    return (f"{key} {path}: no such file; train the {stage.upper()} first, e.g. "
            f"`vipr fit --config configs/{stage}_{family}.yaml` (its run folder is {run})")


class PEModule(AbsolutePoseStage):
    """Pose estimation from the APR's absolute and the RPR's relative poses.

    Args:
        apr_checkpoint, rpr_checkpoint: the stage checkpoints (``runs/<name>/checkpoints/last.ckpt``).
        hidden, layers, fc_hidden: :class:`PoseEstimationNet`'s widths (paper: 2 LSTMs, 2 FC;
            the defaults give 55,207 parameters against the paper's 55,239).
        alpha, beta: α₃ and β₃ of the loss (paper: β₃ = 1; α₃ is grid-searched).
        residual: regress a correction of the APR's pose at t (see the module docstring).
        remedy: ``noise``, ``augmented``, ``both`` or ``none`` (see the module docstring).
        noise_scale: multiplies the calibrated noise (1: as measured).
        augmented_views: augmented views of the training windows with ``augmented``/``both``.
        learning_rate, weight_decay: Adam's.
        prediction_batch_size: windows per batch when computing the stage predictions.
    """

    stage = STAGE
    cpu_threads = 1

    def __init__(
        self,
        apr_checkpoint: str,
        rpr_checkpoint: str,
        hidden: int = 64,
        layers: int = 2,
        fc_hidden: int = 20,
        alpha: float = 1.0,
        beta: float = 1.0,
        residual: bool = True,
        remedy: Literal["noise", "augmented", "both", "none"] = "augmented",
        noise_scale: float = 1.0,
        augmented_views: int = 2,
        learning_rate: float = 1e-3,
        weight_decay: float = 0.0,
        prediction_batch_size: int = 64,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.network = PoseEstimationNet(hidden=hidden, layers=layers, fc_hidden=fc_hidden)
        if residual:
            # Start as the APR: a zero correction.
            nn.init.zeros_(self.network.head[-1].weight)
            nn.init.zeros_(self.network.head[-1].bias)
        self.register_buffer("input_mean", torch.zeros(INPUT_SIZE))
        self.register_buffer("input_std", torch.ones(INPUT_SIZE))
        self.register_buffer("position_scale", torch.ones(()))
        self.register_buffer("has_statistics", torch.zeros((), dtype=torch.bool))
        self.register_buffer("noise_position_std", torch.zeros(3))
        self.register_buffer("noise_rotation_std", torch.zeros(()))
        self.register_buffer("noise_correlation", torch.zeros(()))
        self.evaluation = PoseEvaluation()
        self.inputs: dict[str, list[WindowPredictions]] = {}
        self.windows: dict[str, dict] = {}
        self.noise_generator = torch.Generator().manual_seed(0)

    # -- the PE itself ---------------------------------------------------------------------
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

    def set_statistics(self, predictions: WindowPredictions) -> None:
        """Standardisation of the 14 input channels from the (clean) training inputs."""
        inputs = pose_estimation_inputs(predictions.p, predictions.q, predictions.dp, predictions.dq).reshape(-1, INPUT_SIZE)
        self.input_mean.copy_(inputs.mean(dim=0))
        self.input_std.copy_(inputs.std(dim=0).clamp_min(1e-6))
        self.position_scale.fill_(float(inputs[:, :3].std(dim=0).norm().clamp_min(1e-6)))
        self.has_statistics.fill_(True)

    @property
    def noise(self) -> InputNoise:
        scale = self.hparams.noise_scale
        return InputNoise(self.noise_position_std.cpu() * scale, float(self.noise_rotation_std) * scale,
                          float(self.noise_correlation))

    # -- the stage inputs ------------------------------------------------------------------
    def load_stages(self, device: torch.device | str = "cpu"):
        """The APR and RPR LightningModules of ``apr_checkpoint`` and ``rpr_checkpoint``."""
        from vipr.stages.checkpoints import load_stage

        stages = []
        for stage in ("apr", "rpr"):
            key, path = f"model.{stage}_checkpoint", self.hparams[f"{stage}_checkpoint"]
            if not Path(path).expanduser().is_file():
                raise ConfigError(missing_checkpoint_message(key, path, stage))
            stages.append(load_stage(path, stage, key=key, map_location=device))
        return stages

    def _input_datamodule(self, datamodule):
        """A DataModule over the PE's dataset that prepares frames as the stages were trained."""
        from vipr.data.datamodule import PoseDataModule
        from vipr.flow.settings import FlowSettings
        from vipr.stages.checkpoints import read_stage_checkpoint

        settings = {}
        for stage in ("apr", "rpr"):
            key, path = f"model.{stage}_checkpoint", self.hparams[f"{stage}_checkpoint"]
            if not Path(path).expanduser().is_file():
                raise ConfigError(missing_checkpoint_message(key, path, stage))
            settings[stage] = stage_data_settings(read_stage_checkpoint(path, stage, key=key), path, key)
        apr, rpr = settings["apr"], settings["rpr"]
        if (datamodule.validation, datamodule.holdout_fraction) != (apr["validation"], apr["holdout_fraction"]):
            # The remedy needs frames the APR never trained on: the PE's validation split must be
            # the APR's.
            raise ConfigError(f"data.init_args.validation/holdout_fraction are {datamodule.validation}/"
                              f"{datamodule.holdout_fraction} but the APR at {self.hparams.apr_checkpoint} was "
                              f"trained with {apr['validation']}/{apr['holdout_fraction']}; use the same split")
        if rpr["flow"] is None:
            raise ConfigError(f"model.rpr_checkpoint {self.hparams.rpr_checkpoint}: trained without a data.flow section")
        if sorted(apr["image_frames"]) != [0, 1, 2]:
            raise ConfigError(f"model.apr_checkpoint {self.hparams.apr_checkpoint}: a {len(apr['image_frames'])}-frame "
                              "model; the PE needs the 3-frame APR (model.frames: 3)")
        return PoseDataModule(
            root=str(datamodule.root), format=datamodule.format, scenes=datamodule.scenes,
            image_frames=apr["image_frames"], short_side=apr["short_side"], crop=apr["crop"],
            batch_size=self.hparams.prediction_batch_size, num_workers=datamodule.num_workers,
            validation=datamodule.validation, holdout_fraction=datamodule.holdout_fraction, augment=False,
            crop_scale=tuple(apr["crop_scale"]), crop_shift=apr["crop_shift"], color_jitter=apr["color_jitter"],
            cache_dir=str(datamodule.cache_dir), flow=FlowSettings(**rpr["flow"]),
        )

    def _compute_inputs(self, datamodule, splits: list[str]) -> dict[str, list[WindowPredictions]]:
        """Per split, the cached stage predictions (several views of ``train`` with ``augmented``)."""
        device = self.device if self.trainer is None else self.trainer.strategy.root_device
        input_data = self._input_datamodule(datamodule)
        for stage in sorted({"test" if split == "test" else "fit" for split in splits}):
            input_data.setup(stage)
        checkpoints = [Path(self.hparams.apr_checkpoint).expanduser(), Path(self.hparams.rpr_checkpoint).expanduser()]
        folder = input_data.cache_dir / "pe-inputs"
        stages: list = []

        def compute(split: str, augment: bool, view: int):
            if not stages:
                stages.extend(self.load_stages(device))
            if augment:
                # Reproducible views: kornia draws its parameters from torch's global generator.
                torch.manual_seed(1000 + view)
            loader = input_data._loader(split, shuffle=False)
            return compute_window_predictions(*stages, loader, input_data.augmentation, device, augment=augment,
                                              description=f"PE inputs {split}{f' view {view}' if augment else ''}")

        result: dict[str, list[WindowPredictions]] = {}
        for split in splits:
            split_windows = input_data.windows(split)
            self.windows[split] = {(window.sequence.name, window.start): window for window in split_windows}
            windows = list(self.windows[split])
            if not windows:
                continue
            views = [(False, 0)]
            if split == "train" and self.hparams.remedy in ("augmented", "both"):
                views += [(True, view) for view in range(self.hparams.augmented_views)]
            result[split] = []
            for augment, view in views:
                preparation = {**input_data.settings(), "augment": augment, "view": view}
                path = folder / f"{cache_key(checkpoints, split, windows, preparation)}.npz"
                result[split].append(load_or_compute(path, lambda: compute(split, augment, view)))
        return result

    def setup(self, stage: str) -> None:
        super().setup(stage)
        datamodule = getattr(self.trainer, "datamodule", None) if self.trainer is not None else None
        if datamodule is None:
            return
        if getattr(datamodule, "image_frames", []) or getattr(datamodule, "flow", None) is not None:
            raise ConfigError("the PE's data section loads images or flow it never uses: set "
                              "data.init_args.image_frames: [] and no data.init_args.flow (the stage "
                              "predictions come from model.apr_checkpoint and model.rpr_checkpoint)")
        splits = SPLITS.get(stage, ["test"])
        trainer = self.trainer
        # Under DDP the predictions are computed once, on global rank 0; the other ranks wait and
        # then read the same cached files.
        if trainer.world_size > 1 and not trainer.is_global_zero:
            trainer.strategy.barrier("vipr-pe-inputs")
            self.inputs.update(self._compute_inputs(datamodule, splits))
        else:
            self.inputs.update(self._compute_inputs(datamodule, splits))
            if trainer.world_size > 1:
                trainer.strategy.barrier("vipr-pe-inputs")
        if stage == "fit" and not bool(self.has_statistics):
            self.set_statistics(self.inputs["train"][0])
            self._calibrate_noise()

    def _calibrate_noise(self) -> None:
        if self.hparams.remedy not in ("noise", "both"):
            return
        if "validation" not in self.inputs:
            raise ConfigError("model.remedy noise calibrates on the held-out validation frames: set "
                              "data.init_args.validation: holdout, or model.remedy: augmented|none")
        def paired(split: str):
            predictions = self.inputs[split][0]
            windows = self.windows[split]
            truth = [windows[(name, int(start))] for name, start in zip(predictions.sequences, predictions.starts)]
            p = torch.stack([window.positions[:3] for window in truth]).float()
            q = torch.stack([window.quaternions[:3] for window in truth]).float()
            return predictions.p, predictions.q, p, q

        noise = calibrate(paired("train"), paired("validation"))
        self.noise_position_std.copy_(noise.position_std)
        self.noise_rotation_std.fill_(noise.rotation_std)
        self.noise_correlation.fill_(noise.correlation)

    def _batch_inputs(self, batch: dict, split: str, noisy: bool = False):
        views = self.inputs.get(split)
        if not views:
            raise ConfigError(f"no APR/RPR predictions for the {split} split")
        view = views[0]
        if split == "train" and len(views) > 1:
            # The augmented views (views[1:]) replace the clean one during training, one per epoch.
            view = views[1 + self.current_epoch % (len(views) - 1)]
        p, q, dp, dq = view.take(view.rows(batch["sequence"], batch["start"]))
        if noisy and self.hparams.remedy in ("noise", "both"):
            p, q = self.noise.apply(p, q, self.noise_generator)
        return tuple(value.to(self.device) for value in (p, q, dp, dq))

    # -- training and evaluation -----------------------------------------------------------
    def _step(self, batch: dict, split: str, noisy: bool = False):
        p_hat, q_hat = self.estimate(*self._batch_inputs(batch, split, noisy))
        p, q = batch["positions"][:, CENTRE], batch["quaternions"][:, CENTRE]
        loss = pose_loss(p_hat, q_hat, p, q, alpha=self.hparams.alpha, beta=self.hparams.beta)
        return loss, p_hat, q_hat, p, q

    def training_step(self, batch: dict, batch_index: int) -> torch.Tensor:
        loss, p_hat, _, p, _ = self._step(batch, "train", noisy=True)
        size = len(batch["sequence"])
        self.log("train/loss", loss, prog_bar=True, batch_size=size)
        self.log("train/position_error_m", position_error(p_hat, p).mean(), batch_size=size)
        return loss

    def _evaluate(self, batch: dict, prefix: str) -> None:
        split = "validation" if prefix == "val" else "test"
        loss, p_hat, q_hat, p, q = self._step(batch, split)
        self.log(f"{prefix}/loss", loss, batch_size=len(batch["sequence"]))
        self.evaluation.update(batch["sequence"], batch["start"] + CENTRE, p_hat, q_hat, p, q)

    @property
    def method(self) -> str:
        return "vipr" if self.hparams.remedy != "none" else "vipr_no_remedy"

    def test_extra(self) -> dict:
        return {"remedy": self.hparams.remedy, "noise": self.noise.as_dict()}

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.hparams.learning_rate,
                                weight_decay=self.hparams.weight_decay)
