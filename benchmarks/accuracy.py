"""Accuracy against the paper's baselines and a classical fusion, on the synthetic presets.

    python benchmarks/accuracy.py [--quick] [--presets industry1 industry2 industry3 sevenscenes] [--seeds 0 1 2]
                                  [--threads N] [--accelerator gpu] [--budget apr=90 rpr=30 …] [--zones 3]

Per preset: the data (``vipr synth``), then ``vipr pipeline`` on a pipeline YAML written
here (stages apr, rpr, pe (the paper's PE, ``vipr_paper``), pe_online, posenet, apr_lstm, e2e, each
from its ``configs/*_quickstart.yaml`` with the preset's data root, this script's sizes in the
dataset section and its epochs as stage ``arguments``, and the classical fusion of the apr and rpr
runs, :mod:`vipr.baselines.fusion`: the EKF at lags 1 and 0 and the RTS smoother), then
``vipr.runs.report.build_report`` over all of them. With ``--seeds`` all of it once per training seed (``seed_everything``; the data
stays the same) into ``<out>/<preset>/seed-<n>``. Prints the paper's Table 1 per preset and run,
then per preset and method the mean ± sd over seeds of the median errors and the improvements
per seed (:data:`COLUMNS`: the paper's PE and the online PE vs APR-only, the online PE vs the EKF
at the same look-ahead, …) with how many seeds agree; writes
``benchmarks/results/accuracy.json``: per preset ``{"seeds": {n: report.json-shaped object with a
``benchmark`` entry (mode, sizes, epochs, timings, load, the fusion's noise model)}, "summary"}``.

``--quick`` (a CPU, about 11 minutes a seed on the 2-core machine): 64×48 images seen whole at 43×32, tens
of frames per sequence, 8 epochs for the image stages: figures from undertrained networks on a
few hundred frames, to exercise every method end to end. The full mode (a GPU): the presets at
their own size and length (the networks see the quickstart dataset section's image sizes, the
recipe they were tuned with), more epochs. ``--budget STAGE=SECONDS …`` caps each stage's training
time (Lightning's ``max_time``; the stage stops at the budget or its epochs, whichever comes first,
and is tested as it is), so that a run fits a time box (``benchmarks/gpu.sh``: about 8 minutes on
one GPU, data generation included).
Finished stages are skipped on a rerun (the pipeline's done.json); ``--redo`` retrains.
``--zones Z`` also trains an RPR and the E2E variant on Z × Z flow zones (``dataset.flow.zones``;
paper §6 tries 3 × 3), with the rpr and e2e stages' own arguments, into ``rpr_zones<Z>`` and
``e2e_zones<Z>`` beside the pipeline's folders; the report shows it as its own row.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PRESETS = ("industry1", "industry2", "industry3", "sevenscenes")
STAGES = ("apr", "rpr", "pe", "pe_online", "posenet", "apr_lstm", "e2e")
# The classical fusion of the apr and rpr runs: at the online PE's look-ahead (lag 1), causal (lag 0)
# and the RTS smoother over the whole sequence (the pipeline's fusion stages).
FUSION = ("fusion_ekf", "fusion_ekf_causal", "fusion_ekf_rts")
# The data modules that cut windows from images (the PEs read cached stage predictions instead).
WINDOW_STAGES = ("apr", "rpr", "posenet", "apr_lstm", "e2e")

# --quick: frames per sequence (industry2 has 3 cameras, industry3 4 cameras and 2 training
# drives, sevenscenes 1 camera and 2 training sequences), so a few hundred frames each, whole 43×32 frames,
# and no loader workers (on 2 busy cores the worker processes only compete with training).
# industry1 has 8 cameras, 2 training runs and 8 test runs (one per challenge): 24 frames a sequence
# give it about industry3's number of training images.
QUICK_DATA = {"industry1": {"frames": 24, "width": 64, "height": 48},
              "industry2": {"frames": 80, "width": 64, "height": 48},
              "industry3": {"frames": 40, "width": 64, "height": 48},
              "sevenscenes": {"frames": 100, "width": 64, "height": 48}}
QUICK_IMAGES = {"short_side": 32, "crop": None}
# The RPR and PE train on cached zone features / stage predictions in seconds an epoch (30 RPR
# epochs: 8 s), the image stages take ~10 s an epoch: the small stages get many more epochs.
QUICK_EPOCHS = {"apr": 8, "posenet": 8, "apr_lstm": 8, "rpr": 300, "pe": 60, "pe_online": 4, "e2e": 1}
QUICK_LOADER = {"stride": 1, "num_workers": 0}
FULL_IMAGES: dict = {}  # the quickstart dataset section's own (short side 48, whole frames)
FULL_EPOCHS = {"apr": 60, "posenet": 60, "apr_lstm": 60, "rpr": 300, "pe": 150, "pe_online": 4, "e2e": 5}
FULL_LOADER = {"stride": 1, "num_workers": 4}
# A larger held-out tail than the default 0.1: the fusion's noise and the PE's remedy are
# calibrated on it, and --quick sequences are short.
HOLDOUT = 0.2
IMAGE_STAGES = ("apr", "posenet", "apr_lstm", "e2e")


def load_average() -> float:
    return os.getloadavg()[0]


def max_time(seconds: int) -> str:
    """Lightning's ``max_time`` text ``DD:HH:MM:SS``."""
    minutes, second = divmod(int(seconds), 60)
    hours, minute = divmod(minutes, 60)
    days, hour = divmod(hours, 24)
    return f"{days:02d}:{hour:02d}:{minute:02d}:{second:02d}"


def parse_budget(items: list[str]) -> dict[str, int]:
    """``["apr=90", "rpr=30"]`` → ``{"apr": 90, "rpr": 30}`` (seconds of training per stage)."""
    budget = {}
    for item in items:
        stage, _, seconds = item.partition("=")
        if stage not in STAGES or not seconds.isdigit() or int(seconds) < 1:
            raise SystemExit(f"--budget {item}: expected STAGE=SECONDS with STAGE one of {', '.join(STAGES)}")
        budget[stage] = int(seconds)
    return budget


def stage_arguments(stage: str, epochs: dict, loader: dict, accelerator: str, seed: int,
                    budget: dict[str, int] | None = None) -> list[str]:
    arguments = ["--trainer.max_epochs", str(epochs[stage]), "--trainer.accelerator", accelerator,
                 "--trainer.enable_progress_bar", "false", "--seed_everything", str(seed)]
    if budget and stage in budget:
        arguments += ["--trainer.max_time", max_time(budget[stage])]
    if stage in WINDOW_STAGES:
        arguments += ["--data.init_args.stride", str(loader["stride"])]
    return arguments


def pipeline_yaml(preset: str, root: Path, out: Path, images: dict, epochs: dict, loader: dict,
                  accelerator: str, seed: int, budget: dict[str, int] | None = None) -> str:
    import yaml

    dataset = {**yaml.safe_load((REPO / "configs" / "datasets" / "quickstart.yaml").read_text()), "root": str(root),
               "holdout_fraction": HOLDOUT, "num_workers": loader["num_workers"], **images}
    stages = {stage: {"configs": [str(REPO / "configs" / f"{stage}_quickstart.yaml")],
                      "arguments": stage_arguments(stage, epochs, loader, accelerator, seed, budget)}
              for stage in STAGES}
    stages.update({name: True for name in FUSION})
    config = {"name": preset, "out": str(out), "dataset": dataset, "preset": preset, "seed": 0, "stages": stages}
    return yaml.safe_dump(config, sort_keys=False)


def train_other_zones(out: Path, pipeline: dict, zones: int) -> Path:
    """The RPR and the E2E variant on ``zones`` × ``zones`` flow zones, from the pipeline's APR, with
    the pipeline's dataset section and the rpr and e2e stages' configs and arguments; the tested
    E2E run folder (``e2e_zones<Z>``). Skipped where it was tested before."""
    import yaml

    from vipr.orchestration.cli import main

    dataset = out / f"dataset_zones{zones}.yaml"
    dataset.write_text(yaml.safe_dump({"dataset": {**pipeline["dataset"], "flow": {
        **pipeline["dataset"].get("flow", {}), "zones": zones}}}))
    rpr, e2e = out / f"rpr_zones{zones}", out / f"e2e_zones{zones}"
    for stage, folder, more in (("rpr", rpr, []),
                                ("e2e", e2e, ["--model.init_args.apr_checkpoint", str(out / "apr" / "checkpoints" / "last.ckpt"),
                                              "--model.init_args.rpr_checkpoint", str(rpr / "checkpoints" / "last.ckpt")])):
        if (folder / "metrics.json").is_file():
            continue
        plan = pipeline["stages"][stage]
        args = [arg for config in plan["configs"] for arg in ("--config", config)]
        args += ["--config", str(dataset), *plan["arguments"], *more, "--trainer.default_root_dir", str(folder)]
        for command in (["fit", *args], ["test", *args, "--ckpt_path", str(folder / "checkpoints" / "last.ckpt")]):
            if main(command) != 0:
                raise SystemExit(f"[accuracy] {out}: `vipr {command[0]}` of {folder.name} failed (see above)")
    return e2e


def run_preset(preset: str, quick: bool, base: Path, data_base: Path, accelerator: str, redo: bool,
               seed: int = 0, budget: dict[str, int] | None = None, zones: int | None = None) -> dict:
    from vipr.orchestration.cli import main
    from vipr.runs.report import build_report, markdown
    from vipr.synth import synth

    started = time.monotonic()
    load_start = load_average()
    root, out = data_base / preset, base / preset / f"seed-{seed}"
    sizes = QUICK_DATA[preset] if quick else {}
    if not root.is_dir():
        print(f"[accuracy] {preset}: generating {root} {sizes or '(full preset)'}", flush=True)
        synth(preset=preset, out=str(root), seed=0, progress=False, **sizes)
    if redo and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    images, epochs, loader = (QUICK_IMAGES, QUICK_EPOCHS, QUICK_LOADER) if quick else (FULL_IMAGES, FULL_EPOCHS,
                                                                                      FULL_LOADER)
    # Stages a previous run finished (the pipeline skips them): their training is not in wall_s.
    reused = [stage for stage in STAGES if (out / stage / "done.json").is_file()]
    config = out / "pipeline.yaml"
    config.write_text(pipeline_yaml(preset, root, out, images, epochs, loader, accelerator, seed, budget))
    if main(["pipeline", "--config", str(config)]) != 0:
        raise SystemExit(f"[accuracy] {preset}: the pipeline failed (see above)")
    timings = {"pipeline_s": round(time.monotonic() - started, 1)}
    for name in FUSION:
        metrics = json.loads((out / name / "metrics.json").read_text())
        print(f"[accuracy] {preset}: {metrics['method']} median {metrics['position_median_m']:.3f} m / "
              f"{metrics['orientation_median_deg']:.2f}°", flush=True)
    folders = [out / stage for stage in (*STAGES, *FUSION)]
    if zones is not None:
        import yaml

        folders.append(train_other_zones(out, yaml.safe_load(config.read_text()), zones))
    report = build_report(folders, out,
                          dataset={"root": str(root), "format": "7scenes", "scenes": None}, name=f"{preset} (seed {seed})")
    print(markdown(report), end="", flush=True)
    report["benchmark"] = {
        "mode": "quick" if quick else "full", "seed": seed, "data": {"root": str(root), **sizes},
        "images": images, "epochs": epochs, "budget_s": budget or {}, "loader": loader, "holdout_fraction": HOLDOUT,
        "accelerator": accelerator, "other_zones": zones,
        "wall_s": round(time.monotonic() - started, 1), "reused_stages": reused, **timings,
        "load_average_start": round(load_start, 2), "load_average_end": round(load_average(), 2),
        "noise": json.loads((out / "fusion_ekf" / "metrics.json").read_text())["noise"],
    }
    return report


COLUMNS = {"vipr_paper_vs_apr": "ViPR (paper) vs APR-only", "online_vs_apr": "online PE vs APR-only",
           "ekf_vs_apr": "EKF (lag 1) vs APR-only", "online_vs_ekf": "online PE vs EKF (lag 1)",
           "online_lag0_vs_ekf_lag0": "online PE (lag 0) vs EKF (lag 0)"}


def gains(report: dict) -> dict[str, float | None]:
    """The improvement columns of one run, in %, as Table 1's total: the mean over the table's rows
    (test sequences, or test runs) of each row's improvement of the median position error over the
    reference."""
    from vipr.runs.report import table_rows

    methods = report["methods"]

    def mean_gain(reference: str, method: str) -> float | None:
        if reference not in methods or method not in methods:
            return None
        rows = table_rows(methods[reference])
        values = [100.0 * (rows[name]["position_median_m"] - row["position_median_m"]) / rows[name]["position_median_m"]
                  for name, row in table_rows(methods[method]).items()
                  if name in rows and rows[name]["position_median_m"] > 0]
        return sum(values) / len(values) if values else None

    return {"vipr_paper_vs_apr": mean_gain("apr", "vipr_paper"), "online_vs_apr": mean_gain("apr", "pe_online"),
            "ekf_vs_apr": mean_gain("apr", "fusion_ekf"), "online_vs_ekf": mean_gain("fusion_ekf", "pe_online"),
            "online_lag0_vs_ekf_lag0": mean_gain("fusion_ekf_causal", "pe_online_lag0")}


def seed_summary(runs: dict[int, dict]) -> dict:
    """Over the seeds of one preset: per method mean ± sd of the medians; per column the gains per seed."""
    from vipr.runs.report import ordered, spread

    methods = ordered({name: None for report in runs.values() for name in report["methods"]})
    summary = {"seeds": sorted(runs), "methods": {}, "gains": {}}
    for name in methods:
        # The ∅ total row of Table 1: the mean of the test sequences' medians.
        rows = [report["methods"][name]["mean_of_rows"] for report in runs.values() if name in report["methods"]]
        summary["methods"][name] = {key: spread([row[key] for row in rows])
                                    for key in ("position_median_m", "orientation_median_deg")}
    # Several test runs (industry1): each run's row, the mean of its cameras' medians, over the seeds.
    for name in methods:
        per_run = [report["methods"][name].get("runs") for report in runs.values() if name in report["methods"]]
        if per_run and all(per_run):
            summary.setdefault("runs", {})[name] = {
                run: {key: spread([rows[run][key] for rows in per_run if run in rows])
                      for key in ("position_median_m", "orientation_median_deg")}
                for run in per_run[0]}
    for column in COLUMNS:
        values = [gains(report)[column] for report in runs.values()]
        values = [value for value in values if value is not None]
        if values:
            summary["gains"][column] = {**spread(values), "positive": sum(value > 0 for value in values)}
    return summary


def summary_text(summaries: dict[str, dict]) -> str:
    from vipr.methods import label

    methods = []
    for summary in summaries.values():
        methods += [name for name in summary["methods"] if name not in methods]
    lines = ["∅ total (mean of the test sequences' median position m / orientation °), mean ± sd over seeds:", "",
             "| preset | seeds | " + " | ".join(label(name) for name in methods) + " |",
             "|" + " --- |" * (len(methods) + 2)]
    for preset, summary in summaries.items():
        cells = []
        for name in methods:
            values = summary["methods"].get(name)
            cells.append("–" if values is None else
                         f"{values['position_median_m']['mean']:.2f} ± {values['position_median_m']['sd']:.2f} / "
                         f"{values['orientation_median_deg']['mean']:.1f} ± {values['orientation_median_deg']['sd']:.1f}")
        lines.append(f"| {preset} | {len(summary['seeds'])} | " + " | ".join(cells) + " |")
    for preset, summary in summaries.items():
        if not summary.get("runs"):
            continue
        names = list(summary["runs"])
        lines += ["", f"{preset}: a row per test run (the mean of its cameras' median position m / orientation °), "
                      "mean ± sd over seeds:", "",
                  "| test run | " + " | ".join(label(name) for name in names) + " |", "|" + " --- |" * (len(names) + 1)]
        for run in summary["runs"][names[0]]:
            cells = []
            for name in names:
                values = summary["runs"][name].get(run)
                cells.append("–" if values is None else
                             f"{values['position_median_m']['mean']:.2f} ± {values['position_median_m']['sd']:.2f} / "
                             f"{values['orientation_median_deg']['mean']:.1f} ± "
                             f"{values['orientation_median_deg']['sd']:.1f}")
            lines.append(f"| {run} | " + " | ".join(cells) + " |")
    titles = COLUMNS
    lines += ["", "Total improvement (mean of the rows' improvements of the median position error; mean ± sd over "
                  "seeds; seeds with a gain; per seed):", "",
              "| preset | " + " | ".join(titles.values()) + " |", "|" + " --- |" * (len(titles) + 1)]
    for preset, summary in summaries.items():
        cells = []
        for column in titles:
            value = summary["gains"].get(column)
            cells.append("–" if value is None else
                         f"{value['mean']:+.1f} ± {value['sd']:.1f} % ({value['positive']}/{len(value['values'])}: "
                         + ", ".join(f"{v:+.1f}" for v in value["values"]) + ")")
        lines.append(f"| {preset} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small data and few epochs (a CPU, ≲15 min)")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (the data stays the same)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (default 1: on busy cores more threads spin and stall)")
    parser.add_argument("--accelerator", default="cpu", choices=["cpu", "gpu", "auto"])
    parser.add_argument("--out", help="run folders (default runs/accuracy[-quick]/<preset>)")
    parser.add_argument("--data", help="dataset folders (default data/accuracy[-quick]/<preset>)")
    parser.add_argument("--redo", action="store_true", help="retrain every stage (remove the run folders first)")
    parser.add_argument("--json", help="result file (default benchmarks/results/accuracy.json; presets merged in)")
    parser.add_argument("--budget", nargs="+", default=[], metavar="STAGE=SECONDS",
                        help="training time per stage, e.g. apr=90 rpr=30 (Lightning's max_time)")
    parser.add_argument("--zones", type=int, choices=range(1, 17), metavar="Z",
                        help="also the RPR and the E2E variant on Z × Z flow zones (paper §6: 3), as e2e_zones<Z>")
    options = parser.parse_args(argv)
    budget = parse_budget(options.budget)

    import torch

    torch.set_num_threads(options.threads)
    suffix = "-quick" if options.quick else ""
    base = Path(options.out or REPO / "runs" / f"accuracy{suffix}")
    data_base = Path(options.data or REPO / "data" / f"accuracy{suffix}")
    # One file for both modes: each preset's "benchmark" entry says which mode wrote it.
    result_path = Path(options.json or REPO / "benchmarks" / "results" / "accuracy.json")
    started = time.monotonic()
    print(f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, {options.threads} torch threads, "
          f"accelerator {options.accelerator}, torch {torch.__version__}, load average {load_average():.2f}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, mode {'quick' if options.quick else 'full'}",
          flush=True)
    results = {}
    for preset in options.presets:
        runs = {seed: run_preset(preset, options.quick, base, data_base, options.accelerator, options.redo, seed,
                                 budget, options.zones) for seed in options.seeds}
        results[preset] = {"seeds": {str(seed): report for seed, report in runs.items()}, "summary": seed_summary(runs)}
    text = summary_text({preset: result["summary"] for preset, result in results.items()})
    print("\n" + text, end="")
    print(f"total {time.monotonic() - started:.0f} s, load average {load_average():.2f}; written {result_path}")
    from vipr.core.files import atomic_write_json

    previous = json.loads(result_path.read_text()) if result_path.is_file() else {}
    # Entries of the old one-run format (a report per preset) are replaced, not merged.
    previous = {preset: value for preset, value in previous.items() if "summary" in value}
    atomic_write_json(result_path, {**previous, **results})
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "src"))
    sys.exit(main())
