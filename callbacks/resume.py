"""A resumable ``last.ckpt`` at the end of every epoch, on a time interval, and when a run is stopped.

Lightning's ``ModelCheckpoint(save_last=True, save_top_k=0)`` writes ``last.ckpt`` only in a step
in which it also wrote a top-k checkpoint, so with no top-k it writes nothing until fit ends: a
run killed on epoch 39 of 40 restarts from zero. :class:`ResumeCheckpoint` (the CLI's
``checkpoint`` section, on for every stage) writes ``last.ckpt``

* at the end of every training epoch (after that epoch's validation, if any);
* within an epoch, once ``interval_minutes`` have passed since the last write (for epochs
  longer than that); the decision is rank 0's, so that DDP ranks save together;
* when the run is stopped: SIGTERM (a preemption, ``timeout``, a container stop, SLURM's
  time limit without ``--signal``) and Ctrl-C (SIGINT) are noted, the step in progress
  finishes, ``last.ckpt`` is written and the run ends with :class:`TrainingInterrupted`
  (the CLI exits 128 + the signal number). A second Ctrl-C stops at once.

Under DDP every rank notes a signal itself and the ranks decide together, at the end of every
training step and epoch, whether any of them was stopped; then they save and stop in the same
step, whichever ranks the signal reached (SLURM signals all; ``kill`` of the launcher one). A
signal during validation takes effect at the epoch's end, after its ``last.ckpt``.

Resuming needs only ``last.ckpt`` (and the previous copy that
:class:`~vipr.orchestration.checkpoint_io.AtomicCheckpointIO` keeps while writing the next); a mid-epoch one
resumes exactly (``vipr.data.resumable``). Everything ModelCheckpoint offers (``monitor``,
``save_top_k``, ``filename``, …) still works for keeping the best checkpoints besides.
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.utilities.exceptions import SIGTERMException
from lightning.pytorch.utilities.rank_zero import rank_zero_info

from vipr.core.errors import ConfigError, TrainingInterrupted
from vipr.data.resumable import follow_training_progress


class ResumeCheckpoint(ModelCheckpoint):
    """``last.ckpt`` every epoch, every ``interval_minutes`` within one, and on SIGTERM or Ctrl-C.

    Args:
        interval_minutes: the longest training time between two writes within an epoch; ``null``
            writes only at epoch ends and on a stop.
        save_top_k: best checkpoints to keep besides ``last.ckpt`` (with ``monitor``); 0 keeps none.
        **kwargs: ModelCheckpoint's other arguments (``save_last`` is always true here).
    """

    def __init__(self, interval_minutes: float | None = 15.0, save_top_k: int = 0, **kwargs: Any):
        if kwargs.pop("save_last", None) is False:
            raise ConfigError("checkpoint.save_last cannot be false: resuming needs last.ckpt "
                              "(trainer.enable_checkpointing: false turns checkpoints off)")
        super().__init__(save_last=True, save_top_k=save_top_k, **kwargs)
        if interval_minutes is not None and interval_minutes <= 0:
            raise ConfigError(f"checkpoint.interval_minutes must be positive or null, got {interval_minutes}")
        self.interval_minutes = interval_minutes
        self._last_write = time.monotonic()
        self._stop_signal: int | None = None  # noted by our handlers, or a SIGTERM seen via Lightning
        self._previous_handlers: dict[int, Any] = {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        # A run folder copied or moved elsewhere (off a cluster, to scratch): Lightning keeps no
        # record of its last.ckpt then and would write last-v1.ckpt beside it. It is the same run.
        if not self.last_model_path and self.dirpath is not None:
            self.last_model_path = str(Path(self.dirpath) / f"{self.CHECKPOINT_NAME_LAST}{self.FILE_EXTENSION}")

    # --- when to write ---------------------------------------------------------------------------

    def setup(self, trainer, pl_module, stage: str) -> None:
        super().setup(trainer, pl_module, stage)
        if stage != "fit":
            return
        self._stop_signal = None
        # Lightning registers its signal handlers after the set-up and the restore, just before
        # the sanity check and the data loaders' start (Trainer._run): ours take over right then,
        # so that a signal before the first step is noted the same way (under DDP Lightning's
        # would run a collective inside the handler; see _install_signal_handlers).
        connector = trainer._signal_connector
        register = connector.register_signal_handlers

        def register_then_ours() -> None:
            register()
            self._install_signal_handlers(trainer)

        connector.register_signal_handlers = register_then_ours

    def on_train_start(self, trainer, pl_module) -> None:
        self._last_write = time.monotonic()
        self._install_signal_handlers(trainer)  # where set-up ran without Lightning's registration
        # Under DDP the training loader's sampler is Lightning's, which would start a resumed
        # epoch at its first batch: link it to the restored loop progress (vipr.data.resumable).
        follow_training_progress(trainer)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)
        stop = self._agreed_stop(trainer)
        due = (self.interval_minutes is not None
               and time.monotonic() - self._last_write >= 60.0 * self.interval_minutes)
        if trainer.world_size > 1:
            # One decision for all ranks: a save is collective (Lightning's barrier).
            due = trainer.strategy.broadcast(due)
        if stop or due:
            self._write_last(trainer)
        if stop:
            self._raise_stop(trainer)

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        super().on_train_epoch_end(trainer, pl_module)
        self._write_last(trainer)
        # A stop noted during the epoch's validation (under DDP nothing else acts on it, see
        # _install_signal_handlers): the epoch's last.ckpt is written, so stop here.
        if self._agreed_stop(trainer):
            self._raise_stop(trainer)

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        # A stop that arrived outside a training step (during validation: Lightning's
        # SIGTERMException, raised between batches): the weights are those of the last finished
        # step, and the loop's progress says where to go on.
        if isinstance(exception, SIGTERMException):
            self._write_last(trainer)
        self._restore_signal_handlers()

    def on_train_end(self, trainer, pl_module) -> None:
        super().on_train_end(trainer, pl_module)
        self._restore_signal_handlers()

    def teardown(self, trainer, pl_module, stage: str) -> None:
        self._restore_signal_handlers()

    def _write_last(self, trainer) -> None:
        if self._should_skip_saving_checkpoint(trainer):
            return
        self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))
        self._last_write = time.monotonic()

    # --- stopping on a signal --------------------------------------------------------------------

    def _stop_requested(self, trainer) -> bool:
        if trainer.received_sigterm and self._stop_signal is None:
            self._stop_signal = signal.SIGTERM
        return self._stop_signal is not None

    def _agreed_stop(self, trainer) -> bool:
        """Whether to stop now: this rank was signalled, or under DDP any rank (collective: every
        rank calls it at the same point). A rank stopped by another's signal takes its number."""
        self._stop_requested(trainer)
        if trainer.world_size > 1:
            noted = torch.tensor(self._stop_signal or 0, device=trainer.strategy.root_device)
            self._stop_signal = int(trainer.strategy.reduce(noted, reduce_op="max")) or None
        return self._stop_signal is not None

    def _raise_stop(self, trainer) -> None:
        name = signal.Signals(self._stop_signal).name
        where = f"epoch {trainer.current_epoch}, step {trainer.global_step}"
        saved = f"saved {self.last_model_path}" if self.last_model_path else "no checkpoint written"
        raise TrainingInterrupted(f"stopped by {name} at {where}; {saved}; the same command with "
                                  "--ckpt_path last resumes there", self._stop_signal)

    def _install_signal_handlers(self, trainer) -> None:
        if threading.current_thread() is not threading.main_thread() or self._previous_handlers:
            return

        def note_sigint(signum, frame) -> None:
            if self._stop_signal is not None:  # the second Ctrl-C: stop now, without a checkpoint
                self._restore_signal_handlers()
                raise KeyboardInterrupt
            self._stop_signal = signal.SIGINT
            rank_zero_info("vipr: Ctrl-C: writing last.ckpt after this step, then stopping "
                           "(Ctrl-C again stops at once, without it)")

        self._previous_handlers[signal.SIGINT] = signal.signal(signal.SIGINT, note_sigint)
        if trainer.world_size > 1:
            # Under DDP, Lightning's SIGTERM handler (2.6) runs a collective (dist.broadcast)
            # inside the handler, wherever the rank happens to be, and rank 0 forwards the
            # signal to the ranks it launched. When every rank is signalled (SLURM) a rank
            # handles SIGTERM twice, broadcasts twice to rank 0's once, and the ranks deadlock
            # in unmatched collectives. Lightning's flag is also acted on by each rank alone
            # (between validation batches, after a step), while the others wait in the next
            # collective. So under DDP this handler replaces Lightning's during training: it
            # only notes the signal, and the ranks act on it together (on_train_batch_end,
            # on_train_epoch_end).
            def note_sigterm(signum, frame) -> None:
                if self._stop_signal is None:
                    self._stop_signal = signal.SIGTERM

            self._previous_handlers[signal.SIGTERM] = signal.signal(signal.SIGTERM, note_sigterm)

    def _restore_signal_handlers(self) -> None:
        if not self._previous_handlers or threading.current_thread() is not threading.main_thread():
            return
        for signum, handler in self._previous_handlers.items():
            if handler is not None:  # None: one not set from Python, which cannot be put back
                signal.signal(signum, handler)
        self._previous_handlers = {}
