"""Loading a flow network's weights from a local file (nothing is ever downloaded).

Files are read with ``torch.load(weights_only=True)``: tensors and plain containers only, no
pickled code. Every failure is a :class:`~vipr.core.errors.ConfigError` that names the file and,
for a file that does not fit the network, a few of the offending keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from vipr.core.errors import ConfigError
from vipr.flow._hashing import file_sha256

_SHOWN_KEYS = 4  # how many offending keys an error message lists


def _listing(items: list[str]) -> str:
    more = f", … ({len(items) - _SHOWN_KEYS} more)" if len(items) > _SHOWN_KEYS else ""
    return ", ".join(items[:_SHOWN_KEYS]) + more


def load_weights(network: nn.Module, path: str | Path, what: str) -> str:
    """Load the state dict in ``path`` into ``network`` strictly; returns the file's sha256.

    Accepts a plain state dict or a dict holding one under ``"state_dict"`` (the layout of the
    flownet2-pytorch checkpoints, which also carry ``epoch`` and ``best_EPE``). A ``module.``
    prefix on every key (a model saved inside ``nn.DataParallel``) is removed.

    Args:
        network: the freshly built network; its own state dict fixes the expected keys and shapes.
        path: the local weights file.
        what: the file's expected kind for messages, e.g. ``"FlowNet2-S_checkpoint.pth.tar"``.

    Raises:
        ConfigError: no such file; not a weights-only torch file; no state dict in it; missing or
            unexpected keys or wrong shapes.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise ConfigError(f"flow weights {path}: no such file (expected {what})")
    try:
        content = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - any unpickling failure means the same to the user
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ConfigError(
            f"flow weights {path}: not a weights-only torch file ({message}); expected {what}"
        ) from None
    state = content.get("state_dict", content) if isinstance(content, Mapping) else content
    if not isinstance(state, Mapping) or not all(isinstance(value, torch.Tensor) for value in state.values()):
        raise ConfigError(f"flow weights {path}: holds no state dict (a mapping of names to tensors); expected {what}")
    if state and all(key.startswith("module.") for key in state):
        state = {key.removeprefix("module."): value for key, value in state.items()}
    expected = network.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong_shape = sorted(
        f"{key} {tuple(state[key].shape)} instead of {tuple(expected[key].shape)}"
        for key in expected.keys() & state.keys()
        if state[key].shape != expected[key].shape
    )
    if missing or unexpected or wrong_shape:
        problems = "; ".join(
            f"{label} {len(items)}: {_listing(items)}"
            for label, items in (("missing keys", missing), ("unexpected keys", unexpected),
                                 ("wrong shapes", wrong_shape))
            if items
        )
        raise ConfigError(f"flow weights {path}: does not fit {type(network).__name__} ({problems}); expected {what}")
    network.load_state_dict(state, strict=True)
    return file_sha256(path)
