"""What every stage's LightningModule shares: evaluation bookkeeping and the stage tag.

A subclass sets ``stage`` (``"apr"``, ``"rpr"``, …), creates ``self.evaluation`` (a
:class:`~vipr.evaluation.PoseEvaluation` or subclass) and implements ``_evaluate(batch, prefix)``
plus the epoch-end hooks that log and write its metrics.
"""

from __future__ import annotations

from lightning.pytorch import LightningModule


class StageModule(LightningModule):
    stage: str = ""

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
