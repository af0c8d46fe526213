"""Checkpoints that survive a kill: atomic writes, a kept previous copy, weights-only loading.

Lightning's default (``TorchCheckpointIO``) stages a checkpoint in the system temp folder and
moves it into place, which is a copy (neither atomic nor fsynced) when the run folder is on
another filesystem, as on most clusters: a job killed during that copy leaves a half-written
``last.ckpt``. :class:`AtomicCheckpointIO`, used by every stage (wired in
:meth:`vipr.orchestration.cli.ViprCLI.instantiate_trainer` unless a config brings its own CheckpointIO):

* writes ``<folder>/.tmp-checkpoint-<hex>`` in the checkpoint's own folder, fsyncs it, and
  publishes it with ``os.replace`` (atomic within one filesystem), then fsyncs the folder;
* before replacing an existing checkpoint, keeps it as ``<name>.previous`` (a hard link, or a
  copy where links are not supported), so that ``last.ckpt`` always exists and the previous
  good one survives until the next save; a ``last.ckpt`` that does not load falls back to it,
  with a warning;
* refuses to save weights that are not finite (:class:`NonFiniteError`);
* loads weights-only (:func:`vipr.core.weights.read_weights`): a pickled payload is refused with
  a :class:`~vipr.core.errors.ConfigError` naming the file, and nothing in it runs.

Temp names hold neither ``ckpt_`` nor ``.ckpt``: Lightning numbers SLURM checkpoints by parsing
the digits of every file whose name contains ``ckpt_`` (``hpc_ckpt_<N>.ckpt``), and picks
``--ckpt_path last`` among ``*.ckpt`` files, so a leftover of a killed writer must match neither.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.checkpoint_io import CheckpointIO

from vipr.core.errors import ConfigError, NonFiniteError
from vipr.core.files import TEMP_PREFIX, is_disk_full, no_space
from vipr.core.weights import UnreadableWeights
from vipr.stages.checkpoints import check_stage, read_checkpoint, stage_of_class

logger = logging.getLogger(__name__)

TEMP_STEM = TEMP_PREFIX + "checkpoint-"
BACKUP_SUFFIX = ".previous"
# Lightning never overwrites a SLURM checkpoint (each save takes the next number), and a backup
# named after one would be counted as one.
HPC_PREFIX = "hpc_ckpt_"
# A temp file older than this belongs to a writer that was killed (a save takes seconds).
STALE_TEMP_SECONDS = 600.0


def non_finite_tensors(state_dict: dict[str, Any]) -> list[str]:
    """Names of the floating-point tensors in ``state_dict`` that hold a NaN or an infinity."""
    return [name for name, value in state_dict.items()
            if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all())]


def _fsync_folder(folder: Path) -> None:
    # Makes the rename itself durable; some filesystems cannot open a folder, which is harmless.
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


def backup_path(path: str | Path) -> Path:
    """Where the previous version of checkpoint ``path`` is kept: ``<path>.previous``."""
    path = Path(path)
    return path.with_name(path.name + BACKUP_SUFFIX)


def clean_temp_files(folder: str | Path, min_age_seconds: float = STALE_TEMP_SECONDS) -> int:
    """Delete checkpoint temp files of killed writers older than ``min_age_seconds``; returns how many."""
    removed = 0
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    now = time.time()
    for path in folder.glob(TEMP_STEM + "*"):
        try:
            if now - path.stat().st_mtime >= min_age_seconds:
                path.unlink()
                removed += 1
        except FileNotFoundError:
            pass
    return removed


class AtomicCheckpointIO(CheckpointIO):
    """Atomic, fsynced checkpoint writes in the checkpoint's own folder; weights-only loads.

    Args:
        keep_previous: keep the checkpoint being replaced as ``<name>.previous``.
    """

    def __init__(self, keep_previous: bool = True):
        self.keep_previous = keep_previous

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options, got {storage_options!r}")
        path = Path(path)
        bad = non_finite_tensors(checkpoint.get("state_dict", {}))
        if bad:
            raise NonFiniteError(f"refusing to save checkpoint {path}: non-finite weights in "
                                 f"{', '.join(bad[:5])}{' …' if len(bad) > 5 else ''}; the previous checkpoint "
                                 "is kept")
        path.parent.mkdir(parents=True, exist_ok=True)
        clean_temp_files(path.parent)
        temp = path.with_name(f"{TEMP_STEM}{uuid.uuid4().hex}")
        try:
            with open(temp, "wb") as handle:
                torch.save(checkpoint, handle)
                handle.flush()
                os.fsync(handle.fileno())
            if self.keep_previous and path.exists() and not path.name.startswith(HPC_PREFIX):
                self._keep_previous(path)
            os.replace(temp, path)
        except BaseException as error:
            temp.unlink(missing_ok=True)
            if is_disk_full(error):
                # The published checkpoint (and its .previous) are untouched.
                raise no_space(path) from None
            raise
        _fsync_folder(path.parent)

    @staticmethod
    def _keep_previous(path: Path) -> None:
        """Publish the current ``path`` as ``<path>.previous`` without ever removing ``path``."""
        staged = path.with_name(f"{TEMP_STEM}{uuid.uuid4().hex}")
        try:
            try:
                os.link(path, staged)
            except OSError:  # no hard links on this filesystem
                shutil.copyfile(path, staged)
                with open(staged, "rb") as handle:
                    os.fsync(handle.fileno())
            os.replace(staged, backup_path(path))
        except BaseException:
            staged.unlink(missing_ok=True)
            raise

    def load_checkpoint(self, path, map_location: Any = None, weights_only: bool | None = None) -> dict[str, Any]:
        # weights_only is always True here: a checkpoint is data, never code to run.
        path = Path(path)
        location = map_location if map_location is not None else "cpu"
        try:
            return read_checkpoint(path, key="ckpt_path", map_location=location)
        except UnreadableWeights as error:
            # Only a damaged file falls back; a pickled one is refused, never worked around.
            backup = backup_path(path)
            if not backup.is_file():
                raise
            logger.warning("%s; loading the previous checkpoint %s instead", error, backup)
            return read_checkpoint(backup, key="ckpt_path", map_location=location)

    def remove_checkpoint(self, path) -> None:
        for candidate in (Path(path), backup_path(path)):
            candidate.unlink(missing_ok=True)


def newest_hpc_checkpoint(folder: str | Path) -> Path | None:
    """The SLURM checkpoint Lightning would resume from: ``<folder>/hpc_ckpt_<N>.ckpt`` with the largest N."""
    folder = Path(folder)
    numbered = []
    for path in folder.glob(HPC_PREFIX + "*.ckpt") if folder.is_dir() else []:
        number = path.name[len(HPC_PREFIX):-len(".ckpt")]
        if number.isdigit():
            numbered.append((int(number), path))
    return max(numbered)[1] if numbered else None


def resolve_ckpt_path(trainer, command: str, ckpt_path: str | None) -> str | None:
    """The checkpoint ``vipr <command>`` loads, decided before Lightning's own rules.

    * ``last``: the newest (by modification time) of the ModelCheckpoint ``last*.ckpt`` files
      and the newest ``hpc_ckpt_<N>.ckpt`` in the run folder. Lightning's ``last`` ignores the
      hpc checkpoint, so a requeued job started with ``--ckpt_path last`` would fall back to the
      last epoch's checkpoint instead of the mid-epoch one saved on SIGUSR1. With none of them,
      ``last`` is kept (Lightning warns and starts fresh).
    * None on SLURM with an hpc checkpoint in the run folder: ``fit`` resumes from it (as
      Lightning does); ``validate``/``test``/``predict`` refuse, since Lightning would silently
      evaluate that mid-training checkpoint instead of the one meant (Lightning loads any hpc
      checkpoint of default_root_dir when ckpt_path is None on SLURM).
    * anything else: unchanged (the stage check and the weights-only load happen on loading).
    """
    from lightning.fabric.plugins.environments import SLURMEnvironment
    from lightning.pytorch.callbacks import ModelCheckpoint

    root = Path(trainer.default_root_dir)
    hpc = newest_hpc_checkpoint(root)
    if ckpt_path == "last":
        candidates = [] if hpc is None else [hpc]
        for callback in trainer.checkpoint_callbacks:
            if isinstance(callback, ModelCheckpoint) and callback.dirpath:
                candidates += Path(callback.dirpath).glob(callback.CHECKPOINT_NAME_LAST + "*" + callback.FILE_EXTENSION)
        existing = [path for path in candidates if path.is_file()]
        return str(max(existing, key=lambda path: path.stat().st_mtime_ns)) if existing else ckpt_path
    if ckpt_path is None and hpc is not None and SLURMEnvironment.detect() and command != "fit":
        raise ConfigError(f"running under SLURM with no --ckpt_path, Lightning would {command} the mid-training "
                          f"checkpoint {hpc}; pass --ckpt_path (e.g. {root / 'checkpoints' / 'last.ckpt'} or that file)")
    return ckpt_path


def check_checkpoint_stage(ckpt_path: str | Path, model_config) -> dict:
    """``ckpt_path`` read (tensors mapped, not read); ConfigError unless it is a readable weights-only
    checkpoint of the configured model's stage.

    ``model_config`` is the ``model`` section of the parsed config (``class_path`` + ``init_args``);
    a model class without a ``stage`` (not a vipr stage) is not checked beyond the load.
    """
    checkpoint = read_checkpoint(ckpt_path, key="ckpt_path", mmap=True)
    stage = stage_of_class(model_config.get("class_path") if model_config is not None else None)
    if stage:
        check_stage(checkpoint, stage, key="ckpt_path", path=ckpt_path)
    return checkpoint
