"""Torch weight files: read safely, load into a network with every key and shape checked.

Every weight file vipr opens (stage checkpoints, ImageNet GoogLeNet, FlowNet2-S, RAFT) goes
through :func:`read_weights`: ``torch.load(weights_only=True)``, so only tensors and plain
containers come back and a pickled payload is refused before anything in it runs. Every network
that takes weights from a file takes them through :func:`load_state_dict_checked`, which names
the missing, unexpected and mis-shaped keys instead of loading half a network.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from vipr.core.errors import ConfigError

# How many offending keys an error message lists.
SHOWN_KEYS = 4
#: ``pretrained_backbone`` of a stage rebuilt from its checkpoint: it started from pretrained
#: weights (so it is set up for them) but its trained weights come from the checkpoint.
FROM_CHECKPOINT = "checkpoint"


class UnreadableWeights(ConfigError):
    """A file that exists but does not load (cut short, garbled): not a refused pickle."""


def read_weights(path: str | Path, *, key: str, expected: str = "a weights-only torch file",
                 map_location: Any = "cpu", mmap: bool = False) -> Any:
    """``torch.load(path, weights_only=True)`` with one-line errors that name ``key`` and the file.

    Args:
        path: the file.
        key: the config key or option the path came from, e.g. ``ckpt_path``, ``model.pretrained_backbone``.
        expected: what the file should be, for the messages.
        mmap: map the tensors instead of reading them: for a look at a checkpoint's metadata,
            or weights that are copied into a network, only what is used is read.

    Raises:
        ConfigError: no such file, or a pickle that needs code (refused, nothing in it runs).
        UnreadableWeights: the file is truncated or not a torch file.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise ConfigError(f"{key} {path}: no such file (expected {expected})")
    if mmap:
        try:
            return torch.load(path, map_location=map_location, weights_only=True, mmap=True)
        except Exception:  # noqa: BLE001 - a file mmap cannot map (legacy format, cut short) is read as usual
            pass  # below, whose errors name what is wrong with it
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:
        first_line = (str(error).strip().splitlines() or ["unpickling refused"])[0]
        raise ConfigError(f"{key} {path}: refused, not a weights-only torch file ({first_line})") from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise UnreadableWeights(f"{key} {path}: not a readable torch file ({type(error).__name__}: {error})") from None


def state_dict_of(content: Any, *, key: str, path: str | Path, expected: str) -> dict[str, torch.Tensor]:
    """The state dict in a loaded weight file: the file itself, or its ``state_dict`` entry (Lightning,
    flownet2-pytorch); a ``module.`` prefix on every key (``nn.DataParallel``) is removed."""
    state = content.get("state_dict", content) if isinstance(content, Mapping) else content
    if not isinstance(state, Mapping) or not all(isinstance(value, torch.Tensor) for value in state.values()):
        raise ConfigError(f"{key} {path}: holds no state dict (a mapping of names to tensors); expected {expected}")
    if state and all(name.startswith("module.") for name in state):
        state = {name.removeprefix("module."): value for name, value in state.items()}
    return dict(state)


def _listing(items: list[str]) -> str:
    more = f", … ({len(items) - SHOWN_KEYS} more)" if len(items) > SHOWN_KEYS else ""
    return ", ".join(items[:SHOWN_KEYS]) + more


def load_state_dict_checked(network: nn.Module, state: Mapping[str, torch.Tensor], *, key: str, path: str | Path,
                            expected: str) -> None:
    """``network.load_state_dict(state, strict=True)`` after checking keys and shapes.

    Raises:
        ConfigError: naming the missing keys, unexpected keys and wrong shapes (a few of each).
    """
    wanted = network.state_dict()
    missing = sorted(set(wanted) - set(state))
    unexpected = sorted(set(state) - set(wanted))
    wrong_shape = sorted(f"{name} {tuple(state[name].shape)} instead of {tuple(wanted[name].shape)}"
                         for name in wanted.keys() & state.keys() if state[name].shape != wanted[name].shape)
    if missing or unexpected or wrong_shape:
        problems = "; ".join(f"{label} {len(items)}: {_listing(items)}"
                             for label, items in (("missing keys", missing), ("unexpected keys", unexpected),
                                                  ("wrong shapes", wrong_shape)) if items)
        raise ConfigError(f"{key} {path}: does not fit {type(network).__name__} ({problems}); expected {expected}")
    network.load_state_dict(state, strict=True)


def load_weights_file(network: nn.Module, path: str | Path, *, key: str, expected: str,
                      ignore: tuple[str, ...] = ()) -> None:
    """Load the state dict of the weights-only file ``path`` into ``network``, every key checked.

    Args:
        ignore: top-level module names whose weights the file may hold and ``network`` does not use
            (e.g. GoogLeNet's ``fc``, ``aux1``, ``aux2``).
    """
    state = state_dict_of(read_weights(path, key=key, expected=expected), key=key, path=path, expected=expected)
    state = {name: value for name, value in state.items() if name.split(".")[0] not in ignore}
    load_state_dict_checked(network, state, key=key, path=path, expected=expected)


#: Seconds a weights download waits for the server before it gives up (offline machines fail fast).
DOWNLOAD_TIMEOUT_S = 10.0


def hub_cache_file(url: str) -> Path:
    """Where ``torch.hub`` keeps the download of ``url``: ``<TORCH_HOME>/hub/checkpoints/<file name>``."""
    from urllib.parse import urlparse

    import torch.hub

    return Path(torch.hub.get_dir()) / "checkpoints" / Path(urlparse(url).path).name


def fetch_to_hub_cache(url: str, *, key: str, expected: str, progress: bool = True,
                       sha256: str | None = None) -> Path:
    """The file of ``url`` in torch.hub's cache, downloaded there first if it is missing.

    The download is torch.hub's: into a temporary file beside the target, renamed into place when
    complete (an interrupted download leaves no file that looks finished), and checked against the
    sha256 prefix in the file name where the publisher puts one there (torchvision's
    ``name-<hash>.pth``), or against ``sha256`` (hex digest, or a prefix of it) where the caller
    knows it. As in torch.hub, a file already in the cache is not checked again. A server that
    does not answer within :data:`DOWNLOAD_TIMEOUT_S` is an error naming the file to place in the
    cache and where it comes from.
    """
    import re
    import socket
    import urllib.error

    import torch.hub

    target = hub_cache_file(url)
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    digest = re.search(r"-([a-f0-9]{8,})\.", target.name)
    hash_prefix = sha256.lower() if sha256 is not None else digest.group(1) if digest else None
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(DOWNLOAD_TIMEOUT_S)
    try:
        torch.hub.download_url_to_file(url, str(target), hash_prefix, progress=progress)
    except (urllib.error.URLError, OSError, RuntimeError, ValueError) as error:
        reason = getattr(error, "reason", None) or error
        raise ConfigError(f"{key}: {target.name} is not in the torch hub cache and could not be downloaded "
                          f"({reason}); download {url} and place it at {target} (TORCH_HOME={target.parents[2]}), "
                          f"or give a local path to {expected}") from None
    finally:
        socket.setdefaulttimeout(previous)
    return target


def is_url(value: str | Path) -> bool:
    """Whether a weights setting is an ``http://`` or ``https://`` URL (a :class:`~pathlib.Path` never is)."""
    return isinstance(value, str) and value.lower().startswith(("http://", "https://"))


def weights_file(value: str | Path, *, key: str, expected: str, progress: bool = True) -> Path:
    """The local file of a weights setting: a path as it is, an http(s) URL through the torch hub cache.

    A URL is fetched with :func:`fetch_to_hub_cache` into ``<TORCH_HOME>/hub/checkpoints/<file
    name>``. Where the publisher gives the file's sha256 but does not put it in the name, append it
    as pip does, ``https://host/file.pth#sha256=<hex>``: the download is checked against it (the
    fragment is not sent to the server and is not part of the cached file's name).

    Raises:
        ConfigError: a malformed ``#sha256=`` fragment, or the download failed (see
            :func:`fetch_to_hub_cache`).
    """
    if not is_url(value):
        return Path(value).expanduser()
    import re
    from urllib.parse import urldefrag

    url, fragment = urldefrag(str(value))
    sha256 = None
    if fragment:
        match = re.fullmatch(r"sha256=([0-9a-fA-F]{8,64})", fragment)
        if match is None:
            raise ConfigError(f"{key} {value}: unknown URL fragment #{fragment} (expected #sha256=<hex digest>)")
        sha256 = match.group(1)
    return fetch_to_hub_cache(url, key=key, expected=expected, progress=progress, sha256=sha256)
