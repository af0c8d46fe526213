"""``vipr pipeline``: the main job, from images to the paper's Table 1.

A pipeline config (``configs/quickstart.yaml``) names the dataset (generated with ``vipr synth``
when missing), an output folder and the stages, each a list of ``vipr fit`` configs::

    name: quickstart
    out: runs/quickstart
    data: {root: data/quickstart, preset: quickstart, seed: 0}
    stages:
      apr: [configs/apr_quickstart.yaml]
      rpr: [configs/rpr_quickstart.yaml]
      pe: [configs/pe_quickstart.yaml]          # needs apr and rpr
      posenet: [configs/posenet_quickstart.yaml]
      fusion_ekf: []                            # the classical EKF fusion of the apr and rpr runs
    arguments: {pe: [--model.init_args.remedy, noise]}   # optional extra arguments per stage

Every stage runs ``vipr fit`` then ``vipr test`` into its own run folder ``<out>/<stage>``, with
``--trainer.default_root_dir`` and ``--data.init_args.root`` set by the pipeline (and, for the
stages that build on others, ``--model.init_args.apr_checkpoint``/``rpr_checkpoint``). A stage is
finished when its ``done.json`` is there (written atomically after its test); a rerun skips it.
A stage with a checkpoint but no ``done.json`` was interrupted: its fit resumes from
``checkpoints/last.ckpt``. ``--redo STAGE`` trains a stage (and the stages built on it) again.
Finally ``<out>/report.json``, ``report.md``, the plots and the TUM trajectories are written
(:mod:`vipr.runs.report`).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from vipr.core.errors import ConfigError, TrainingInterrupted, ViprError
from vipr.core.files import atomic_write_json

# Stages that start from the APR and RPR checkpoints.
DEPENDENT = ("pe", "pe_no_remedy", "e2e")
# Stages that are no training run: the classical fusion of the tested APR and RPR runs
# (vipr.baselines.fusion, an extended Kalman filter); their config list is empty.
CLASSICAL = ("fusion_ekf",)
KNOWN_KEYS = {"name", "out", "data", "stages", "arguments"}


@dataclass
class PipelineConfig:
    name: str
    out: Path
    root: Path
    preset: str | None
    seed: int
    stages: dict[str, list[str]]
    arguments: dict[str, list[str]] = field(default_factory=dict)


def read_config(path: str | Path) -> PipelineConfig:
    """Read and check a pipeline YAML; every error names the file and the key."""
    from omegaconf import OmegaConf

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"pipeline config {path}: no such file")
    try:
        values = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except Exception as error:  # OmegaConf raises several types for malformed YAML
        raise ConfigError(f"pipeline config {path}: not valid YAML ({error})") from None
    if not isinstance(values, dict):
        raise ConfigError(f"pipeline config {path}: expected a mapping at the top level")
    unknown = set(values) - KNOWN_KEYS
    if unknown:
        raise ConfigError(f"pipeline config {path}: unknown key(s) {sorted(unknown)}; expected {sorted(KNOWN_KEYS)}")
    data = values.get("data") or {}
    if not isinstance(data, dict) or "root" not in data:
        raise ConfigError(f"pipeline config {path}: key 'data.root' is required (the dataset folder)")
    stages = values.get("stages")
    if not isinstance(stages, dict) or not stages:
        raise ConfigError(f"pipeline config {path}: key 'stages' must map stage names to lists of configs")
    for stage, configs in stages.items():
        if not isinstance(configs, list) or not all(isinstance(item, str) for item in configs):
            raise ConfigError(f"pipeline config {path}: stages.{stage} must be a list of config files")
        if (stage in CLASSICAL) != (not configs):
            raise ConfigError(f"pipeline config {path}: stages.{stage} must be "
                              + ("[] (it trains nothing)" if stage in CLASSICAL else "a non-empty list of config files"))
        for config in configs:
            if not Path(config).is_file():
                raise ConfigError(f"pipeline config {path}: stages.{stage}: {config}: no such file")
    for stage in stages:
        if stage in DEPENDENT + CLASSICAL and not {"apr", "rpr"} <= set(stages):
            raise ConfigError(f"pipeline config {path}: stage {stage} needs the stages apr and rpr")
    arguments = values.get("arguments") or {}
    for stage, items in arguments.items():
        if stage not in stages or not isinstance(items, list):
            raise ConfigError(f"pipeline config {path}: arguments.{stage} must be a list for a stage in 'stages'")
    return PipelineConfig(
        name=str(values.get("name") or path.stem), out=Path(values.get("out") or f"runs/{path.stem}"),
        root=Path(data["root"]), preset=data.get("preset"), seed=int(data.get("seed", 0)),
        stages=stages, arguments={stage: [str(item) for item in items] for stage, items in arguments.items()},
    )


def ordered_stages(stages: dict) -> list[str]:
    """APR and RPR first, the stages built on them next, then the baselines, in config order."""
    first = [stage for stage in ("apr", "rpr") if stage in stages]
    dependent = [stage for stage in stages if stage in DEPENDENT + CLASSICAL]
    return first + dependent + [stage for stage in stages if stage not in first and stage not in dependent]


def run_cli(arguments: list[str]) -> None:
    """One ``vipr`` command in this process; a non-zero status stops the pipeline."""
    import warnings

    import torch

    from vipr.orchestration.cli import main

    threads = torch.get_num_threads()
    try:
        with warnings.catch_warnings():
            # Lightning warns that `args` came from Python while sys.argv holds the pipeline's own.
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter")
            status = main(arguments)
    finally:
        # A stage may lower the thread count for its small networks (StageModule.cpu_threads).
        torch.set_num_threads(threads)
    if status > 128:
        # Stopped by a signal after writing last.ckpt (vipr.callbacks.ResumeCheckpoint).
        raise TrainingInterrupted(f"`vipr {' '.join(arguments)}` was stopped; the same vipr pipeline command "
                                  "resumes it", status - 128)
    if status != 0:
        raise ViprError(f"`vipr {' '.join(arguments)}` failed (exit status {status})")


def stage_arguments(config: PipelineConfig, stage: str) -> list[str]:
    folder = config.out / stage
    arguments = [argument for item in config.stages[stage] for argument in ("--config", item)]
    arguments += ["--trainer.default_root_dir", str(folder), "--data.init_args.root", str(config.root)]
    if stage in DEPENDENT:
        arguments += ["--model.init_args.apr_checkpoint", str(config.out / "apr" / "checkpoints" / "last.ckpt"),
                      "--model.init_args.rpr_checkpoint", str(config.out / "rpr" / "checkpoints" / "last.ckpt")]
    return arguments + config.arguments.get(stage, [])


def run_stage(config: PipelineConfig, stage: str) -> str:
    """Fit (or resume) and test one stage; returns what was done."""
    folder = config.out / stage
    if stage in CLASSICAL:
        from vipr.baselines.fusion import fuse_runs

        fuse_runs(config.out / "apr", config.out / "rpr", folder, data=str(config.root))
        atomic_write_json(folder / "done.json", {"stage": stage, "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        return "fused"
    arguments = stage_arguments(config, stage)
    checkpoint = folder / "checkpoints" / "last.ckpt"
    resume = checkpoint.is_file()
    run_cli(["fit", *arguments, *(["--ckpt_path", str(checkpoint)] if resume else [])])
    run_cli(["test", *arguments, "--ckpt_path", str(checkpoint)])
    atomic_write_json(folder / "done.json", {"stage": stage, "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
    return "resumed" if resume else "trained"


def pipeline(config: str, redo: list[str] | None = None) -> Path:
    """Run the main job: data, every stage's fit and test, then the report.

    Args:
        config: a pipeline YAML (configs/quickstart.yaml).
        redo: stages to train again although they finished (the stages built on them follow).
    """
    settings = read_config(config)
    redo = list(redo or [])
    for stage in redo:
        if stage not in settings.stages:
            raise ConfigError(f"--redo {stage}: not a stage of {config} (stages: {', '.join(settings.stages)})")
    if {"apr", "rpr"} & set(redo):
        redo += [stage for stage in settings.stages if stage in DEPENDENT + CLASSICAL]
    started = time.monotonic()

    def say(message: str) -> None:
        print(f"[vipr pipeline {time.monotonic() - started:6.0f} s] {message}", flush=True)

    if not settings.root.is_dir():
        if not settings.preset:
            raise ConfigError(f"data.root {settings.root}: no such folder, and no data.preset to generate it")
        say(f"generating the {settings.preset} data in {settings.root}")
        from vipr.synth import synth

        synth(preset=settings.preset, out=str(settings.root), seed=settings.seed)
    stages = ordered_stages(settings.stages)
    for index, stage in enumerate(stages, 1):
        folder = settings.out / stage
        if stage in redo and folder.exists():
            shutil.rmtree(folder)
        if (folder / "done.json").is_file():
            say(f"[{index}/{len(stages)}] {stage}: finished earlier, skipped ({folder}; --redo {stage} to retrain)")
            continue
        say(f"[{index}/{len(stages)}] {stage}: fit and test in {folder}")
        done = run_stage(settings, stage)
        say(f"[{index}/{len(stages)}] {stage}: {done}{'' if done == 'fused' else ' and tested'}")
    from vipr.runs.report import build_report, markdown

    result = build_report([settings.out / stage for stage in stages], settings.out, data=str(settings.root),
                          dataset=settings.name)
    print(markdown(result), end="", flush=True)
    say(f"report: {settings.out / 'report.md'} (and report.json, plots, trajectories/*.tum)")
    return settings.out


def command(args: list[str]) -> None:
    """``vipr pipeline --config FILE [--redo STAGE …]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="vipr pipeline", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="pipeline YAML, e.g. configs/quickstart.yaml")
    parser.add_argument("--redo", nargs="+", default=[], metavar="STAGE",
                        help="train these stages again although they finished")
    options = parser.parse_args(args)
    pipeline(options.config, options.redo)
