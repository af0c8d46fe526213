"""What every stage's LightningModule shares: its tag and inputs, optimiser wiring, evaluation loops,
and what it writes into its checkpoints.

A subclass sets ``stage`` (``"apr"``, ``"rpr"``, …) and ``inputs`` (what its DataModule must
load, :class:`~vipr.data.datamodule.StageInputs`), creates ``self.evaluation`` (a
:class:`~vipr.stages.metrics.PoseEvaluation` or subclass) and implements
``_evaluate(batch, prefix)`` plus the epoch-end hooks that log and write its metrics.

Optimiser and learning-rate scheduler are injected the LightningCLI way (``model.optimizer``,
``model.lr_scheduler``: a class path and its arguments in YAML, Adam and none by default);
:meth:`StageModule.parameter_groups` gives each group its learning rate (the APR's encoder may
learn slower than its heads).
"""

from __future__ import annotations

import inspect
import random

import numpy as np
import torch
from lightning.pytorch import LightningModule
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable

from vipr.core.geometry import position_error
from vipr.data.settings import StageInputs
from vipr.stages import checkpoints

# Lightning would store the optimiser's and scheduler's classes in the checkpoint, which a
# weights-only load refuses; the run's config.yaml records them.
NOT_HYPERPARAMETERS = ("optimizer", "lr_scheduler")


class StageModule(LightningModule):
    stage: str = ""
    inputs = StageInputs()
    # Intra-op threads when training on the CPU; None leaves torch's default (one per core).
    # The RPR and PE networks are so small that a second thread costs more in synchronisation
    # than it saves (docs/configuration.md, "Training a stage").
    cpu_threads: int | None = None

    def __init__(self, optimizer: OptimizerCallable = torch.optim.Adam, lr_scheduler: LRSchedulerCallable | None = None):
        super().__init__()
        self.optimizer_factory = optimizer
        self.scheduler_factory = lr_scheduler

    def setup(self, stage: str) -> None:
        trainer = self._trainer
        if self.cpu_threads and trainer is not None and trainer.strategy.root_device.type == "cpu":
            torch.set_num_threads(self.cpu_threads)

    # -- optimisation ----------------------------------------------------------------------
    def parameter_groups(self) -> list[dict]:
        """Parameter groups with their learning rates; one group at ``learning_rate`` by default."""
        return [{"params": list(self.parameters()), "lr": self.hparams.learning_rate}]

    def configure_optimizers(self):
        optimizer = self.optimizer_factory(self.parameter_groups())
        if self.scheduler_factory is None:
            return optimizer
        # A schedule over the whole run takes its length (vipr.stages.schedules).
        # LightningCLI hands a functools.partial whose keywords hold the class's arguments, so the
        # signature alone (``*args, **kwargs``) does not tell.
        wants_length = ("total_steps" in getattr(self.scheduler_factory, "keywords", {})
                        or "total_steps" in inspect.signature(self.scheduler_factory).parameters)
        scheduler = (self.scheduler_factory(optimizer, total_steps=int(self.trainer.estimated_stepping_batches))
                     if wants_length else self.scheduler_factory(optimizer))
        # A scheduler that steps per batch says so with an `interval` attribute.
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": scheduler, "interval": getattr(scheduler, "interval", "epoch")}}

    # -- evaluation ------------------------------------------------------------------------
    def _evaluate(self, batch: dict, prefix: str) -> None:
        raise NotImplementedError

    def on_validation_epoch_start(self) -> None:
        self.evaluation.reset()

    def validation_step(self, batch: dict, batch_index: int) -> None:
        self._evaluate(batch, "val")

    def on_test_epoch_start(self) -> None:
        self.evaluation.reset()

    def test_step(self, batch: dict, batch_index: int) -> None:
        self._evaluate(batch, "test")

    def run_identity(self) -> dict:
        """What ``metrics.json`` records besides the errors: the stage and its dataset."""
        datamodule = getattr(self.trainer, "datamodule", None)
        dataset = datamodule.dataset_identity() if hasattr(datamodule, "dataset_identity") else None
        return {"stage": self.stage, "dataset": dataset}

    # -- checkpoints -----------------------------------------------------------------------
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        # Lets a later stage (and a resume) tell which stage wrote a checkpoint, and prepare its
        # inputs as this stage's were (vipr.stages.checkpoints).
        checkpoint[checkpoints.STAGE] = self.stage
        datamodule = getattr(self._trainer, "datamodule", None) if self._trainer is not None else None
        if hasattr(datamodule, "settings"):
            checkpoint[checkpoints.DATA] = datamodule.settings()
        if datamodule is not None:
            checkpoint[checkpoints.RESUME] = checkpoints.resume_record(datamodule)
        # Random states, so that a resumed run draws the augmentation and dropout numbers the
        # uninterrupted run would have drawn (plain tensors and lists: weights_only loads them).
        checkpoint[checkpoints.RNG] = rng_state()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # Every ckpt_path Lightning loads passes here, including the SLURM hpc checkpoint it picks
        # by itself: a stage never resumes from (or tests) another stage's weights.
        trainer = self._trainer
        path = getattr(trainer, "ckpt_path", None) if trainer is not None else None
        checkpoints.check_stage(checkpoint, self.stage, key="ckpt_path", path=path or "(checkpoint)")
        if trainer is not None and trainer.state.fn == "fit":
            checkpoints.check_resume(checkpoint, getattr(trainer, "datamodule", None), self, path=path or "(checkpoint)")
            if checkpoints.RNG in checkpoint:
                set_rng_state(checkpoint[checkpoints.RNG])


class AbsolutePoseStage(StageModule):
    """A stage whose output is the absolute pose of frame t (APR, PE, E2E).

    Its validation logs the median errors; its test writes ``metrics.json`` and
    ``predictions/test.csv`` (docs/design.md, "Run folders") with ``method`` (the report's
    column) and :meth:`method_metrics`.
    """

    method: str = ""

    def method_metrics(self) -> dict:
        """What ``metrics.json`` records of this method besides the errors and :meth:`run_identity`
        (a PE's look-ahead, its input remedy, …)."""
        return {}

    def _step(self, batch: dict) -> tuple[torch.Tensor, ...]:
        """``(loss, p_hat, q_hat, p, q)`` of a batch."""
        raise NotImplementedError

    def training_step(self, batch: dict, batch_index: int) -> torch.Tensor:
        loss, p_hat, _, p, _ = self._step(batch)
        size = len(batch["sequence"])
        self.log("train/loss", loss, prog_bar=True, batch_size=size)
        self.log("train/position_error_m", position_error(p_hat, p).mean(), batch_size=size)
        return loss

    def on_validation_epoch_end(self) -> None:
        if len(self.evaluation):
            summary = self.evaluation.summary()
            self.log("val/position_median_m", summary["position_median_m"], prog_bar=True)
            self.log("val/orientation_median_deg", summary["orientation_median_deg"], prog_bar=True)

    def on_test_epoch_end(self) -> None:
        extra = {**self.run_identity(), "method": self.method, **self.method_metrics()}
        metrics = self.evaluation.write(self.trainer.default_root_dir, "test", extra)
        self.log("test/position_median_m", metrics["position_median_m"])
        self.log("test/orientation_median_deg", metrics["orientation_median_deg"])


def encoder_and_rest(module: torch.nn.Module, encoder: torch.nn.Module, encoder_lr: float, rest_lr: float) -> list[dict]:
    """Two parameter groups: ``encoder``'s parameters, and the rest of ``module``'s."""
    backbone = list(encoder.parameters())
    backbone_ids = {id(parameter) for parameter in backbone}
    rest = [parameter for parameter in module.parameters() if id(parameter) not in backbone_ids]
    return [{"params": backbone, "lr": encoder_lr}, {"params": rest, "lr": rest_lr}]


def rng_state() -> dict:
    """torch (CPU and CUDA), numpy and Python random states as tensors and lists."""
    _, keys, position, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [torch.from_numpy(keys.astype(np.int64)), int(position), int(has_gauss), float(cached)],
        "python": _to_lists(random.getstate()),
    }


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])
    keys, position, has_gauss, cached = state["numpy"]
    np.random.set_state(("MT19937", keys.numpy().astype(np.uint32), position, has_gauss, cached))
    random.setstate(_to_tuples(state["python"]))


def _to_lists(value):
    return [_to_lists(item) for item in value] if isinstance(value, tuple) else value


def _to_tuples(value):
    return tuple(_to_tuples(item) for item in value) if isinstance(value, list) else value
