"""Collecting per-frame predictions, summarising them and writing the stage artifacts.

Each evaluated frame is identified by (sequence, frame index). The artifacts follow
docs/design.md §5: ``predictions/<split>.csv`` with ``sequence,frame,x,y,z,qw,qx,qy,qz`` and
``metrics.json`` with ``position_median_m``, ``orientation_median_deg`` and ``sequences``.
"""

from __future__ import annotations

import io
import csv
from pathlib import Path

import torch

from vipr.core.files import atomic_write_json, atomic_write_text
from vipr.core.geometry import median_summary, orientation_error_deg, position_error, quaternion_hemisphere, quaternion_normalize

AXES = ("x", "y", "z")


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
        self._gathered = False

    def __len__(self) -> int:
        return len(self.sequences)

    def update(self, sequences: list[str], frames: torch.Tensor, p_hat: torch.Tensor, q_hat: torch.Tensor,
               p: torch.Tensor, q: torch.Tensor) -> None:
        """Add B frames: names ``(B,)``, frame indices ``(B,)``, poses ``(B, 3)`` and ``(B, 4)``."""
        self._gathered = False
        self.sequences.extend(sequences)
        self.frames.append(frames.detach().cpu().long())
        q_unit = quaternion_hemisphere(quaternion_normalize(q_hat.detach().double()))
        self.predicted.append(torch.cat([p_hat.detach().double(), q_unit], -1).cpu())
        self.truth.append(torch.cat([p.detach().double(), q.detach().double()], -1).cpu())

    def gather(self) -> None:
        """Under DDP, collect every rank's frames on every rank (a collective: all ranks call it).

        Each rank evaluates a share of the frames, and medians do not average across ranks, so
        the summary needs all of them. DistributedSampler pads the shares to equal length by
        repeating frames; those repeats are dropped, so every (sequence, frame) counts once, as
        in a single process. Does nothing in a single process or once gathered.
        """
        if self._gathered or not torch.distributed.is_available() or not torch.distributed.is_initialized():
            return
        if torch.distributed.get_world_size() == 1:
            return
        local = (self.sequences, torch.cat(self.frames) if self.frames else torch.zeros(0, dtype=torch.long),
                 torch.cat(self.predicted) if self.predicted else torch.zeros(0, 7, dtype=torch.float64),
                 torch.cat(self.truth) if self.truth else torch.zeros(0, 7, dtype=torch.float64))
        shares = [None] * torch.distributed.get_world_size()
        torch.distributed.all_gather_object(shares, local)
        seen, keep = set(), []
        sequences = [name for share in shares for name in share[0]]
        frames = torch.cat([share[1] for share in shares])
        for row, key in enumerate(zip(sequences, frames.tolist())):
            if key not in seen:
                seen.add(key)
                keep.append(row)
        self.sequences = [sequences[row] for row in keep]
        self.frames = [frames[keep]]
        self.predicted = [torch.cat([share[2] for share in shares])[keep]]
        self.truth = [torch.cat([share[3] for share in shares])[keep]]
        self._gathered = True

    @staticmethod
    def is_writer() -> bool:
        """Whether this process writes the artifacts: global rank 0 under DDP, else always."""
        distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
        return not distributed or torch.distributed.get_rank() == 0

    def errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Position errors (m) and orientation errors (deg), ``(N,)`` each."""
        self.gather()
        predicted, truth = torch.cat(self.predicted), torch.cat(self.truth)
        return (position_error(predicted[:, :3], truth[:, :3]),
                orientation_error_deg(predicted[:, 3:], truth[:, 3:]))

    def summary(self) -> dict:
        """The ``metrics.json`` dict (medians overall and per sequence), over all ranks."""
        position, orientation = self.errors()
        return median_summary(position, orientation, self.sequences)

    def predictions_csv(self) -> str:
        """:attr:`columns` rows (``sequence,frame,x,y,z,qw,qx,qy,qz``), sorted by sequence and frame."""
        self.gather()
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
        csv_text = self.predictions_csv()
        if self.is_writer():
            atomic_write_text(run_dir / "predictions" / f"{split}.csv", csv_text)
            atomic_write_json(run_dir / "metrics.json", metrics)
        return metrics


class RelativeEvaluation(PoseEvaluation):
    """Per-pair relative pose errors: per-axis and Euclidean displacement (m), rotation (deg).

    Rows are pairs frame n → n+1: ``update`` takes n as the frame, Δp as the position and Δq as
    the quaternion.
    """

    columns = ("sequence", "frame", "dx", "dy", "dz", "dqw", "dqx", "dqy", "dqz")

    def summary(self) -> dict:
        self.gather()
        predicted, truth = torch.cat(self.predicted), torch.cat(self.truth)
        axis_errors = (predicted[:, :3] - truth[:, :3]).abs()
        displacement = axis_errors.norm(dim=-1)
        rotation = orientation_error_deg(predicted[:, 3:], truth[:, 3:])
        summary = median_summary(displacement, rotation, self.sequences)
        result = {
            # The relative stage's errors are per pair, not per absolute pose: renamed so that
            # nobody reads them as absolute localisation errors.
            "displacement_median_m": summary["position_median_m"],
            "rotation_median_deg": summary["orientation_median_deg"],
            "displacement_axis_median_m": {axis: float(torch.quantile(axis_errors[:, i], 0.5))
                                           for i, axis in enumerate(AXES)},
            "displacement_true_median_m": float(torch.quantile(truth[:, :3].norm(dim=-1), 0.5)),
            "pairs": summary["frames"],
            "sequences": {
                name: {"displacement_median_m": values["position_median_m"],
                       "rotation_median_deg": values["orientation_median_deg"], "pairs": values["frames"]}
                for name, values in summary["sequences"].items()
            },
        }
        return result


class CovarianceEvaluation(PoseEvaluation):
    """A :class:`PoseEvaluation` of a method that also gives each pose a covariance.

    ``update`` takes ``covariance (B, 2, 3, 3)``: the position's (world axes, m²) and the
    rotation's (rotation vector, rad²). ``write`` adds ``predictions/<split>_covariance.csv``
    (``sequence,frame`` and :data:`~vipr.core.consistency.COVARIANCE_COLUMNS`) and, in
    ``metrics.json``, the position ellipsoids' coverage and the mean NEES, overall and per sequence.
    """

    def reset(self) -> None:
        super().reset()
        self.covariances: list[torch.Tensor] = []

    def update(self, sequences, frames, p_hat, q_hat, p, q, covariance: torch.Tensor | None = None) -> None:
        if covariance is None or covariance.shape != (len(sequences), 2, 3, 3):
            raise ValueError(f"covariance must have shape ({len(sequences)}, 2, 3, 3), got "
                             f"{None if covariance is None else tuple(covariance.shape)}")
        super().update(sequences, frames, p_hat, q_hat, p, q)
        self.covariances.append(covariance.detach().double().cpu())

    def gather(self) -> None:
        """:meth:`PoseEvaluation.gather`, with each frame's covariance kept beside its pose."""
        if (self._gathered or not torch.distributed.is_available() or not torch.distributed.is_initialized()
                or torch.distributed.get_world_size() == 1):
            return
        keys = list(zip(self.sequences, torch.cat(self.frames).tolist() if self.frames else []))
        local = torch.cat(self.covariances) if self.covariances else torch.zeros(0, 2, 3, 3, dtype=torch.float64)
        shares = [None] * torch.distributed.get_world_size()
        torch.distributed.all_gather_object(shares, (keys, local))
        super().gather()
        # The first copy of each (sequence, frame), as the poses keep it.
        found: dict = {}
        for share_keys, covariances in shares:
            for key, covariance in zip(share_keys, covariances):
                found.setdefault(key, covariance)
        self.covariances = [torch.stack([found[key] for key in zip(self.sequences, torch.cat(self.frames).tolist())])]

    def consistency(self) -> dict:
        """Coverage and NEES overall and per sequence (``{"overall": {...}, "sequences": {...}}``)."""
        from vipr.core.consistency import position_consistency

        self.gather()
        predicted, truth, covariance = torch.cat(self.predicted), torch.cat(self.truth), torch.cat(self.covariances)
        error = predicted[:, :3] - truth[:, :3]
        names = self.sequences
        per_sequence = {}
        for name in sorted(set(names)):
            rows = torch.tensor([row for row, other in enumerate(names) if other == name])
            per_sequence[name] = position_consistency(error[rows], covariance[rows, 0])
        return {"overall": position_consistency(error, covariance[:, 0]), "sequences": per_sequence}

    def covariance_csv(self) -> str:
        from vipr.core.consistency import COVARIANCE_COLUMNS, upper_triangle

        frames = torch.cat(self.frames).tolist()
        values = upper_triangle(torch.cat(self.covariances)).flatten(1).tolist()
        rows = sorted(zip(self.sequences, frames, values), key=lambda row: (row[0], row[1]))
        lines = [",".join(("sequence", "frame", *COVARIANCE_COLUMNS))]
        lines += [f"{sequence},{frame}," + ",".join(f"{value:.6e}" for value in entries)
                  for sequence, frame, entries in rows]
        return "\n".join(lines) + "\n"

    def write(self, run_dir: str | Path, split: str, extra: dict | None = None) -> dict:
        consistency = self.consistency()
        metrics = {**self.summary(), **consistency["overall"], "split": split, **(extra or {})}
        for name, values in consistency["sequences"].items():
            metrics["sequences"][name].update(values)
        run_dir = Path(run_dir)
        if self.is_writer():
            atomic_write_text(run_dir / "predictions" / f"{split}.csv", self.predictions_csv())
            atomic_write_text(run_dir / "predictions" / f"{split}_covariance.csv", self.covariance_csv())
            atomic_write_json(run_dir / "metrics.json", metrics)
        return metrics
