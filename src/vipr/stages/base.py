"""What every stage's LightningModule shares: evaluation bookkeeping and the stage tag.

A subclass sets ``stage`` (``"apr"``, ``"rpr"``, …), creates ``self.evaluation`` (a
:class:`~vipr.stages.metrics.PoseEvaluation` or subclass) and implements ``_evaluate(batch, prefix)``
plus the epoch-end hooks that log and write its metrics.
"""

from __future__ import annotations

import random

import numpy as np
import torch
from lightning.pytorch import LightningModule

from vipr.core.errors import ConfigError
from vipr.core.geometry import position_error


class StageModule(LightningModule):
    stage: str = ""
    # Intra-op threads when training on the CPU; None leaves torch's default (one per core).
    # The RPR and PE networks are so small that more threads cost more than they save: a PE
    # step took 19 ms with one thread and 265 ms with two on a busy 2-core machine.
    cpu_threads: int | None = None

    def setup(self, stage: str) -> None:
        trainer = self._trainer
        if self.cpu_threads and trainer is not None and trainer.strategy.root_device.type == "cpu":
            torch.set_num_threads(self.cpu_threads)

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

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        # Lets a later stage (and a resume) tell which stage wrote a checkpoint.
        checkpoint["vipr_stage"] = self.stage
        # Random states, so that a resumed run draws the augmentation and dropout numbers the
        # uninterrupted run would have drawn (plain tensors and lists: weights_only loads them).
        checkpoint["vipr_rng"] = rng_state()
        # The module's own generators too (e.g. the PE's input noise).
        checkpoint["vipr_rng"]["module"] = {name: value.get_state() for name, value in vars(self).items()
                                            if isinstance(value, torch.Generator)}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # Every ckpt_path Lightning loads passes here, including the SLURM hpc checkpoint it picks
        # by itself: a stage never resumes from (or tests) another stage's weights.
        found = checkpoint.get("vipr_stage")
        if found != self.stage:
            trainer = self._trainer
            path = getattr(trainer, "ckpt_path", None) if trainer is not None else None
            origin = f"of the {found} stage" if found else "of no vipr stage"
            raise ConfigError(f"ckpt_path {path or '(checkpoint)'}: a checkpoint {origin}, expected one of the "
                              f"{self.stage} stage (each stage resumes only from its own run folder)")
        trainer = self._trainer
        if "vipr_rng" in checkpoint and trainer is not None and trainer.state.fn == "fit":
            set_rng_state(checkpoint["vipr_rng"])
            for name, state in checkpoint["vipr_rng"].get("module", {}).items():
                if isinstance(getattr(self, name, None), torch.Generator):
                    getattr(self, name).set_state(state)


class AbsolutePoseStage(StageModule):
    """A stage whose output is the absolute pose of frame t (APR, PE, E2E).

    Its validation logs the median errors; its test writes ``metrics.json`` and
    ``predictions/test.csv`` (DESIGN.md §5) with ``method`` (the report's column) and
    :meth:`test_extra`.
    """

    method: str = ""

    def test_extra(self) -> dict:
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
        extra = {"stage": self.stage, "method": self.method, **self.test_extra()}
        metrics = self.evaluation.write(self.trainer.default_root_dir, "test", extra)
        self.log("test/position_median_m", metrics["position_median_m"])
        self.log("test/orientation_median_deg", metrics["orientation_median_deg"])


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
