"""The paper's Table 1 from the test outputs of stage runs: report.json, report.md, plots, TUM files.

Inputs are run folders as ``vipr test`` leaves them (DESIGN.md §5): ``metrics.json`` (with a
``method`` key: ``posenet``, ``apr``, ``apr_lstm``, ``vipr``, ``e2e``, ``rpr``, …) and
``predictions/test.csv``. A folder without ``metrics.json`` (a pipeline's run folder) stands
for the stage folders inside it. Ground truth comes from the dataset, read with the data
section of a run's ``config.yaml`` unless ``--data`` is given.

Outputs (in ``--out``):

* ``report.json``: ``{"dataset", "methods": {method: {"overall": {...}, "sequences": {...}}},
  "improvement_percent"}`` with the median position (m) and orientation (deg) errors;
  ``improvement_percent`` = (APR-only − ViPR) / APR-only of the overall median position error.
* ``report.md``: the table, one row per test sequence and one overall.
* ``trajectories.png`` (the paper's Fig. 4: ground truth, APR and ViPR from above),
  ``rpr_displacements.png`` (Fig. 5: the RPR's displacements per axis against the truth),
  ``error_cdf.png`` (position error CDFs of every method).
* ``trajectories/<sequence>_<method>.tum`` and ``<sequence>_gt.tum`` (``timestamp x y z qx qy qz qw``,
  the timestamp being the frame index in seconds unless the dataset has timestamps), for evo_ape/evo_rpe.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import torch

from vipr.core.errors import ConfigError
from vipr.core.geometry import orientation_error_deg, position_error, relative_pose
from vipr.core.files import atomic_write_json, atomic_write_text

# Table 1's columns, in order; other methods follow them.
TABLE_METHODS = ("posenet", "apr", "apr_lstm", "vipr")
METHOD_TITLES = {
    "posenet": "PoseNet", "apr": "APR-only", "apr_lstm": "APR+LSTM", "vipr": "ViPR",
    "vipr_no_remedy": "ViPR (no remedy)", "e2e": "ViPR E2E", "fusion_ekf": "EKF fusion",
    "fusion_ekf_causal": "EKF (causal)", "fusion_ekf_rts": "EKF + RTS smoother",
}
ABSOLUTE = "absolute"


@dataclass
class MethodRun:
    """One tested run: its method, folder, metrics and per-frame predictions."""

    method: str
    folder: Path
    metrics: dict
    # sequence → frame → prediction row (x, y, z, qw, qx, qy, qz, or dx … dqz for the RPR)
    predictions: dict[str, dict[int, list[float]]] = field(default_factory=dict)


def read_predictions(path: Path) -> dict[str, dict[int, list[float]]]:
    rows: dict[str, dict[int, list[float]]] = {}
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            values = [float(value) for key, value in row.items() if key not in ("sequence", "frame")]
            rows.setdefault(row["sequence"], {})[int(row["frame"])] = values
    return rows


def find_runs(folders: list[str | Path]) -> list[MethodRun]:
    """The tested runs in ``folders`` (a folder without metrics.json: its sub-folders)."""
    runs = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            raise ConfigError(f"run folder {folder}: no such folder")
        candidates = [folder] if (folder / "metrics.json").is_file() else sorted(
            path.parent for path in folder.glob("*/metrics.json"))
        if not candidates:
            raise ConfigError(f"run folder {folder}: no metrics.json in it or its sub-folders; run `vipr test` first")
        for candidate in candidates:
            try:
                metrics = json.loads((candidate / "metrics.json").read_text())
            except (OSError, json.JSONDecodeError) as error:
                raise ConfigError(f"{candidate / 'metrics.json'}: not readable JSON ({error})") from None
            method = metrics.get("method")
            if not method:
                raise ConfigError(f"{candidate / 'metrics.json'}: no 'method' key (not written by vipr test)")
            split = metrics.get("split", "test")
            predictions_path = candidate / "predictions" / f"{split}.csv"
            predictions = read_predictions(predictions_path) if predictions_path.is_file() else {}
            runs.append(MethodRun(method, candidate, metrics, predictions))
    return runs


def dataset_of(runs: list[MethodRun], root: str | None, format: str | None) -> tuple[Path, str, list[str] | None]:
    """The dataset (root, format, scenes) of the runs: given, or from a run's config.yaml."""
    if root is not None:
        return Path(root), format or "7scenes", None
    for run in runs:
        config_path = run.folder / "config.yaml"
        if config_path.is_file():
            from omegaconf import OmegaConf

            data = OmegaConf.to_container(OmegaConf.load(config_path)).get("data", {})
            arguments = data.get("init_args", data)
            if arguments.get("root"):
                return Path(arguments["root"]), arguments.get("format", "7scenes"), arguments.get("scenes")
    raise ConfigError("no dataset root: none of the runs has a config.yaml with data.root; pass --data ROOT")


def ground_truth(root: Path, format: str, scenes: list[str] | None) -> dict:
    """sequence → (positions (N, 3), quaternions (N, 4), timestamps (N,)) of the test split."""
    from vipr.data.readers import read_sequences

    truth = {}
    for sequence in read_sequences(root, format, "test", scenes):
        timestamps = (sequence.timestamps if sequence.timestamps is not None
                      else torch.arange(len(sequence), dtype=torch.float64))
        truth[sequence.name] = (sequence.positions, sequence.quaternions, timestamps)
    return truth


def summarise(run: MethodRun) -> dict:
    """``{"overall": {...}, "sequences": {...}}`` with the median errors of an absolute-pose run."""
    keep = ("position_median_m", "orientation_median_deg", "frames")
    overall = {key: run.metrics[key] for key in keep if key in run.metrics}
    sequences = {name: {key: values[key] for key in keep if key in values}
                 for name, values in run.metrics.get("sequences", {}).items()}
    return {"overall": overall, "sequences": sequences}


def improvement(methods: dict) -> float | None:
    """(APR-only − ViPR) / APR-only of the overall median position error, in % (paper Table 1)."""
    if "apr" not in methods or "vipr" not in methods:
        return None
    apr = methods["apr"]["overall"]["position_median_m"]
    vipr = methods["vipr"]["overall"]["position_median_m"]
    return 100.0 * (apr - vipr) / apr if apr > 0 else None


def ordered(methods: dict) -> list[str]:
    return [m for m in TABLE_METHODS if m in methods] + sorted(m for m in methods if m not in TABLE_METHODS)


def markdown(report: dict) -> str:
    """Table 1's shape: one row per sequence and one overall, median position / orientation error."""
    methods = report["methods"]
    names = ordered(methods)
    header = ["sequence", *(METHOD_TITLES.get(name, name) for name in names)]
    has_improvement = "apr" in methods and "vipr" in methods
    if has_improvement:
        header.append("improvement")
    lines = [f"# {report['dataset']}: median position (m) / orientation (°) error on the test split", "",
             "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    sequences = sorted({name for method in methods.values() for name in method["sequences"]})

    def cell(values: dict | None) -> str:
        if not values or "position_median_m" not in values:
            return "–"
        return f"{values['position_median_m']:.2f} / {values['orientation_median_deg']:.1f}"

    def row(label: str, pick) -> str:
        cells = [label, *(cell(pick(methods[name])) for name in names)]
        if has_improvement:
            apr, vipr = pick(methods["apr"]), pick(methods["vipr"])
            value = (100.0 * (apr["position_median_m"] - vipr["position_median_m"]) / apr["position_median_m"]
                     if apr and vipr and apr.get("position_median_m") else None)
            cells.append("–" if value is None else f"{value:+.1f} %")
        return "| " + " | ".join(cells) + " |"

    for sequence in sequences:
        lines.append(row(sequence, lambda method, s=sequence: method["sequences"].get(s)))
    lines.append(row("**overall**", lambda method: method["overall"]))
    if report.get("relative"):
        lines += ["", "RPR (relative poses of consecutive frames, median over pairs):", ""]
        for method, values in report["relative"].items():
            axes = values.get("displacement_axis_median_m", {})
            axis_text = ", ".join(f"{axis} {100 * value:.1f} cm" for axis, value in axes.items())
            lines.append(f"- {method}: displacement {100 * values['displacement_median_m']:.1f} cm ({axis_text}), "
                         f"rotation {values['rotation_median_deg']:.2f}°; true median displacement "
                         f"{100 * values.get('displacement_true_median_m', float('nan')):.1f} cm")
    if report.get("notes"):
        lines += ["", *report["notes"]]
    return "\n".join(lines) + "\n"


def tum_lines(timestamps: torch.Tensor, positions, quaternions) -> str:
    """TUM trajectory text: ``timestamp x y z qx qy qz qw`` (x, y, z, w at the border, DESIGN.md §2)."""
    lines = []
    for time, p, q in zip(timestamps.tolist(), positions, quaternions):
        w, x, y, z = q
        lines.append(f"{time:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {x:.6f} {y:.6f} {z:.6f} {w:.6f}")
    return "\n".join(lines) + "\n"


def file_stem(sequence: str) -> str:
    return sequence.replace("/", "_")


def export_tum(runs: list[MethodRun], truth: dict, folder: Path) -> list[Path]:
    """``<sequence>_<method>.tum`` for every absolute-pose run, and ``<sequence>_gt.tum`` over the same frames."""
    written = []
    frames_of: dict[str, set[int]] = {}
    for run in runs:
        if run.method == "rpr":
            continue
        for sequence, rows in run.predictions.items():
            if sequence not in truth:
                continue
            frames = sorted(rows)
            frames_of.setdefault(sequence, set()).update(frames)
            timestamps = truth[sequence][2][frames]
            path = folder / f"{file_stem(sequence)}_{run.method}.tum"
            atomic_write_text(path, tum_lines(timestamps, [rows[f][:3] for f in frames], [rows[f][3:7] for f in frames]))
            written.append(path)
    for sequence, frames in frames_of.items():
        positions, quaternions, timestamps = truth[sequence]
        index = sorted(frames)
        path = folder / f"{file_stem(sequence)}_gt.tum"
        atomic_write_text(path, tum_lines(timestamps[index], positions[index].tolist(), quaternions[index].tolist()))
        written.append(path)
    return written


def _save(figure, path: Path) -> None:
    import io

    from vipr.core.files import atomic_write_bytes

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def plot(runs: list[MethodRun], truth: dict, folder: Path) -> list[Path]:
    """trajectories.png (Fig. 4), rpr_displacements.png (Fig. 5), error_cdf.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    absolute = {run.method: run for run in runs if run.method != "rpr" and run.predictions}
    sequences = sorted({name for run in absolute.values() for name in run.predictions if name in truth})
    if sequences:
        figure, axes = plt.subplots(1, len(sequences), figsize=(5.5 * len(sequences), 4.5), squeeze=False)
        for axis, sequence in zip(axes[0], sequences):
            positions = truth[sequence][0]
            axis.plot(positions[:, 0], positions[:, 1], "k-", linewidth=2, label="ground truth")
            for method, style in (("apr", "C0."), ("vipr", "C3-"), ("e2e", "C2--")):
                if method in absolute and sequence in absolute[method].predictions:
                    rows = absolute[method].predictions[sequence]
                    frames = sorted(rows)
                    axis.plot([rows[f][0] for f in frames], [rows[f][1] for f in frames], style, markersize=3,
                              linewidth=1, label=METHOD_TITLES.get(method, method))
            axis.set_title(sequence)
            axis.set_xlabel("x (m)")
            axis.set_ylabel("y (m)")
            axis.set_aspect("equal", adjustable="datalim")
            axis.legend(fontsize=8)
        _save(figure, folder / "trajectories.png")
        plt.close(figure)
        written.append(folder / "trajectories.png")

        figure, axis = plt.subplots(figsize=(6, 4.5))
        for method, run in absolute.items():
            errors = []
            for sequence, rows in run.predictions.items():
                if sequence in truth:
                    frames = sorted(rows)
                    predicted = torch.tensor([rows[f][:3] for f in frames], dtype=torch.float64)
                    errors.append(position_error(predicted, truth[sequence][0][frames]))
            if errors:
                values = torch.sort(torch.cat(errors)).values
                axis.plot(values, torch.linspace(0, 1, len(values)), label=METHOD_TITLES.get(method, method))
        axis.set_xlabel("position error (m)")
        axis.set_ylabel("fraction of frames")
        axis.grid(True, alpha=0.3)
        axis.legend()
        _save(figure, folder / "error_cdf.png")
        plt.close(figure)
        written.append(folder / "error_cdf.png")

    relative = [run for run in runs if run.method == "rpr" and run.predictions]
    if relative:
        run = relative[0]
        sequence = sorted(name for name in run.predictions if name in truth)[:1]
        if sequence:
            name = sequence[0]
            rows = run.predictions[name]
            frames = [f for f in sorted(rows) if f + 1 < len(truth[name][0])]
            positions, quaternions, _ = truth[name]
            index = torch.tensor(frames)
            true_dp, _ = relative_pose(positions[index], quaternions[index], positions[index + 1], quaternions[index + 1])
            figure, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
            for i, (axis, label) in enumerate(zip(axes, "xyz")):
                axis.plot(frames, 100 * true_dp[:, i], "k-", linewidth=1.5, label="ground truth")
                axis.plot(frames, [100 * rows[f][i] for f in frames], "C1-", linewidth=1, label="RPR")
                axis.set_ylabel(f"Δ{label} (cm)")
            axes[0].set_title(f"{name}: relative displacement per frame (camera axes)")
            axes[0].legend(fontsize=8)
            axes[-1].set_xlabel("frame")
            _save(figure, folder / "rpr_displacements.png")
            plt.close(figure)
            written.append(folder / "rpr_displacements.png")
    return written


def build_report(folders: list[str | Path], out: str | Path, *, data: str | None = None, format: str | None = None,
                 dataset: str | None = None, notes: list[str] | None = None) -> dict:
    """Collect the runs in ``folders`` and write report.json, report.md, the plots and TUM files into ``out``."""
    runs = find_runs(folders)
    out = Path(out)
    methods, relative = {}, {}
    for run in runs:
        if run.method == "rpr":
            relative[run.method] = {key: value for key, value in run.metrics.items() if key != "sequences"}
            continue
        if run.method in methods:
            raise ConfigError(f"two runs of method {run.method!r}: {methods[run.method]['folder']} and {run.folder}")
        methods[run.method] = {**summarise(run), "folder": str(run.folder)}
    root, data_format, scenes = dataset_of(runs, data, format)
    report = {"dataset": dataset or root.name, "methods": methods, "improvement_percent": improvement(methods)}
    if relative:
        report["relative"] = relative
    if notes:
        report["notes"] = notes
    truth = ground_truth(root, data_format, scenes) if root.is_dir() else {}
    report["files"] = [str(path.relative_to(out)) for path in
                       plot(runs, truth, out) + export_tum(runs, truth, out / "trajectories")] if truth else []
    atomic_write_json(out / "report.json", report)
    atomic_write_text(out / "report.md", markdown(report))
    return report


def command(args: list[str]) -> None:
    """``vipr report RUN_DIR… [--out DIR] [--data ROOT --format FORMAT]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="vipr report",
                                     description="Rebuild the paper's Table 1 from the test outputs of runs.")
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR",
                        help="stage run folders (metrics.json from `vipr test`) or folders holding them")
    parser.add_argument("--out", help="where report.json, report.md, plots and trajectories/ go (default: the first RUN_DIR)")
    parser.add_argument("--data", help="dataset root for the ground truth (default: from a run's config.yaml)")
    parser.add_argument("--format", choices=["7scenes", "cambridge", "csv"], help="dataset format with --data")
    options = parser.parse_args(args)
    out = Path(options.out or options.runs[0])
    result = build_report(options.runs, out, data=options.data, format=options.format)
    print(markdown(result), end="")
    print(f"written: {out / 'report.json'}, {out / 'report.md'}, {len(result['files'])} plots and trajectory files")
