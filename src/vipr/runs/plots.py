"""The report's figures: trajectories (the paper's Fig. 4), RPR displacements (Fig. 5), error CDFs
and the position error over time (where the temporal benefit of ViPR and the EKF shows).

Plots are written atomically as PNG (matplotlib's Agg backend, no display needed).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import torch

from vipr.core.errors import ConfigError
from vipr.core.files import atomic_write_bytes
from vipr.core.geometry import orientation_error_deg, position_error, relative_pose
from vipr.runs.artifacts import MethodRun
from vipr.methods import label

# The most test sequences one figure draws, four to a row: a multi-camera rig's report has dozens
# (industry1: 8 runs × 8 cameras), and a figure of 64 panels is neither readable nor quick to
# write. report.md and report.json keep every sequence's numbers.
MOST_PANELS = 8
COLUMNS = 4


def drawn(sequences: list[str]) -> tuple[list[str], str]:
    """The sequences a figure draws (the first MOST_PANELS, in order) and a caption saying how many
    of how many, empty when it draws them all."""
    shown = sequences[:MOST_PANELS]
    more = len(sequences) - len(shown)
    return shown, (f"{len(shown)} of {len(sequences)} test sequences (report.md: every one)" if more else "")


def _save(figure, path: Path) -> None:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def stacked(rows: dict[int, torch.Tensor], frames: list[int]) -> torch.Tensor:
    """The rows of ``frames`` as one ``(N, D)`` tensor."""
    return torch.stack([rows[frame] for frame in frames])


PLANES = ("auto", "xy", "xz", "yz")


def trajectory_plane(positions: torch.Tensor, plane: str = "auto") -> tuple[int, int]:
    """The two world axes a trajectory is drawn in: ``plane`` (``xy``, ``xz``, ``yz``) or, for
    ``auto``, the two along which it spreads most, in axis order (x–y for a floor-aligned
    warehouse; 7-Scenes' world frame is not floor-aligned)."""
    if plane not in PLANES:
        raise ConfigError(f"plot plane {plane!r}: expected one of {', '.join(PLANES)}")
    if plane != "auto":
        return "xyz".index(plane[0]), "xyz".index(plane[1])
    spread = positions.double().std(dim=0)
    first, second = sorted(torch.topk(spread, 2).indices.tolist())
    return first, second


def plot_trajectories(absolute: dict[str, MethodRun], truth: dict, sequences: list[str], path: Path,
                      plane: str = "auto") -> Path:
    """Ground truth, APR-only, the online PE and ViPR (paper) in the plane of the trajectory (the paper's Fig. 4),
    or in ``plane`` (:func:`trajectory_plane`); at most MOST_PANELS sequences, COLUMNS to a row."""
    plt = _pyplot()
    sequences, caption = drawn(sequences)
    rows, columns = math.ceil(len(sequences) / COLUMNS), min(len(sequences), COLUMNS)
    figure, axes = plt.subplots(rows, columns, figsize=(5.5 * columns, 4.5 * rows), squeeze=False)
    for axis in axes.flat[len(sequences):]:
        axis.set_visible(False)
    for axis, sequence in zip(axes.flat, sequences):
        positions = truth[sequence][0]
        a, b = trajectory_plane(positions, plane)
        axis.plot(positions[:, a], positions[:, b], "k-", linewidth=2, label="ground truth")
        for method, style in (("apr", "C0."), ("pe_online", "C3-"), ("vipr_paper", "C1--")):
            if method in absolute and sequence in absolute[method].predictions:
                rows = absolute[method].predictions[sequence]
                predicted = stacked(rows, sorted(rows))
                axis.plot(predicted[:, a], predicted[:, b], style, markersize=3, linewidth=1,
                          label=label(method))
        axis.set_title(sequence)
        axis.set_xlabel(f"{'xyz'[a]} (m)")
        axis.set_ylabel(f"{'xyz'[b]} (m)")
        axis.set_aspect("equal", adjustable="datalim")
        axis.legend(fontsize=8)
    if caption:
        figure.suptitle(caption, fontsize=9)
    _save(figure, path)
    plt.close(figure)
    return path


def frame_errors(rows: dict[int, torch.Tensor], truth: tuple) -> tuple[list[int], torch.Tensor, torch.Tensor]:
    """Frames, position errors (m) and orientation errors (°) of one method on one sequence."""
    frames = sorted(rows)
    predicted = stacked(rows, frames)
    positions, quaternions = truth[0][frames].double(), truth[1][frames].double()
    return frames, position_error(predicted[:, :3], positions), orientation_error_deg(predicted[:, 3:7], quaternions)


def plot_error_cdf(absolute: dict[str, MethodRun], truth: dict, path: Path) -> Path:
    """The position and orientation error CDFs of every absolute-pose method, side by side."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for method, run in absolute.items():
        errors = [frame_errors(rows, truth[sequence]) for sequence, rows in run.predictions.items() if sequence in truth]
        if not errors:
            continue
        for axis, values in zip(axes, (torch.cat([e[1] for e in errors]), torch.cat([e[2] for e in errors]))):
            values = torch.sort(values).values
            axis.plot(values, torch.linspace(0, 1, len(values)), label=label(method))
    for axis, text in zip(axes, ("position error (m)", "orientation error (°)")):
        axis.set_xlabel(text)
        axis.set_ylabel("fraction of frames")
        axis.grid(True, alpha=0.3)
    axes[0].legend()
    _save(figure, path)
    plt.close(figure)
    return path


def plot_error_over_time(absolute: dict[str, MethodRun], truth: dict, sequences: list[str], path: Path) -> Path:
    """Position error per frame of APR-only, the online PE and the EKF (lag 1) along each test sequence
    (at most MOST_PANELS of them)."""
    plt = _pyplot()
    sequences, caption = drawn(sequences)
    figure, axes = plt.subplots(len(sequences), 1, figsize=(9, 2.8 * len(sequences)), squeeze=False)
    for axis, sequence in zip(axes[:, 0], sequences):
        for method, style in (("apr", "C0-"), ("pe_online", "C3-"), ("fusion_ekf", "C2-")):
            if method in absolute and sequence in absolute[method].predictions:
                frames, errors, _ = frame_errors(absolute[method].predictions[sequence], truth[sequence])
                axis.plot(frames, errors, style, linewidth=1, label=label(method))
        axis.set_title(sequence, fontsize=9)
        axis.set_ylabel("position error (m)")
        axis.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("frame")
    if caption:
        figure.suptitle(caption, fontsize=9)
    _save(figure, path)
    plt.close(figure)
    return path


def plot_rpr_displacements(run: MethodRun, truth: dict, name: str, path: Path) -> Path:
    """The RPR's displacements per camera axis against the truth over one sequence (the paper's Fig. 5)."""
    plt = _pyplot()
    rows = run.predictions[name]
    positions, quaternions, _ = truth[name]
    frames = [frame for frame in sorted(rows) if frame + 1 < len(positions)]
    index = torch.tensor(frames)
    true_dp, _ = relative_pose(positions[index], quaternions[index], positions[index + 1], quaternions[index + 1])
    predicted = stacked(rows, frames)
    figure, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for i, (axis, label) in enumerate(zip(axes, "xyz")):
        axis.plot(frames, 100 * true_dp[:, i], "k-", linewidth=1.5, label="ground truth")
        axis.plot(frames, 100 * predicted[:, i], "C1-", linewidth=1, label="RPR")
        axis.set_ylabel(f"Δ{label} (cm)")
    axes[0].set_title(f"{name}: relative displacement per frame (camera axes)")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("frame")
    _save(figure, path)
    plt.close(figure)
    return path


def plot(runs: list[MethodRun], truth: dict, folder: Path, plane: str = "auto") -> list[Path]:
    """trajectories.png (Fig. 4, drawn in ``plane``), error_cdf.png, error_over_time.png and
    rpr_displacements.png (Fig. 5) in ``folder``."""
    written = []
    absolute = {run.method: run for run in runs if not run.relative and run.predictions}
    sequences = sorted({name for run in absolute.values() for name in run.predictions if name in truth})
    if sequences:
        written.append(plot_trajectories(absolute, truth, sequences, folder / "trajectories.png", plane))
        written.append(plot_error_cdf(absolute, truth, folder / "error_cdf.png"))
        written.append(plot_error_over_time(absolute, truth, sequences, folder / "error_over_time.png"))
    relative = [run for run in runs if run.relative and run.predictions]
    if relative:
        names = sorted(name for name in relative[0].predictions if name in truth)
        if names:
            written.append(plot_rpr_displacements(relative[0], truth, names[0], folder / "rpr_displacements.png"))
    return written
