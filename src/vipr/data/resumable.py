"""A training order that a resumed run repeats exactly, also from a mid-epoch checkpoint.

A shuffled DataLoader draws each epoch's order from the global random state, which a resumed
run does not have, and after a mid-epoch (SLURM hpc) checkpoint Lightning starts the epoch's
iterator afresh, so the resumed run would see other windows than the uninterrupted one (Lightning
warns "your dataloader is not resumable"). :class:`ResumableSampler` makes the order of epoch
``e`` a function of ``(seed, e)`` only, and on a restart inside an epoch skips the batches the
trainer has already completed (``fit_loop.epoch_loop.batch_progress``, which the checkpoint
restores), so that steps K+1…N of a resumed run train on the same batches as in one run.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator

import torch
from torch.utils.data import DataLoader, Sampler

# Keeps the per-epoch seeds of neighbouring base seeds apart.
_EPOCH_STRIDE = 1_000_003


class ResumableSampler(Sampler[int]):
    """Indices ``0…size-1`` in an order fixed by ``(seed, epoch)``, without the first ``done`` batches.

    Args:
        size: dataset length.
        batch_size: the loader's batch size (to turn completed batches into skipped indices).
        seed: base seed (the run's ``seed_everything``).
        progress: ``() -> (epoch, completed batches of that epoch to skip)``, asked when an
            epoch's iteration begins; None from it (no trainer: a plain loop over the loader)
            counts the iterations as epochs instead.
        shuffle: False keeps the dataset order (only the skipping applies).
    """

    def __init__(self, size: int, batch_size: int, seed: int, progress: Callable[[], tuple[int, int] | None],
                 shuffle: bool = True):
        self.size = size
        self.batch_size = batch_size
        self.seed = seed
        self.progress = progress
        self.shuffle = shuffle
        self.iterations = 0

    def __len__(self) -> int:
        return self.size

    def order(self, epoch: int) -> torch.Tensor:
        """The ``(size,)`` index order of ``epoch``."""
        if not self.shuffle:
            return torch.arange(self.size)
        generator = torch.Generator().manual_seed((self.seed + _EPOCH_STRIDE * epoch) % 2**63)
        return torch.randperm(self.size, generator=generator)

    def __iter__(self) -> Iterator[int]:
        progress = self.progress()
        epoch, done = progress if progress is not None else (self.iterations, 0)
        self.iterations += 1
        return iter(self.order(epoch)[done * self.batch_size:].tolist())


class ResumableDataLoader(DataLoader):
    """A DataLoader that Lightning treats as resumable (``state_dict``/``load_state_dict``).

    Its position lives in the trainer's own loop progress (see :class:`ResumableSampler`), so
    the state is empty; having the methods tells Lightning not to warn about mid-epoch resumes.

    Its iterator starts at the first batch asked for, not when it is made: Lightning makes the
    training iterator (``FitLoop.setup_data``) before its loops have applied a restored
    checkpoint's progress, and worker processes would draw the sampler's indices at once, with
    the epoch and position as they stood in the checkpoint, not as Lightning then resumes.
    """

    def __iter__(self):
        return _StartAtFirstBatch(super().__iter__)

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        pass


class _StartAtFirstBatch:
    """An iterator that calls ``start()`` for the real one at the first ``next()``."""

    def __init__(self, start: Callable[[], Iterator]):
        self._start = start
        self._iterator: Iterator | None = None

    def __iter__(self):
        return self

    def __next__(self):
        if self._iterator is None:
            self._iterator = self._start()
        return next(self._iterator)


def leave_stop_signals_to_the_trainer(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: workers ignore SIGINT and SIGTERM.

    Ctrl-C reaches every process of the terminal's group, and SLURM signals every process of a
    job step; a worker that dies of it makes PyTorch raise in the main process at any point, also
    mid-step. The main process handles both (``vipr.callbacks.ResumeCheckpoint``: finish the step,
    write ``last.ckpt``, stop) and shuts its workers down; they also exit when it dies.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def trainer_progress(trainer) -> tuple[int, int] | None:
    """``(epoch, completed batches to skip)`` of ``trainer``'s fit loop; None without one."""
    if trainer is None:
        return None
    loop = trainer.fit_loop
    # Only the trainer's own training iteration resumes; another pass over the training data
    # (the APR's batch-norm re-estimation during validation) starts at the epoch's beginning.
    done = loop.epoch_loop.batch_progress.current.completed if loop.restarting and trainer.training else 0
    return trainer.current_epoch, done
