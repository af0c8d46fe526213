"""What a tested run folder holds, read back: ``metrics.json``, ``predictions/<split>.csv``, and TUM files.

A run folder (docs/design.md, "Run folders") after ``vipr test``:

* ``metrics.json``: the medians, the ``method`` (the report's column: ``posenet``, ``apr``,
  ``apr_lstm``, ``vipr``, ``e2e``, ``rpr``, ``fusion_ekf``, …), the ``split`` and the ``dataset``
  (root, format, scenes) the run was tested on;
* ``predictions/<split>.csv``: ``sequence,frame`` and the pose of every frame
  (``x,y,z,qw,qx,qy,qz``) or, for the RPR, of every pair frame → frame+1 (``dx,dy,dz,dqw,dqx,dqy,dqz``).

This module is the one reader of those files (the report and the EKF baseline use it) and the
one writer of TUM trajectories (``timestamp x y z qx qy qz qw``: TUM's quaternion order,
converted here at the border).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import torch

from vipr.core.errors import ConfigError, DataError

ABSOLUTE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
RELATIVE_COLUMNS = ("dx", "dy", "dz", "dqw", "dqx", "dqy", "dqz")
# sequence → frame → the row's values (float64)
Predictions = dict[str, dict[int, torch.Tensor]]


@dataclass
class MethodRun:
    """One tested run: its method, folder, metrics and per-frame predictions."""

    method: str
    folder: Path
    metrics: dict
    predictions: Predictions = field(default_factory=dict)

    @property
    def relative(self) -> bool:
        return self.method == "rpr"


def read_predictions(path: str | Path, columns: tuple[str, ...]) -> Predictions:
    """A predictions CSV with exactly ``sequence, frame, *columns``; errors name the file and line."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file; run `vipr test` for that stage first")
    rows: Predictions = {}
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        expected = ["sequence", "frame", *columns]
        if reader.fieldnames != expected:
            raise DataError(f"{path}: columns {reader.fieldnames}, expected {','.join(expected)}")
        for line, row in enumerate(reader, 2):
            try:
                values = torch.tensor([float(row[key]) for key in columns], dtype=torch.float64)
                frame = int(row["frame"])
            except (TypeError, ValueError):
                raise DataError(f"{path}:{line}: not a number in {row}") from None
            if not bool(torch.isfinite(values).all()):
                raise DataError(f"{path}:{line}: non-finite value in {row}")
            rows.setdefault(row["sequence"], {})[frame] = values
    if not rows:
        raise DataError(f"{path}: no rows")
    return rows


def read_metrics(folder: Path) -> dict:
    path = folder / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ConfigError(f"{path}: not readable JSON ({error})") from None
    if not metrics.get("method"):
        raise ConfigError(f"{path}: no 'method' key (not written by vipr test)")
    return metrics


def find_runs(folders: list[str | Path]) -> list[MethodRun]:
    """The tested runs in ``folders`` (a folder without metrics.json stands for its sub-folders)."""
    runs = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            raise ConfigError(f"run folder {folder}: no such folder")
        candidates = [folder] if (folder / "metrics.json").is_file() else sorted(
            path.parent for path in folder.glob("*/metrics.json"))
        if not candidates:
            raise ConfigError(f"run folder {folder}: no metrics.json in it or its sub-folders; run `vipr test` first")
        for candidate in candidates:
            metrics = read_metrics(candidate)
            path = candidate / "predictions" / f"{metrics.get('split', 'test')}.csv"
            columns = RELATIVE_COLUMNS if metrics["method"] == "rpr" else ABSOLUTE_COLUMNS
            predictions = read_predictions(path, columns) if path.is_file() else {}
            runs.append(MethodRun(metrics["method"], candidate, metrics, predictions))
    return runs


def tested_dataset(runs: list[MethodRun]) -> dict:
    """The dataset (``root``, ``format``, ``scenes``) the runs were tested on, from their metrics."""
    for run in runs:
        dataset = run.metrics.get("dataset")
        if isinstance(dataset, dict) and dataset.get("root"):
            return dataset
    raise ConfigError("no dataset: none of the runs' metrics.json names the dataset it was tested on; "
                      "give --dataset.root ROOT (and --dataset.format)")


def tum_text(timestamps, positions, quaternions, header: str | None = None) -> str:
    """TUM trajectory text ``timestamp x y z qx qy qz qw`` from positions ``(N, 3)`` and (w, x, y, z) quaternions."""
    lines = [f"# {header}"] if header else []
    for time, p, q in zip(torch.as_tensor(timestamps).tolist(), torch.as_tensor(positions).tolist(),
                          torch.as_tensor(quaternions).tolist()):
        w, x, y, z = q
        lines.append(f"{time:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {x:.7f} {y:.7f} {z:.7f} {w:.7f}")
    return "\n".join(lines) + "\n"


def ground_truth(root: str | Path, format: str, scenes: list[str] | None) -> dict:
    """sequence → (positions (N, 3), quaternions (N, 4), timestamps (N,)) of the test split."""
    return {name: values[:3] for name, values in ground_truth_streams(root, format, scenes).items()}


def ground_truth_streams(root: str | Path, format: str, scenes: list[str] | None) -> dict:
    """sequence → (positions, quaternions, timestamps, camera name, frame rate in Hz or None, run name or
    None) of the test split; the run is the recording a camera's sequence belongs to, where the
    dataset says (the synthetic ``sequences.json``: industry1 has one test run per challenge)."""
    from vipr.data.readers import read_sequences

    truth = {}
    for sequence in read_sequences(Path(root), format, "test", scenes):
        timestamps = (sequence.timestamps if sequence.timestamps is not None
                      else torch.arange(len(sequence), dtype=torch.float64))
        truth[sequence.name] = (sequence.positions, sequence.quaternions, timestamps, sequence.camera,
                                frame_rate(sequence), sequence.metadata.get("run"))
    return truth


def frame_rate(sequence) -> float | None:
    """A stream's frames per second: as its dataset states it (the synthetic ``sequences.json``), else
    from its timestamps' median spacing, else None."""
    stated = sequence.metadata.get("frame_rate_hz")
    if stated:
        return float(stated)
    if sequence.timestamps is not None and len(sequence.timestamps) > 1:
        spacing = float(torch.diff(sequence.timestamps.double()).median())
        return 1.0 / spacing if spacing > 0 else None
    return None
