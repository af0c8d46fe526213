"""Loading a trained stage from its checkpoint: safely, and only the stage that was asked for.

Every stage checkpoint records the stage that wrote it (``checkpoint["vipr_stage"]``, see
:class:`~vipr.stages.base.StageModule`). A later stage (PE, E2E, streaming inference) loads its
inputs through :func:`load_stage`, which reads with ``torch.load(weights_only=True)`` (tensors and
plain containers only: a pickled payload is refused, nothing in it runs) and refuses a checkpoint
of another stage with an error that names the file and both stages.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch

from vipr.core.errors import ConfigError


def stage_classes() -> dict[str, type]:
    """Stage name → LightningModule class (imported here to keep ``vipr --help`` light)."""
    from vipr.stages.apr import APRModule
    from vipr.stages.rpr import RPRModule

    classes = {"apr": APRModule, "rpr": RPRModule}
    try:
        from vipr.stages.pe import PEModule
        classes["pe"] = PEModule
    except ImportError:  # pragma: no cover - the PE module imports the two above
        pass
    try:
        from vipr.stages.e2e import E2EModule
        classes["e2e"] = E2EModule
    except ImportError:  # pragma: no cover
        pass
    return classes


def read_checkpoint(path: str | Path, *, key: str = "checkpoint") -> dict:
    """``torch.load(path, weights_only=True)`` with errors that name ``key`` and the file."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise ConfigError(f"{key} {path}: no such file")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else "unpickling refused"
        raise ConfigError(f"{key} {path}: refused, not a plain-tensor checkpoint ({first_line})") from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise ConfigError(f"{key} {path}: not a readable checkpoint ({error})") from None
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise ConfigError(f"{key} {path}: not a Lightning checkpoint (no state_dict)")
    return checkpoint


def read_stage_checkpoint(path: str | Path, stage: str, *, key: str = "checkpoint") -> dict:
    """:func:`read_checkpoint`, refusing a checkpoint that another stage wrote."""
    checkpoint = read_checkpoint(path, key=key)
    found = checkpoint.get("vipr_stage")
    if found != stage:
        written_by = f"the {found} stage" if found else "no vipr stage"
        raise ConfigError(f"{key} {path}: a checkpoint of {written_by}, expected one of the {stage} stage")
    return checkpoint


def load_stage(path: str | Path, stage: str, *, key: str = "checkpoint", map_location: str | torch.device = "cpu"):
    """The ``stage`` LightningModule stored at ``path``, in eval mode.

    Args:
        path: a checkpoint written by ``vipr fit`` (``runs/<name>/checkpoints/last.ckpt``).
        stage: the stage it must be: ``apr``, ``rpr``, ``pe`` or ``e2e``.
        key: the config key the path came from, for error messages (``model.apr_checkpoint``).

    Raises:
        ConfigError: a missing or unreadable file, a pickled payload, or another stage's checkpoint.
    """
    checkpoint = read_stage_checkpoint(path, stage, key=key)
    module_class = stage_classes()[stage]
    # LightningCLI adds bookkeeping keys such as ``_class_path``; they are not init arguments.
    hyper_parameters = {name: value for name, value in checkpoint.get("hyper_parameters", {}).items()
                        if not name.startswith("_")}
    if "pretrained_backbone" in hyper_parameters:
        # The trained weights come from the checkpoint; the ImageNet file may be gone by now.
        hyper_parameters["pretrained_backbone"] = None
    module = module_class(**hyper_parameters)
    missing, unexpected = module.load_state_dict(checkpoint["state_dict"], strict=False)
    if missing or unexpected:
        raise ConfigError(f"{key} {path}: weights do not match the {stage} network "
                          f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    return module.to(map_location).eval()
