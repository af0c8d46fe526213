"""Stop or skip a training step whose loss or gradients are NaN or infinite, and name it.

One non-finite value in an optimiser step spreads through Adam's moments into every weight, and
from then on every checkpoint is garbage. :class:`NonFiniteGuard` (on for every stage: the CLI
always adds it, ``--nonfinite.action``) looks at each step's loss before backward and at the
gradients just before the optimiser step:

* ``action: stop`` (default): the step is not applied and training ends with a
  :class:`~vipr.core.errors.NonFiniteError` naming the step (the CLI prints
  ``vipr: error: …`` and exits 2); the checkpoints on disk are those of the last good epoch.
* ``action: skip``: the step is not applied (every gradient set to None, so the optimiser leaves
  weights and moments alone), a warning names it, and training goes on; more than
  ``max_skips`` skipped steps in one run stop it as above.

Under ``precision: 16-mixed`` infinite gradients are the GradScaler's business (it skips those
steps and lowers its scale), so only the loss is checked there. Weights are checked when a
checkpoint is written (:class:`~vipr.orchestration.checkpoint_io.AtomicCheckpointIO` refuses non-finite ones).
"""

from __future__ import annotations

import logging
from typing import Literal

import torch
from lightning.pytorch import Callback

from vipr.core.errors import NonFiniteError

logger = logging.getLogger(__name__)


class NonFiniteGuard(Callback):
    """Stop (default) or skip an optimiser step with a non-finite loss or gradient.

    Args:
        action: ``stop`` or ``skip``.
        max_skips: with ``skip``, the most steps skipped in one run before it stops anyway.
    """

    def __init__(self, action: Literal["stop", "skip"] = "stop", max_skips: int = 100):
        if action not in ("stop", "skip"):
            raise ValueError(f"nonfinite.action must be 'stop' or 'skip', got {action!r}")
        self.action = action
        self.max_skips = max_skips
        self.skipped: list[int] = []  # global steps whose update was not applied
        self._bad_loss: float | None = None

    def on_before_backward(self, trainer, pl_module, loss: torch.Tensor) -> None:
        self._bad_loss = None if bool(torch.isfinite(loss.detach()).all()) else float(loss.detach().float().sum())

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        problem = None
        if self._bad_loss is not None:
            problem = f"loss {self._bad_loss}"
        elif "16-mixed" not in str(trainer.precision):
            bad = non_finite_gradients(pl_module)
            if bad:
                problem = f"gradient of {', '.join(bad[:3])}{' …' if len(bad) > 3 else ''}"
        self._bad_loss = None
        if problem is None:
            return
        # Not applying the step: optimisers skip parameters without a gradient.
        for group in optimizer.param_groups:
            for parameter in group["params"]:
                parameter.grad = None
        where = (f"non-finite {problem} at step {trainer.global_step} "
                 f"(epoch {trainer.current_epoch}, batch {trainer.fit_loop.epoch_loop.batch_idx})")
        self.skipped.append(trainer.global_step)
        if self.action == "stop":
            raise NonFiniteError(f"{where}; stopped without applying it (--nonfinite.action skip skips such steps)")
        if len(self.skipped) > self.max_skips:
            raise NonFiniteError(f"{where}; {len(self.skipped)} steps skipped, more than "
                                 f"nonfinite.max_skips={self.max_skips}: stopped")
        logger.warning("%s; skipped (%d so far)", where, len(self.skipped))


def non_finite_gradients(module: torch.nn.Module) -> list[str]:
    """The names of ``module``'s parameters whose gradient holds a NaN or an infinity.

    A NaN or an infinity anywhere makes the gradients' total 2-norm non-finite, so one norm over
    all of them (a reduction per tensor, no boolean mask) clears the usual step.
    Only a non-finite total is looked into tensor by tensor, which also tells gradients whose norm
    merely overflows float32 from one that holds a non-finite value. (A mask per tensor on every
    step scanned a boolean copy of every gradient, a visible share of a small network's step.)
    """
    named = [(name, parameter.grad) for name, parameter in module.named_parameters() if parameter.grad is not None]
    if not named or bool(torch.isfinite(torch.nn.utils.get_total_norm([grad for _, grad in named], 2.0))):
        return []
    return [name for name, grad in named if not bool(torch.isfinite(grad).all())]
