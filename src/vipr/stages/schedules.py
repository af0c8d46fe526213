"""Learning-rate schedules that need the length of the run, for ``model.lr_scheduler``.

LightningCLI builds a stage's scheduler from a class path and its arguments (``model.lr_scheduler``)
and calls it with the optimiser. A schedule over the whole run also needs its number of steps,
which only the trainer knows; :meth:`vipr.stages.base.StageModule.configure_optimizers` passes
``total_steps`` (Lightning's ``estimated_stepping_batches``) to a scheduler that takes it.
"""

from __future__ import annotations

import math

import torch


class OneCycle(torch.optim.lr_scheduler.OneCycleLR):
    """Warm-up to each parameter group's learning rate, then a cosine decay to nearly zero, per step.

    Each group peaks at the learning rate the stage gives it (``learning_rate``,
    ``backbone_learning_rate``), so the encoder keeps its slower rate. A short warm-up lets a
    network trained from scratch take large steps without its batch-norm statistics running away.

    Args:
        optimizer: the stage's optimiser.
        total_steps: optimiser steps of the whole run (passed by the stage).
        warmup_fraction: share of the steps spent warming up.
        start_divisor: the warm-up starts at the peak learning rate divided by this.
        final_divisor: the run ends at the starting learning rate divided by this.
    """

    interval = "step"

    def __init__(self, optimizer: torch.optim.Optimizer, total_steps: int = 1000, warmup_fraction: float = 0.2,
                 start_divisor: float = 25.0, final_divisor: float = 1e3):
        # torch's phases divide by the warm-up's length in steps: a run of a handful of steps
        # (a smoke test, a debug overlay) still gets at least two warm-up steps.
        total_steps = max(int(total_steps), math.ceil(2.0 / warmup_fraction))
        super().__init__(optimizer, max_lr=[group["lr"] for group in optimizer.param_groups], total_steps=total_steps,
                         pct_start=warmup_fraction, div_factor=start_divisor, final_div_factor=final_divisor,
                         cycle_momentum=False)

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore the position (the step reached) but keep this run's length.

        A run resumed with a larger ``max_epochs`` or ``max_steps`` is built with the new total
        (:meth:`~vipr.stages.base.StageModule.configure_optimizers`); torch would restore the old
        total with the rest of the state and refuse to step past it. The schedule is stretched
        over the new total instead, from the restored step (docs/design.md §6): the warm-up and
        decay keep their shares of the whole run, and from the next step on the learning rate is
        the new schedule's.
        """
        total_steps, phases = self.total_steps, self._schedule_phases
        super().load_state_dict(state_dict)
        if self.total_steps != total_steps:
            self.total_steps, self._schedule_phases = total_steps, phases
