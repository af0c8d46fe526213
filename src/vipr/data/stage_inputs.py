"""The PE's inputs (paper §3.3): the frozen APR's and RPR's predictions for every window.

The PE trains on the outputs of two finished stages. They do not change while it trains, so
they are computed once per split, with the stages in eval mode, and cached as a ``.npz`` of
plain arrays (no pickle) under ``<data cache_dir>/pe-inputs/``. The cache key covers both
checkpoint files' bytes, the windows (sequence, start) and how the images were prepared, so a
retrained stage or other data never serve stale predictions.

Frames are prepared exactly as each stage was trained: the image and flow settings come from
the stage checkpoints (``PoseDataModule.settings()`` is stored in every checkpoint), and only
the dataset (root, format, scenes, splits) comes from the PE's own data section.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vipr.core.errors import ConfigError
from vipr.flow._hashing import canonical_json, file_sha256
from vipr.core.files import atomic_write_bytes

# Where Lightning stores a DataModule's state_dict in a checkpoint: its class's qualified name.
DATAMODULE_STATE = "PoseDataModule"
FORMAT_VERSION = 1


@dataclass
class WindowPredictions:
    """APR and RPR outputs of N windows (frames t-1, t, t+1, t+2 of one sequence).

    Attributes:
        sequences: N sequence names; ``starts``: ``(N,)`` index of each window's first frame.
        p, q: the APR's poses of frames t-1, t, t+1: ``(N, 3, 3)`` metres (world), ``(N, 3, 4)``
            (w, x, y, z, unnormalised as the APR outputs them).
        dp, dq: the RPR's relative poses of the pairs (t-1,t), (t,t+1), (t+1,t+2): ``(N, 3, 3)``
            metres in each pair's first camera frame, ``(N, 3, 4)``.
    """

    sequences: list[str]
    starts: torch.Tensor
    p: torch.Tensor
    q: torch.Tensor
    dp: torch.Tensor
    dq: torch.Tensor

    def __len__(self) -> int:
        return len(self.sequences)

    def rows(self, sequences: list[str], starts: torch.Tensor) -> torch.Tensor:
        """Row indices of the windows ``(sequence, start)``; an unknown window is a ConfigError."""
        if not hasattr(self, "_rows"):
            self._rows = {(name, int(start)): row for row, (name, start) in enumerate(zip(self.sequences, self.starts))}
        try:
            return torch.tensor([self._rows[(name, int(start))] for name, start in zip(sequences, starts)])
        except KeyError as error:
            raise ConfigError(f"no cached APR/RPR prediction for window {error.args[0]}") from None

    def take(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.p[rows], self.q[rows], self.dp[rows], self.dq[rows]

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        np.savez(buffer, version=np.array(FORMAT_VERSION), sequences=np.array(self.sequences, dtype=str),
                 starts=self.starts.numpy(), p=self.p.numpy(), q=self.q.numpy(), dp=self.dp.numpy(),
                 dq=self.dq.numpy())
        return buffer.getvalue()

    @classmethod
    def load(cls, path: Path) -> "WindowPredictions":
        with np.load(path, allow_pickle=False) as arrays:
            if int(arrays["version"]) != FORMAT_VERSION:
                raise ValueError(f"version {int(arrays['version'])}")
            values = {name: torch.from_numpy(arrays[name].copy()) for name in ("starts", "p", "q", "dp", "dq")}
            return cls(sequences=[str(name) for name in arrays["sequences"]], **values)


def stage_data_settings(checkpoint: dict, path: str | Path, key: str) -> dict:
    """The data settings (image frames, sizes, flow) a stage checkpoint was trained with."""
    settings = checkpoint.get(DATAMODULE_STATE, {}).get("settings")
    if settings is None:
        raise ConfigError(f"{key} {path}: the checkpoint does not record its data settings "
                          "(written by an older vipr); train the stage again with `vipr fit`")
    return settings


def cache_key(checkpoints: list[Path], split: str, windows: list[tuple[str, int]], preparation: dict) -> str:
    """A digest over both stage checkpoints' bytes, the windows and the image preparation."""
    description = {
        "version": FORMAT_VERSION,
        "checkpoints": [file_sha256(path) for path in checkpoints],
        "split": split,
        "windows": hashlib.sha256(canonical_json(windows).encode()).hexdigest(),
        "preparation": preparation,
    }
    return hashlib.sha256(canonical_json(description).encode()).hexdigest()[:32]


@torch.no_grad()
def compute_window_predictions(apr, rpr, loader, augmentation, device: torch.device, *, augment: bool = False,
                               progress: bool = True, description: str = "PE inputs") -> WindowPredictions:
    """Run the APR and RPR (eval mode) over every batch of ``loader``.

    Args:
        apr, rpr: the stage LightningModules (:class:`~vipr.stages.apr.APRModule`, ``RPRModule``).
        loader: batches of the input DataModule: images of t-1, t, t+1 and zone features.
        augmentation: the DataModule's :class:`~vipr.data.augmentation.WindowAugmentation`.
        augment: random crops and colour jitter (as in training) instead of centre crops.
    """
    from tqdm import tqdm

    apr.eval().to(device)
    rpr.eval().to(device)
    parts: dict[str, list] = {name: [] for name in ("sequences", "starts", "p", "q", "dp", "dq")}
    for batch in tqdm(loader, desc=description, unit="batch", disable=not progress, leave=False):
        images = augmentation(batch["images"].to(device), train=augment)
        p, q = apr(images)
        dp, dq = rpr(batch["zones"].to(device))
        parts["sequences"].extend(batch["sequence"])
        parts["starts"].append(batch["start"].long())
        for name, value in (("p", p), ("q", q), ("dp", dp), ("dq", dq)):
            parts[name].append(value.float().cpu())
    return WindowPredictions(sequences=parts["sequences"],
                             **{name: torch.cat(parts[name]) for name in ("starts", "p", "q", "dp", "dq")})


def load_or_compute(path: Path, compute) -> WindowPredictions:
    """The cached predictions at ``path``, or ``compute()`` published there atomically.

    A damaged file (truncated, another format) is recomputed and replaced.
    """
    if path.is_file():
        try:
            return WindowPredictions.load(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            path.unlink(missing_ok=True)
    predictions = compute()
    atomic_write_bytes(path, predictions.to_bytes())
    return predictions
