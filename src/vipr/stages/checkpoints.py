"""Stage checkpoints: what one stage hands the next (docs/design.md, "Stage checkpoints").

A stage checkpoint (``runs/<name>/checkpoints/last.ckpt``) is a Lightning checkpoint with three
entries of vipr's own, written by :meth:`vipr.stages.base.StageModule.on_save_checkpoint`:

* ``vipr_stage``: the stage that wrote it (``apr``, ``rpr``, ``pe``, ``e2e``);
* ``vipr_data``: how the stage's inputs were prepared (its DataModule's ``settings()``: dataset,
  image sizes and crop, flow backend and preprocessing), so that a later stage (the PE, the E2E
  variant, the EKF baseline, streaming inference) prepares frames exactly as training did;
* ``vipr_rng``: the random states, for an exact resume;
* ``vipr_resume``: what a resumed fit must keep (batch size, dataset), :func:`check_resume`.

This module is the one place that reads them: every checkpoint is read weights-only
(:func:`vipr.core.weights.read_weights`), and a checkpoint of another stage is refused with an
error that names the file and both stages.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from vipr.core.errors import ConfigError
from vipr.core.files import file_version
from vipr.core.weights import FROM_CHECKPOINT, read_weights

STAGE = "vipr_stage"
DATA = "vipr_data"
RNG = "vipr_rng"
RESUME = "vipr_resume"
# Where checkpoints written before vipr_data kept the settings: the DataModule's state_dict.
LEGACY_DATA = "PoseDataModule"


def read_checkpoint(path: str | Path, *, key: str = "ckpt_path", map_location: Any = "cpu", mmap: bool = False) -> dict:
    """A Lightning checkpoint read weights-only (``mmap``: tensors mapped, not read); ConfigError naming
    ``key`` and the file otherwise."""
    checkpoint = read_weights(path, key=key, expected="a checkpoint written by vipr fit", map_location=map_location,
                              mmap=mmap)
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise ConfigError(f"{key} {path}: not a Lightning checkpoint (no state_dict)")
    return checkpoint


def check_stage(checkpoint: dict, stage: str, *, key: str, path: str | Path) -> None:
    """ConfigError unless ``checkpoint`` was written by ``stage``."""
    found = checkpoint.get(STAGE)
    if found != stage:
        origin = f"of the {found} stage" if found else "of no vipr stage"
        raise ConfigError(f"{key} {path}: a checkpoint {origin}, expected one of the {stage} stage "
                          "(each stage resumes from, and builds on, its own run folder only)")


def read_stage_checkpoint(path: str | Path, stage: str, *, key: str) -> dict:
    """:func:`read_checkpoint`, refusing another stage's checkpoint and naming the command that makes a missing one.

    The tensors are mapped, not read: a stage built on this one reads its settings here and copies
    the weights into its own network (``load_state_dict``), so only what is used is ever read."""
    if not Path(path).expanduser().is_file():
        raise ConfigError(missing_checkpoint_message(key, path, stage))
    identity = file_version(Path(path).expanduser())
    checkpoint = _mapped.pop(identity, None)
    if checkpoint is None:
        checkpoint = read_checkpoint(path, key=key, mmap=True)
    _mapped[identity] = checkpoint
    while len(_mapped) > _MAPPED_KEPT:
        _mapped.pop(next(iter(_mapped)))
    check_stage(checkpoint, stage, key=key, path=path)
    return checkpoint


# The checkpoints read_stage_checkpoint mapped last, by file identity and version: a pipeline reads
# the APR's and RPR's checkpoints for the settings and weights of every stage built on them, and
# the weights-only unpickler's pass over a checkpoint's entries is slow in Python. Its callers read
# the dict and copy weights out of it; none changes it. A rewritten checkpoint is another
# version (vipr.core.files.file_version).
_MAPPED_KEPT = 8
_mapped: dict[tuple, dict] = {}


def class_of(class_path: str | None) -> type | None:
    """The class a config's ``class_path`` names (None: none, or it does not import)."""
    if not class_path:
        return None
    module_name, _, class_name = class_path.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError, ValueError):
        return None  # jsonargparse reports a bad class_path itself


def stage_of_class(class_path: str | None) -> str | None:
    """The ``stage`` of the model class a config names (None: not a vipr stage, or unknown)."""
    return getattr(class_of(class_path), "stage", None) or None


def data_settings(checkpoint: dict, *, key: str, path: str | Path) -> dict:
    """How the stage that wrote ``checkpoint`` prepared its inputs (see the module docstring)."""
    settings = checkpoint.get(DATA) or checkpoint.get(LEGACY_DATA, {}).get("settings")
    if not isinstance(settings, dict):
        raise ConfigError(f"{key} {path}: the checkpoint does not record how its inputs were prepared "
                          "(written by an older vipr); train that stage again with `vipr fit`")
    return settings


def missing_checkpoint_message(key: str, path: str | Path, stage: str) -> str:
    """The error for a stage checkpoint that does not exist yet, naming the command that makes it."""
    path = Path(path)
    run = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    family = run.parent.name or "quickstart"
    return (f"{key} {path}: no such file; train the {stage.upper()} first, e.g. "
            f"`vipr fit --config configs/{stage}_{family}.yaml` (its run folder is {run})")


# Where an APR's or E2E's normalisation buffers and heads moved when their networks took them in.
_MOVED = {"image_mean": "network.normalise.image_mean", "image_std": "network.normalise.image_std",
          "position_mean": "network.regressor.position_mean", "position_scale": "network.regressor.position_scale"}


def earlier_network_layout(state_dict: dict, prefix: str, *_) -> None:
    """A load-state-dict pre-hook of the APR and E2E stages: a checkpoint from before their
    networks held the normalisation has its buffers and heads under the names they have now
    (the same values, so the same poses)."""
    for old in [key for key in state_dict if key.startswith(prefix)]:
        name = old[len(prefix):]
        if name in _MOVED:
            state_dict[prefix + _MOVED[name]] = state_dict.pop(old)
        elif name.startswith(("network.heads.", "network.temporal.")):
            state_dict[prefix + "network.regressor." + name[len("network."):]] = state_dict.pop(old)


def load_stage(path: str | Path, module_class: type, *, key: str, map_location: Any = "cpu"):
    """The trained stage stored at ``path``: a ``module_class`` LightningModule in eval mode.

    Args:
        path: a checkpoint written by ``vipr fit`` of that stage.
        module_class: the stage's LightningModule class (its ``stage`` attribute is checked).
        key: the option the path came from, for error messages (``data.apr_checkpoint``).

    Raises:
        ConfigError: a missing or unreadable file, a pickled payload, another stage's checkpoint,
            or weights that do not fit.
    """
    checkpoint = read_stage_checkpoint(path, module_class.stage, key=key)
    # LightningCLI adds bookkeeping keys such as ``_class_path``; the optimizer and scheduler
    # are stored as their configs, and a loaded stage only runs forward.
    arguments = {name: value for name, value in checkpoint.get("hyper_parameters", {}).items()
                 if not name.startswith("_") and name not in ("optimizer", "lr_scheduler")}
    if arguments.get("pretrained_backbone") is not None:
        # The trained weights come from the checkpoint; the ImageNet file may be gone by now.
        arguments["pretrained_backbone"] = FROM_CHECKPOINT
    module = module_class(**arguments)
    missing, unexpected = module.load_state_dict(checkpoint["state_dict"], strict=False)
    if missing or unexpected:
        raise ConfigError(f"{key} {path}: weights do not fit the {module_class.stage} network "
                          f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    return module.to(map_location).eval()


def resume_record(datamodule: Any) -> dict:
    """What a fit resumed from a checkpoint must keep: the batch size (the restored position in an
    epoch counts batches) and the dataset (format, scenes, the root's folder name: a copy of the
    data in another place is the same data)."""
    record: dict = {"batch_size": getattr(datamodule, "batch_size", None)}
    if hasattr(datamodule, "dataset_identity"):
        identity = datamodule.dataset_identity()
        record["dataset"] = {"format": identity["format"], "scenes": identity["scenes"],
                             "name": Path(identity["root"]).name}
    return record


def check_resume(checkpoint: dict, datamodule: Any, module: Any, *, path: str | Path) -> None:
    """ConfigError where a fit resumed from ``checkpoint`` would not go on as the interrupted run
    did: another batch size, another dataset, another model argument (a width, a loss weight, a
    learning rate the restored optimiser would override). A longer run (``max_epochs``,
    ``max_steps``) is honoured (vipr.stages.schedules.OneCycle)."""
    recorded, now = checkpoint.get(RESUME, {}), resume_record(datamodule)
    names = {"batch_size": "data.batch_size", "dataset": "dataset"}
    for key, option in names.items():
        if key in recorded and key in now and recorded[key] != now[key]:
            raise ConfigError(f"ckpt_path {path}: the run was trained with {option} {recorded[key]}, this one has "
                              f"{now[key]}; a resume goes on with the interrupted run's settings (give them again, "
                              "or start a new run folder without --ckpt_path)")
    before = {name: value for name, value in checkpoint.get("hyper_parameters", {}).items()
              if not name.startswith("_") and name not in ("optimizer", "lr_scheduler")}
    changed = [f"model.{name} {before[name]!r} → {value!r}" for name, value in dict(module.hparams).items()
               if name in before and before[name] != value]
    stored = checkpoint.get("state_dict", {})
    mismatched = [name for name, tensor in module.state_dict().items()
                  if name in stored and tuple(stored[name].shape) != tuple(tensor.shape)]
    if changed or mismatched:
        raise ConfigError(f"ckpt_path {path}: the model differs from the checkpoint's "
                          f"({', '.join(changed) or 'weights of other shapes: ' + mismatched[0]}); a resume goes on "
                          "with the network and settings it trained (give them again, or start a new run folder "
                          "without --ckpt_path)")
