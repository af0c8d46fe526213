"""Collecting per-frame predictions, summarising them and writing the stage artifacts.

Each evaluated frame is identified by (sequence, frame index). The artifacts follow
DESIGN.md §5: ``predictions/<split>.csv`` with ``sequence,frame,x,y,z,qw,qx,qy,qz`` and
``metrics.json`` with ``position_median_m``, ``orientation_median_deg`` and ``sequences``.
"""

from __future__ import annotations

import io
import csv
from pathlib import Path

import torch

from vipr.geometry import median_summary, orientation_error_deg, position_error, quaternion_hemisphere, quaternion_normalize
from vipr.io import atomic_write_json, atomic_write_text

class PoseEvaluation:
    """Accumulates predicted and true poses of frames, then summarises them as medians."""

    columns = ("sequence", "frame", "x", "y", "z", "qw", "qx", "qy", "qz")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.sequences: list[str] = []
        self.frames: list[torch.Tensor] = []
        self.predicted: list[torch.Tensor] = []
        self.truth: list[torch.Tensor] = []

    def __len__(self) -> int:
        return len(self.sequences)

    def update(self, sequences: list[str], frames: torch.Tensor, p_hat: torch.Tensor, q_hat: torch.Tensor,
               p: torch.Tensor, q: torch.Tensor) -> None:
        """Add B frames: names ``(B,)``, frame indices ``(B,)``, poses ``(B, 3)`` and ``(B, 4)``."""
        self.sequences.extend(sequences)
        self.frames.append(frames.detach().cpu().long())
        q_unit = quaternion_hemisphere(quaternion_normalize(q_hat.detach().double()))
        self.predicted.append(torch.cat([p_hat.detach().double(), q_unit], -1).cpu())
        self.truth.append(torch.cat([p.detach().double(), q.detach().double()], -1).cpu())

    def errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Position errors (m) and orientation errors (deg), ``(N,)`` each."""
        predicted, truth = torch.cat(self.predicted), torch.cat(self.truth)
        return (position_error(predicted[:, :3], truth[:, :3]),
                orientation_error_deg(predicted[:, 3:], truth[:, 3:]))

    def summary(self) -> dict:
        """The ``metrics.json`` dict (medians overall and per sequence)."""
        position, orientation = self.errors()
        return median_summary(position, orientation, self.sequences)

    def predictions_csv(self) -> str:
        """:attr:`columns` rows (``sequence,frame,x,y,z,qw,qx,qy,qz``), sorted by sequence and frame."""
        frames = torch.cat(self.frames).tolist()
        predicted = torch.cat(self.predicted).tolist()
        rows = sorted(zip(self.sequences, frames, predicted), key=lambda row: (row[0], row[1]))
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(self.columns)
        for sequence, frame, pose in rows:
            writer.writerow([sequence, frame, *(f"{value:.6f}" for value in pose)])
        return buffer.getvalue()

    def write(self, run_dir: str | Path, split: str, extra: dict | None = None) -> dict:
        """Write ``predictions/<split>.csv`` and ``metrics.json`` into ``run_dir``; return the metrics."""
        run_dir = Path(run_dir)
        metrics = {**self.summary(), "split": split, **(extra or {})}
        atomic_write_text(run_dir / "predictions" / f"{split}.csv", self.predictions_csv())
        atomic_write_json(run_dir / "metrics.json", metrics)
        return metrics
