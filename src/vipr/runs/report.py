"""The paper's Table 1 from the test outputs of stage runs: report.json, report.md, plots, TUM files.

Inputs are run folders as ``vipr test`` leaves them (:mod:`vipr.runs.artifacts`): ``metrics.json``
(with a ``method`` key: ``posenet``, ``apr``, ``apr_lstm``, ``vipr``, ``e2e``, ``rpr``, …) and
``predictions/test.csv``. A folder without ``metrics.json`` (a pipeline's run folder) stands
for the stage folders inside it. Ground truth comes from the dataset the runs were tested on
(their ``metrics.json``) unless another is given.

Outputs (in ``--out``):

* ``report.json``: ``{"dataset", "methods": {method: {"overall": {...}, "sequences": {...},
  "mean_of_rows": {...}}}, "improvement_percent", "improvement_pooled_percent"}`` with the median
  position (m) and orientation (deg) errors and the recall at (metres, degrees) thresholds. As the
  paper computes Table 1: a row per test sequence, the "∅ total" row the mean of the rows' medians
  (``mean_of_rows``), and ``improvement_percent`` the mean over rows of (APR-only − ViPR) / APR-only
  of the median position error; ``improvement_pooled_percent`` the same of the median over all
  test frames pooled (``overall``).
* ``report.md``: the table, one row per test sequence, the ∅ total row and the pooled row, and
  the recall of every method. A dataset with several test runs of a multi-camera rig (industry1:
  one run per challenge) has a row per run and a row per camera instead (``runs`` and
  ``camera_rows`` of each method in report.json: the mean of the sequences' medians).
* ``trajectories.png`` (the paper's Fig. 4: ground truth, APR and ViPR from above),
  ``rpr_displacements.png`` (Fig. 5: the RPR's displacements per axis against the truth),
  ``error_cdf.png`` (position error CDFs of every method), ``error_over_time.png``; the
  per-sequence figures draw at most :data:`vipr.runs.plots.MOST_PANELS` sequences.
* with several training seeds (``vipr pipeline --seeds``, :func:`seed_report`): one report per
  seed in ``seed-<n>/`` and, in ``--out``, per method the mean and standard deviation over seeds
  of the median errors, ViPR's improvement over APR-only per seed and how many seeds improved.
* ``trajectories/<sequence>_<method>.tum`` and ``<sequence>_gt.tum`` (``timestamp x y z qx qy qz qw``,
  the timestamp being the frame index in seconds unless the dataset has timestamps), for evo_ape/evo_rpe.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import torch

from vipr.core.errors import ConfigError
from vipr.core.files import atomic_write_json, atomic_write_text
from vipr.core.geometry import RECALL_THRESHOLDS, median_summary, recall_key
from vipr.runs.artifacts import (
    MethodRun,
    find_runs,
    ground_truth,
    ground_truth_streams,
    tested_dataset,
    tum_text,
)
from vipr.methods import comparisons as registered_comparisons
from vipr.methods import label, lookahead, lookahead_text, ordered
from vipr.methods import row as describe
from vipr.runs.plots import frame_errors, plot

# The paper's method, whose gain over APR-only is Table 1's improvement column.
PAPER = "vipr_paper"
CONSISTENCY = ("position_coverage_68", "position_coverage_95", "nees_mean")


def summarise(run: MethodRun) -> dict:
    """``{"overall": {...}, "sequences": {...}, "mean_of_rows", "lookahead_frames", "learned"}`` of
    an absolute-pose run: its median errors (and its covariances' coverage where it gives them)."""
    keep = ("position_median_m", "orientation_median_deg", "frames", "recall", *CONSISTENCY)
    overall = {key: run.metrics[key] for key in keep if key in run.metrics}
    sequences = {name: {key: values[key] for key in keep if key in values}
                 for name, values in run.metrics.get("sequences", {}).items()}
    rows = list(sequences.values())
    mean_of_rows = {key: statistics.fmean(row[key] for row in rows)
                    for key in ("position_median_m", "orientation_median_deg")} if rows else {}
    return {"overall": overall, "sequences": sequences, "mean_of_rows": mean_of_rows,
            "lookahead_frames": lookahead(run.method, run.metrics), "learned": describe(run.method).learned}


def grouped_rows(sequences: dict, group_of: dict) -> dict:
    """``{group: {position_median_m, orientation_median_deg}}``: the mean of the medians of the
    sequences in each group (a test run's cameras, or a camera's runs)."""
    groups: dict[str, list[dict]] = {}
    for name, row in sequences.items():
        if name in group_of and "position_median_m" in row:
            groups.setdefault(group_of[name], []).append(row)
    return {group: {key: statistics.fmean(row[key] for row in rows) for key in ("position_median_m",
                                                                              "orientation_median_deg")}
            for group, rows in sorted(groups.items())}


def gain(apr: dict | None, vipr: dict | None) -> float | None:
    """(APR-only − ViPR) / APR-only of the median position error of one row, in %."""
    if not apr or not vipr or not apr.get("position_median_m"):
        return None
    return 100.0 * (apr["position_median_m"] - vipr["position_median_m"]) / apr["position_median_m"]


def table_rows(method: dict) -> dict:
    """The rows of Table 1 a method's entry has: its test runs' (where the dataset has several, as
    industry1), else its test sequences'."""
    return method["runs"] if method.get("runs") else method["sequences"]


def improvement(methods: dict, name: str = PAPER) -> float | None:
    """The paper's total improvement (Table 1): the mean over the table's rows (test sequences, or
    test runs) of each row's improvement of ``name`` (the paper's PE) over APR-only, in %
    (7-Scenes: 22.29 % / 7 rows = 3.18 %)."""
    if "apr" not in methods or name not in methods:
        return None
    reference = table_rows(methods["apr"])
    gains = [gain(reference.get(row_name), row) for row_name, row in table_rows(methods[name]).items()]
    gains = [value for value in gains if value is not None]
    return statistics.fmean(gains) if gains else pooled_improvement(methods, name)


def pooled_improvement(methods: dict, name: str = PAPER) -> float | None:
    """The improvement of the median over all test frames pooled, in %."""
    if "apr" not in methods or name not in methods:
        return None
    return gain(methods["apr"]["overall"], methods[name]["overall"])


def add_improvements(methods: dict) -> None:
    """Every method's total improvement over APR-only (``improvement_percent`` in its entry)."""
    for name, values in methods.items():
        if name != "apr":
            values["improvement_percent"] = improvement(methods, name)


def title(name: str, methods: dict, frame_rate_hz: float | None) -> str:
    """A column's title: the method's label and its look-ahead."""
    frames = methods[name].get("lookahead_frames", lookahead(name))
    return f"{label(name)} [{lookahead_text(frames, frame_rate_hz).replace('look-ahead ', '+')}]"


def methods_markdown(methods: dict, frame_rate_hz: float | None) -> list[str]:
    """What each method reads, its look-ahead and whether it is learned (online methods first)."""
    lines = ["", "Methods (look-ahead: frames after frame t whose images the pose of t needs"
             + (f", at {frame_rate_hz:g} Hz" if frame_rate_hz else "") + "):", "",
             "| method | key | reads | look-ahead | learned | |", "| --- | --- | --- | --- | --- | --- |"]
    for name in ordered(methods):
        frames = methods[name].get("lookahead_frames", lookahead(name))
        about = describe(name)
        lines.append(f"| {label(name)} | `{name}` | {about.reads or '–'} | {lookahead_text(frames, frame_rate_hz)} | "
                     f"{'yes' if methods[name].get('learned', about.learned) else 'no (classical)'} | "
                     f"{'paper' if about.paper else 'project'} |")
    return lines


def consistency_markdown(methods: dict) -> list[str]:
    """Coverage of the position ellipsoids and mean NEES of the methods that give covariances."""
    rows = [name for name in ordered(methods) if "position_coverage_95" in methods[name]["overall"]]
    if not rows:
        return []
    lines = ["", "Covariances (position, all test frames): share of frames inside the 68 % and 95 % ellipsoids, "
                 "mean NEES (3 when consistent):", "", "| method | inside 68 % | inside 95 % | mean NEES |",
             "| --- | --- | --- | --- |"]
    for name in rows:
        overall = methods[name]["overall"]
        lines.append(f"| {label(name)} | {100 * overall['position_coverage_68']:.1f} % | "
                     f"{100 * overall['position_coverage_95']:.1f} % | {overall['nees_mean']:.2f} |")
    return lines


def markdown(report: dict) -> str:
    """Table 1's shape: one row per sequence and one overall, median position / orientation error."""
    methods = report["methods"]
    names = ordered(methods)
    rate = report.get("frame_rate_hz")
    header = [report.get("rows", "sequence"), *(title(name, methods, rate) for name in names)]
    has_improvement = "apr" in methods and PAPER in methods
    if has_improvement:
        header.append("improvement")
    lines = [f"# {report['dataset']}: median position (m) / orientation (°) error on the test split", "",
             "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    sequences = sorted({name for method in methods.values() for name in method["sequences"]})

    def cell(values: dict | None) -> str:
        if not values or "position_median_m" not in values:
            return "–"
        return f"{values['position_median_m']:.2f} / {values['orientation_median_deg']:.1f}"

    def row(name: str, pick, value: float | None = None) -> str:
        cells = [name, *(cell(pick(methods[name])) for name in names)]
        if has_improvement:
            value = gain(pick(methods["apr"]), pick(methods[PAPER])) if value is None else value
            cells.append("–" if value is None else f"{value:+.1f} %")
        return "| " + " | ".join(cells) + " |"

    cameras = report.get("cameras", {})
    if report.get("sequence_runs"):
        # One row per test run (the mean over its cameras), then one per camera (the mean over the runs).
        for run in sorted(set(report["sequence_runs"].values())):
            lines.append(row(run, lambda method, r=run: method.get("runs", {}).get(r)))
        for camera in sorted(set(cameras.values())):
            lines.append(row(f"{camera} (all runs)", lambda method, c=camera: method.get("camera_rows", {}).get(c)))
    else:
        for sequence in sequences:
            row_label = f"{sequence} ({cameras[sequence]})" if sequence in cameras else sequence
            lines.append(row(row_label, lambda method, s=sequence: method["sequences"].get(s)))
    lines.append(row("**∅ total**", lambda method: method.get("mean_of_rows"), report.get("improvement_percent")))
    lines.append(row("pooled (all test frames)", lambda method: method["overall"]))
    rows = "test runs'" if report.get("sequence_runs") else "rows'"
    lines += ["", f"∅ total: the mean of the {rows} medians, and the mean of the {rows} improvements of ViPR (paper) "
                  "over APR-only (as the paper's Table 1); pooled: the median over all test frames. [+n]: the "
                  "method's look-ahead, frames after frame t (see Methods)."]
    gains = {name: methods[name].get("improvement_percent") for name in names if name != "apr"}
    if any(value is not None for value in gains.values()):
        lines += ["", "Improvement over APR-only (mean of the rows' improvements of the median position error): "
                  + ", ".join(f"{label(name)} {value:+.1f} %" for name, value in gains.items() if value is not None)
                  + "."]
    lines += methods_markdown(methods, rate)
    lines += consistency_markdown(methods)
    recalls = {name: methods[name]["overall"].get("recall") for name in names if methods[name]["overall"].get("recall")}
    if recalls:
        keys = list(next(iter(recalls.values())))
        lines += ["", "Recall (share of test frames within both thresholds):", "",
                  "| method | " + " | ".join(key.replace("m_", " m, ").replace("deg", "°") for key in keys) + " |",
                  "|" + " --- |" * (len(keys) + 1)]
        for name, recall in recalls.items():
            lines.append(f"| {label(name)} | "
                         + " | ".join(f"{100 * recall.get(key, float('nan')):.1f} %" for key in keys) + " |")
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
            atomic_write_text(path, tum_text(timestamps, [rows[f][:3].tolist() for f in frames],
                                             [rows[f][3:7].tolist() for f in frames]))
            written.append(path)
    for sequence, frames in frames_of.items():
        positions, quaternions, timestamps = truth[sequence]
        index = sorted(frames)
        path = folder / f"{file_stem(sequence)}_gt.tum"
        atomic_write_text(path, tum_text(timestamps[index], positions[index], quaternions[index]))
        written.append(path)
    return written


def thresholds_of(recall: list[list[float]] | None) -> tuple[tuple[float, float], ...]:
    """(metres, degrees) pairs from ``--recall '[[0.05, 5], [0.25, 2]]'``; the defaults for None."""
    if recall is None:
        return RECALL_THRESHOLDS
    if not recall or any(len(pair) != 2 or min(pair) <= 0 for pair in recall):
        raise ConfigError(f"--recall {recall}: expected (metres, degrees) pairs of positive numbers, "
                          "e.g. '[[0.05, 5], [0.25, 2]]'")
    return tuple((float(metres), float(degrees)) for metres, degrees in recall)


def with_recall(summary: dict, run: MethodRun, truth: dict, thresholds) -> dict:
    """``summary`` with the recall at ``thresholds`` computed from the run's per-frame errors
    (overall and per sequence), as metrics.json computes it at the default thresholds."""
    errors = {sequence: frame_errors(rows, truth[sequence])[1:] for sequence, rows in run.predictions.items()
              if sequence in truth}
    if not errors:
        return summary

    def recall(position, orientation) -> dict:
        return {recall_key(metres, degrees): float(((position <= metres) & (orientation <= degrees)).double().mean())
                for metres, degrees in thresholds}

    overall = recall(torch.cat([e[0] for e in errors.values()]), torch.cat([e[1] for e in errors.values()]))
    sequences = {name: {**row, "recall": recall(*errors[name])} if name in errors else row
                 for name, row in summary["sequences"].items()}
    return {**summary, "overall": {**summary["overall"], "recall": overall}, "sequences": sequences}


def build_report(folders: list[str | Path], out: str | Path, *, dataset: dict | None = None,
                 name: str | None = None, notes: list[str] | None = None, plane: str = "auto",
                 recall: list[list[float]] | None = None) -> dict:
    """Collect the runs in ``folders`` and write report.json, report.md, the plots and TUM files into ``out``.

    Args:
        dataset: ``{root, format, scenes}`` for the ground truth; default: the runs' test dataset.
        name: the report's title (default: the dataset folder's name).
        plane: the trajectory plot's plane (``auto``: the two axes of largest spread; ``xy``, ``xz``, ``yz``).
        recall: (metres, degrees) thresholds of the recall columns; default
            :data:`~vipr.core.geometry.RECALL_THRESHOLDS`.
    """
    thresholds = thresholds_of(recall)
    runs = find_runs(folders)
    out = Path(out)
    methods, relative = {}, {}
    for run in runs:
        if run.relative:
            relative[run.method] = {key: value for key, value in run.metrics.items() if key != "sequences"}
            continue
        if run.method in methods:
            raise ConfigError(f"two runs of method {run.method!r}: {methods[run.method]['folder']} and {run.folder}")
        methods[run.method] = {**summarise(run), "folder": str(run.folder)}
    dataset = dataset or tested_dataset(runs)
    root = Path(dataset["root"])
    add_improvements(methods)
    report = {"dataset": name or root.name, "methods": methods, "improvement_percent": improvement(methods),
              "improvement_pooled_percent": pooled_improvement(methods)}
    if relative:
        report["relative"] = relative
    if notes:
        report["notes"] = notes
    sequences = (ground_truth_streams(root, dataset.get("format", "7scenes"), dataset.get("scenes"))
                 if root.is_dir() else {})
    truth = {name: values[:3] for name, values in sequences.items()}
    cameras = {name: values[3] for name, values in sequences.items()}
    rates = sorted({values[4] for values in sequences.values() if values[4]})
    report["frame_rate_hz"] = rates[0] if len(rates) == 1 else None
    if len(set(cameras.values())) > 1:
        # A multi-camera rig's test streams are the paper's rows per camera (Industry: cam #0, #1, …).
        report["cameras"] = cameras
    runs_of = {name: values[5] for name, values in sequences.items() if values[5]}
    if 1 < len(set(runs_of.values())) < len(runs_of):  # several runs, of a rig of several cameras
        # Several test runs (industry1: one per challenge, Table 1's Scenario #1 rows): a row per
        # run, the mean of its cameras' medians, and a row per camera, its mean over the runs.
        report["sequence_runs"] = runs_of
        for method in methods.values():
            method["runs"] = grouped_rows(method["sequences"], runs_of)
            if "cameras" in report:
                method["camera_rows"] = grouped_rows(method["sequences"], cameras)
        add_improvements(methods)  # over the run rows, as the table shows them
        report["improvement_percent"] = improvement(methods)
    for run in runs:
        if run.method in methods and str(run.folder) == methods[run.method]["folder"]:
            methods[run.method] = with_recall(methods[run.method], run, truth, thresholds)
    report["files"] = [str(path.relative_to(out)) for path in
                       plot(runs, truth, out, plane) + export_tum(runs, truth, out / "trajectories")] if truth else []
    atomic_write_json(out / "report.json", report)
    atomic_write_text(out / "report.md", markdown(report))
    return report


def scene_report(folders: dict[str, Path], out: str | Path, *, name: str | None = None,
                 recall: list[list[float]] | None = None) -> dict:
    """Table 1 of a dataset trained one model per scene (the paper's 7-Scenes and Cambridge rows).

    Args:
        folders: scene → that scene's pipeline folder (its report.json and stage run folders).

    Returns the report (written to ``out``/report.json and report.md) in :func:`build_report`'s
    shape with ``"rows": "scene"``: per method ``sequences`` holds a row per scene (the median over
    that scene's test frames), ``mean_of_rows`` the ∅ total (mean of the scenes' medians),
    ``overall`` the median over the test frames of every scene pooled, and
    ``improvement_percent`` the mean of the scenes' improvements.
    """
    reports = {scene: json.loads((Path(folder) / "report.json").read_text()) for scene, folder in folders.items()}
    methods: dict[str, dict] = {}
    relative: dict[str, dict] = {}
    for method in ordered({m: None for report in reports.values() for m in report["methods"]}):
        rows, positions, orientations = {}, [], []
        for scene, report in reports.items():
            if method not in report["methods"]:
                continue
            rows[scene] = report["methods"][method]["overall"]
            run = find_runs([report["methods"][method]["folder"]])[0]
            dataset = tested_dataset([run])
            truth = ground_truth(dataset["root"], dataset.get("format", "7scenes"), dataset.get("scenes"))
            for sequence, predicted in run.predictions.items():
                if sequence in truth:
                    _, position, orientation = frame_errors(predicted, truth[sequence])
                    positions.append(position)
                    orientations.append(orientation)
        overall = (median_summary(torch.cat(positions), torch.cat(orientations), thresholds=thresholds_of(recall))
                   if positions else {})
        methods[method] = {"overall": overall, "sequences": rows,
                           "mean_of_rows": {key: statistics.fmean(row[key] for row in rows.values())
                                            for key in ("position_median_m", "orientation_median_deg")},
                           "folders": {scene: reports[scene]["methods"][method]["folder"] for scene in rows}}
    for scene, report in reports.items():
        for method, values in report.get("relative", {}).items():
            relative[f"{method} ({scene})"] = values
    report = {"dataset": name or "scenes", "rows": "scene", "scenes": list(reports), "methods": methods,
              "improvement_percent": improvement(methods), "improvement_pooled_percent": pooled_improvement(methods),
              "files": [f"{scene}/report.md" for scene in reports]}
    if relative:
        report["relative"] = relative
    out = Path(out)
    atomic_write_json(out / "report.json", report)
    atomic_write_text(out / "report.md", markdown(report).rstrip("\n") + "\n\nPer scene (its test sequences, plots "
                      "and TUM trajectories): " + ", ".join(f"[{scene}]({scene}/report.md)" for scene in reports) + "\n")
    return report


def spread(values: list[float]) -> dict:
    """``{"mean", "sd", "values"}``; the sample standard deviation (0 for one value)."""
    return {"mean": statistics.fmean(values), "sd": statistics.stdev(values) if len(values) > 1 else 0.0,
            "values": values}


def seed_report(reports: dict[int, dict], out: str | Path, *, name: str | None = None) -> dict:
    """Combine one report per training seed into ``out``/report.json and report.md.

    Args:
        reports: seed → that seed's report (as :func:`build_report` returns it).

    Returns ``{"dataset", "seeds", "methods": {method: {"position_median_m": spread,
    "orientation_median_deg": spread, "lookahead_frames", "learned", "seeds", and the coverage
    keys' spreads where the method gives covariances}}, "improvement_percent": spread,
    "improved": n, "comparisons": [...], "per_seed"}``, over the seeds in which the method ran.
    ``comparisons``: for each pair of every registered method's ``compare`` pair (:mod:`vipr.methods`) both present, in how
    many seeds the first's median position error was lower.
    """
    seeds = sorted(reports)
    methods: dict[str, dict] = {}
    for method in ordered({m: None for report in reports.values() for m in report["methods"]}):
        entries = [reports[seed]["methods"][method] for seed in seeds if method in reports[seed]["methods"]]
        rows = [entry["overall"] for entry in entries]
        methods[method] = {key: spread([row[key] for row in rows])
                           for key in ("position_median_m", "orientation_median_deg", *CONSISTENCY)
                           if all(key in row for row in rows)}
        methods[method]["seeds"] = len(rows)
        methods[method]["lookahead_frames"] = entries[0].get("lookahead_frames", lookahead(method))
        methods[method]["learned"] = entries[0].get("learned", describe(method).learned)
    gains = [reports[seed]["improvement_percent"] for seed in seeds
             if reports[seed].get("improvement_percent") is not None]
    comparisons = []
    for first, second in registered_comparisons():
        pairs = [(reports[seed]["methods"][first]["overall"]["position_median_m"],
                  reports[seed]["methods"][second]["overall"]["position_median_m"]) for seed in seeds
                 if first in reports[seed]["methods"] and second in reports[seed]["methods"]]
        if pairs:
            comparisons.append({"method": first, "against": second, "better": sum(a < b for a, b in pairs),
                                "seeds": len(pairs),
                                "gain_percent": spread([100.0 * (b - a) / b for a, b in pairs if b > 0])})
    report = {"dataset": name or next(iter(reports.values()))["dataset"], "seeds": seeds, "methods": methods,
              "frame_rate_hz": next(iter(reports.values())).get("frame_rate_hz"),
              "improvement_percent": spread(gains) if gains else None,
              "improved": sum(gain > 0 for gain in gains), "comparisons": comparisons,
              "per_seed": {str(seed): {"improvement_percent": reports[seed].get("improvement_percent"),
                                       **{method: reports[seed]["methods"][method]["overall"]
                                          for method in reports[seed]["methods"]}} for seed in seeds}}
    out = Path(out)
    atomic_write_json(out / "report.json", report)
    atomic_write_text(out / "report.md", seed_markdown(report))
    return report


def seed_markdown(report: dict) -> str:
    """Per method the mean ± sd over seeds of the median errors, coverage where given, and the
    comparisons per seed."""
    seeds = report["seeds"]
    rate = report.get("frame_rate_hz")
    lines = [f"# {report['dataset']}: median position (m) / orientation (°) error on the test split, "
             f"mean ± sd over {len(seeds)} training seeds ({', '.join(map(str, seeds))})", "",
             "| method | look-ahead | position (m) | orientation (°) | inside 95 % ellipsoid | seeds |",
             "| --- | --- | --- | --- | --- | --- |"]
    for method, values in report["methods"].items():
        position, orientation = values["position_median_m"], values["orientation_median_deg"]
        coverage = values.get("position_coverage_95")
        coverage_text = f"{100 * coverage['mean']:.1f} ± {100 * coverage['sd']:.1f} %" if coverage else "–"
        lines.append(f"| {label(method)} | {lookahead_text(values.get('lookahead_frames', lookahead(method)), rate)} | "
                     f"{position['mean']:.3f} ± {position['sd']:.3f} | "
                     f"{orientation['mean']:.2f} ± {orientation['sd']:.2f} | {coverage_text} | {values['seeds']} |")
    gain = report.get("improvement_percent")
    if gain:
        per_seed = ", ".join(f"seed {seed}: {report['per_seed'][str(seed)]['improvement_percent']:+.1f} %"
                             for seed in seeds if report["per_seed"][str(seed)]["improvement_percent"] is not None)
        lines += ["", f"ViPR (paper) vs APR-only (median position): {gain['mean']:+.1f} ± {gain['sd']:.1f} %; "
                      f"improved in {report['improved']} of {len(gain['values'])} seeds ({per_seed})."]
    for comparison in report.get("comparisons", []):
        values = comparison["gain_percent"]
        lines.append(f"- {label(comparison['method'])} vs {label(comparison['against'])}: better in "
                     f"{comparison['better']} of {comparison['seeds']} seeds, median position "
                     f"{values['mean']:+.1f} ± {values['sd']:.1f} % (" + ", ".join(f"{v:+.1f}" for v in values["values"])
                     + ")")
    return "\n".join(lines) + "\n"
