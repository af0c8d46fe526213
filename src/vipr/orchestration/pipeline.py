"""``vipr pipeline``: the main job, from images to the paper's Table 1.

A pipeline config is the ``--config`` of this command (``configs/quickstart.yaml``)::

    name: quickstart
    out: runs/quickstart
    dataset: datasets/quickstart.yaml      # shared by every stage (root, sizes, flow, split)
    preset: quickstart                     # vipr synth generates the dataset when it is missing
    stages: pipelines/quickstart.yaml      # the stage plan: each stage's vipr fit configs

and the stage plan (``configs/pipelines/quickstart.yaml``, :mod:`vipr.orchestration.plan`) gives each
stage, a method of the registry (:mod:`vipr.methods`), its ``configs`` (paths relative to the plan)
and optional extra ``arguments``::

    apr: {configs: [../recipes/cpu/apr.yaml]}
    pe_votes: {configs: [../recipes/cpu/pe_votes.yaml], arguments: [--trainer.max_epochs, "10"]}
    fusion_ekf: true                       # the classical EKF fusion of the apr and rpr runs (lag 1)

Every stage runs ``vipr fit`` then ``vipr test`` into its own run folder ``<out>/<stage>``, with
the pipeline's dataset section (written to ``<out>/dataset.yaml``) and, for the stages that build
on others, their checkpoints; a computed method (the EKF) runs its function on their run folders.
The stages run one at a time in plan order; ``jobs: 2`` runs two at once where their threads fit
in the machine's (:mod:`vipr.orchestration.schedule`). ``methods: [mylab.methods]`` imports
modules that register methods of one's own (docs/methods.md).
Dotted options this command does not know (``--trainer.max_epochs 2``) go to every stage. A stage
is finished when its ``done.json`` is there (written atomically after its test); a rerun skips it. A stage with a checkpoint but no
``done.json`` was interrupted: its fit resumes from ``checkpoints/last.ckpt``. ``--redo STAGE``
trains a stage (and the stages built on it) again. ``--seeds '[0, 1, 2]'`` runs the whole plan
once per training seed (into ``<out>/seed-<n>``, same data) and reports mean ± sd over seeds.
Finally ``<out>/report.json``, ``report.md``, the plots and the TUM trajectories are written
(:mod:`vipr.runs.report`).

One model per scene, as the paper trains 7-Scenes and Cambridge (``configs/7scenes.yaml``):
``scenes: [chess, fire, …]`` (or ``--data.scenes '[chess, fire]'``) runs the whole plan once per
scene into ``<out>/<scene>`` (that scene's own report there) and writes the Table 1 of all scenes
into ``<out>``: a row per scene, the ∅ total row and the pooled median over every scene's test
frames (:func:`vipr.runs.report.scene_report`).

Overrides for a whole run: ``--data.root DIR`` and ``--data.scenes`` (shorthands of
``--dataset.root`` and ``--scenes``), ``--out DIR``, ``--flow.backend NAME`` and ``--flow.weights``
(the pipeline's one flow section, shared by every stage that uses flow), and ``--overlay FILE``: a
stage config applied after each training stage's own (``configs/overlays/debug.yaml``: a smoke run).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, fields, replace
from functools import partial
from pathlib import Path
from typing import Any, Literal

import yaml
from jsonargparse.typing import Path_fr

from vipr.core.errors import ConfigError
from vipr.core.files import atomic_write_json, atomic_write_text
from vipr.data.settings import DatasetSettings
from vipr.methods import get as method_of
from vipr.methods import load as load_methods
from vipr.orchestration.plan import StagePlan, built_on, check_dependencies, read_plan
from vipr.orchestration.schedule import Job, finish_wandb_run, fit_threads, run_cli, run_jobs


def report_options(parser) -> None:
    """The report's options, shared with ``vipr report``."""
    parser.add_argument("--plot_plane", type=Literal["auto", "xy", "xz", "yz"], default="auto",
                        help="the trajectory plot's plane: auto (the two axes of largest spread) or xy, xz, yz")
    parser.add_argument("--recall", type=list[list[float]] | None, default=None,
                        help="(metres, degrees) thresholds of the recall columns (default "
                             "'[[0.05, 5], [0.25, 2], [0.5, 5], [5, 10]]')")


def declare(parser) -> None:
    """The options of ``vipr pipeline`` (a pipeline config is a ``--config`` of them)."""
    parser.add_argument("--name", type=str | None, default=None, help="the report's title (default: the config's name)")
    parser.add_argument("--out", type=str | None, default=None, help="output folder (default: runs/<name>)")
    parser.add_argument("--dataset", type=DatasetSettings, default=DatasetSettings(),
                        help="the dataset section every stage uses (a file of configs/datasets/, or --dataset.root …)")
    parser.add_argument("--preset", type=str | None, default=None,
                        help="generate the dataset with this vipr synth preset when dataset.root is missing")
    parser.add_argument("--seed", type=int, default=0, help="vipr synth's seed for the generated dataset")
    parser.add_argument("--seeds", type=list[int] | None, default=None,
                        help="training seeds: the whole pipeline once per seed (seed_everything) into "
                             "<out>/seed-<n>, on the same data, and a report of mean ± sd over seeds, "
                             "e.g. --seeds '[0, 1, 2]'")
    parser.add_argument("--stages", type=Path_fr | dict[str, Any] | None, default=None,
                        help="the stage plan: a file of configs/pipelines/, or the plan inline (vipr.orchestration.plan)")
    parser.add_argument("--methods", type=list[str], default=[],
                        help="modules of your own methods to import first (each registers its methods: "
                             "docs/methods.md), e.g. '[mylab.methods]'")
    parser.add_argument("--redo", type=list[str], default=[], help="stages to train again although they finished, "
                                                                    "e.g. --redo '[pe]'")
    parser.add_argument("--jobs", type=int, default=1,
                        help="stages that may run at once, side by side where their threads fit in the machine's "
                             "(vipr.orchestration.schedule); each trains on its usual threads, so the figures "
                             "are those of --jobs 1")
    parser.add_argument("--scenes", type=list[str] | None, default=None,
                        help="one model per scene (the paper's 7-Scenes and Cambridge protocol): the whole plan "
                             "once per scene into <out>/<scene>, and a report with a row per scene")
    report_options(parser)
    parser.add_argument("--overlay", type=Path_fr | None, default=None,
                        help="a stage config applied after each training stage's own, e.g. "
                             "configs/overlays/debug.yaml for a smoke run")
    # Whole-run shorthands: the pipeline states the data and the flow once for every stage.
    parser.add_argument("--data.root", type=str | None, default=None, help="the dataset folder (as --dataset.root)")
    parser.add_argument("--data.scenes", type=list[str] | None, default=None, help="the scenes to run (as --scenes)")
    parser.add_argument("--flow.backend", type=Literal["dis", "flownet2s", "raft_small", "raft_large"] | None,
                        default=None,
                        help="the flow backend of every stage that uses flow (dis, flownet2s, raft_small, "
                             "raft_large); its weights are reset unless --flow.weights is given")
    parser.add_argument("--flow.weights", type=str | None, default=None, help="the flow backend's weights")


@dataclass
class Pipeline:
    name: str
    out: Path
    dataset: DatasetSettings
    preset: str | None
    seed: int
    stages: dict[str, StagePlan | None]
    overrides: list[str]
    overlay: Path | None = None
    jobs: int = 1
    plane: str = "auto"
    recall: list[list[float]] | None = None

    def stage_arguments(self, stage: str) -> list[str]:
        plan = self.stages[stage]
        arguments = [argument for config in plan.configs for argument in ("--config", str(config))]
        arguments += ["--dataset", str(self.out / "dataset.yaml"), "--trainer.default_root_dir", str(self.out / stage)]
        method = method_of(stage)
        if method.checkpoints is not None:
            for source in method.built_on:
                arguments += [f"--{method.checkpoints}.init_args.{source}_checkpoint",
                              str(self.out / source / "checkpoints" / "last.ckpt")]
        if self.overlay is not None:
            # After the dataset file, so that the overlay's dataset keys (num_workers) apply too.
            arguments += ["--config", str(self.overlay)]
        return arguments + list(plan.arguments) + self.overrides


def whole_run_dataset(options) -> DatasetSettings:
    """The pipeline's dataset section with the whole-run shorthands applied (``--data.root``, ``--flow.*``)."""
    dataset = options.dataset
    if options.data.root:
        dataset = replace(dataset, root=options.data.root)
    if options.flow.backend or options.flow.weights:
        flow = dataset.flow
        if options.flow.backend and options.flow.backend != flow.backend:
            # Another backend's weights and options do not apply to this one.
            flow = replace(flow, backend=options.flow.backend, weights=None, options={})
        if options.flow.weights:
            flow = replace(flow, weights=options.flow.weights)
        dataset = replace(dataset, flow=flow)
    return dataset


def pipeline_from_options(options, overrides: list[str]) -> Path:
    """Check the parsed options and run the pipeline."""
    if options.stages is None:
        raise ConfigError("vipr pipeline: no stages (give --config with a `stages` plan, e.g. configs/quickstart.yaml)")
    load_methods(options.methods)
    planned = read_plan(options.stages)
    options.dataset = whole_run_dataset(options)
    scenes = options.data.scenes if options.data.scenes is not None else options.scenes
    if scenes is not None and (not scenes or len(set(scenes)) != len(scenes)):
        raise ConfigError(f"--scenes {scenes}: give one or more different scene names, e.g. '[chess, fire]'")
    if not options.dataset.root:
        raise ConfigError("vipr pipeline: dataset.root is not set (give a dataset section or --dataset.root DIR)")
    check_dependencies(planned)
    if options.jobs < 1:
        raise ConfigError(f"--jobs {options.jobs}: expected 1 or more stages at once")
    for stage in options.redo:
        if stage not in planned:
            raise ConfigError(f"--redo {stage}: not a stage of this pipeline (stages: {', '.join(planned)})")
    name = options.name or "pipeline"
    overlay = Path(options.overlay.absolute).resolve() if options.overlay is not None else None
    pipeline = Pipeline(name=name, out=Path(options.out or f"runs/{name}"), dataset=options.dataset,
                        preset=options.preset, seed=options.seed, stages=planned, overrides=overrides,
                        overlay=overlay, jobs=options.jobs, plane=options.plot_plane, recall=options.recall)
    if scenes is not None and options.seeds is not None:
        if len(scenes) > 1:
            raise ConfigError("--seeds with several scenes: run the seeds of one scene at a time "
                              "(--data.scenes '[chess]' --seeds '[0, 1, 2]' --out runs/7scenes-chess)")
        pipeline = replace(pipeline, dataset=replace(pipeline.dataset, scenes=scenes))
    elif scenes is not None:
        return run_scenes(pipeline, scenes, list(options.redo))
    if options.seeds is None:
        return run(pipeline, list(options.redo))
    if not options.seeds or len(set(options.seeds)) != len(options.seeds):
        raise ConfigError(f"--seeds {options.seeds}: give one or more different training seeds, e.g. '[0, 1, 2]'")
    return run_seeds(pipeline, list(options.seeds), list(options.redo))


def run_seeds(pipeline: Pipeline, seeds: list[int], redo: list[str]) -> Path:
    """The pipeline once per training seed into ``<out>/seed-<n>``, then the report over seeds."""
    from vipr.runs.report import seed_markdown, seed_report

    reports = {}
    for seed in seeds:
        print(f"[vipr pipeline] training seed {seed}", flush=True)
        seeded = replace(pipeline, out=pipeline.out / f"seed-{seed}",
                         overrides=["--seed_everything", str(seed), *pipeline.overrides])
        run(seeded, list(redo))
        reports[seed] = json.loads((seeded.out / "report.json").read_text())
    result = seed_report(reports, pipeline.out, name=pipeline.name)
    log_report(pipeline.out, result, pipeline.name)
    print(seed_markdown(result), end="", flush=True)
    print(f"[vipr pipeline] report over seeds: {pipeline.out / 'report.md'} (per seed: {pipeline.out}/seed-<n>/)",
          flush=True)
    return pipeline.out


def run_scenes(pipeline: Pipeline, scenes: list[str], redo: list[str]) -> Path:
    """The pipeline once per scene into ``<out>/<scene>`` (one model per scene, as the paper),
    then the report with a row per scene."""
    from vipr.runs.report import markdown, scene_report

    root = Path(pipeline.dataset.root)
    if root.is_dir():
        missing = [scene for scene in scenes if not (root / scene).is_dir()]
        if missing:
            present = sorted(path.name for path in root.iterdir() if path.is_dir() and not path.name.startswith("."))
            raise ConfigError(f"scenes {missing}: not folders of dataset.root {root} (it has: {', '.join(present)})")
    for index, scene in enumerate(scenes, 1):
        print(f"[vipr pipeline] scene {index}/{len(scenes)}: {scene}", flush=True)
        run(replace(pipeline, out=pipeline.out / scene, name=f"{pipeline.name} {scene}",
                    dataset=replace(pipeline.dataset, scenes=[scene])), list(redo))
    result = scene_report({scene: pipeline.out / scene for scene in scenes}, pipeline.out, name=pipeline.name,
                          recall=pipeline.recall)
    log_report(pipeline.out, result, pipeline.name)
    print(markdown(result), end="", flush=True)
    print(f"[vipr pipeline] report over scenes: {pipeline.out / 'report.md'} (per scene: {pipeline.out}/<scene>/)",
          flush=True)
    return pipeline.out


def log_report(out: Path, report: dict, name: str) -> None:
    """The report's plots and figures as a wandb run in ``<out>/wandb`` (offline unless WANDB_MODE says otherwise)."""
    from vipr.orchestration.loggers import log_report_run

    finish_wandb_run()
    folder = log_report_run(out, report, name)
    if folder is not None:
        print(f"[vipr pipeline] report logged to wandb: {folder} (upload: wandb sync {folder})", flush=True)


def compute_stage(pipeline: Pipeline, stage: str) -> str:
    """Run a computed stage (the EKF) on the run folders it is built on; returns what was done."""
    method = method_of(stage)
    compute = method.compute_function()
    compute({name: pipeline.out / name for name in method.built_on}, pipeline.out / stage,
            pipeline.dataset.identity(), **method.compute_options)
    return mark_done(pipeline.out / stage, stage, "computed")


def fit_here(folder: Path, stage: str, fit: dict) -> str:
    """Fit (or resume) and test one stage in this process (``fit``: :func:`stage_fit`'s); returns what was done."""
    run_cli(fit["arguments"], Path(fit["test_after_fit"]), fit["threads"])
    return mark_done(folder, stage, fit["done"])


def stage_fit(pipeline: Pipeline, stage: str) -> dict:
    """What :func:`vipr.orchestration.schedule.run_cli` takes for one trained stage: one command,
    `vipr fit` (resuming from last.ckpt if there is one), then as `vipr test --ckpt_path last.ckpt`
    on the same trainer and data module; and what it will have done (``trained``, ``resumed``)."""
    import torch

    arguments = pipeline.stage_arguments(stage)
    checkpoint = pipeline.out / stage / "checkpoints" / "last.ckpt"
    resume = checkpoint.is_file()
    threads = fit_threads(arguments, pipeline.stages[stage].threads, torch.get_num_threads(), pipeline.jobs)
    return {"arguments": ["fit", *arguments, *(["--ckpt_path", str(checkpoint)] if resume else [])],
            "test_after_fit": str(checkpoint), "threads": threads, "done": "resumed" if resume else "trained"}


def mark_done(folder: Path, stage: str, done: str) -> str:
    """Write the stage's ``done.json`` (a rerun skips it); returns ``done``."""
    atomic_write_json(folder / "done.json", {"stage": stage, "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
    return done


def stage_jobs(pipeline: Pipeline, stages: list[str]) -> list[Job]:
    """The stages to run as the scheduler's jobs, with the threads each trains on."""
    jobs = []
    for stage in stages:
        folder, method = pipeline.out / stage, method_of(stage)
        if method.make == "compute":
            jobs.append(Job(stage, folder, method.built_on, 0, partial(compute_stage, pipeline, stage)))
            continue
        fit = stage_fit(pipeline, stage)
        jobs.append(Job(stage, folder, method.built_on, fit["threads"], partial(fit_here, folder, stage, fit),
                        fit={key: fit[key] for key in ("arguments", "test_after_fit", "threads")},
                        finish=partial(mark_done, folder, stage, fit["done"])))
    return jobs


def dataset_yaml(dataset: DatasetSettings) -> str:
    values = asdict(dataset)
    return yaml.safe_dump({key: values[key] for key in (item.name for item in fields(DatasetSettings))}, sort_keys=False)


def run(pipeline: Pipeline, redo: list[str]) -> Path:
    """Data, every stage's fit and test, then the report."""
    redo += built_on(pipeline.stages, redo)
    started = time.monotonic()

    def say(message: str) -> None:
        print(f"[vipr pipeline {time.monotonic() - started:6.0f} s] {message}", flush=True)

    root = Path(pipeline.dataset.root)
    if not root.is_dir():
        if not pipeline.preset:
            raise ConfigError(f"dataset.root {root}: no such folder, and no preset to generate it (the released "
                              f"datasets: vipr fetch 7scenes|cambridge --out {root})")
        say(f"generating the {pipeline.preset} data in {root}")
        from vipr.data.rosbag_export import synth_bags
        from vipr.synth import synth

        (synth_bags if pipeline.dataset.format == "rosbag" else synth)(preset=pipeline.preset, out=str(root),
                                                                       seed=pipeline.seed)
    atomic_write_text(pipeline.out / "dataset.yaml", dataset_yaml(pipeline.dataset))
    stages = list(pipeline.stages)
    waiting = []
    for index, stage in enumerate(stages, 1):
        folder = pipeline.out / stage
        if stage in redo and folder.exists():
            shutil.rmtree(folder)
        if (folder / "done.json").is_file():
            say(f"[{index}/{len(stages)}] {stage}: finished earlier, skipped ({folder}; --redo '[{stage}]' to retrain)")
        else:
            waiting.append(stage)
    if waiting:
        import torch

        run_jobs(stage_jobs(pipeline, waiting), limit=pipeline.jobs, machine=torch.get_num_threads(),
                 logs=pipeline.out / "logs", say=say,
                 position=lambda stage: f"[{stages.index(stage) + 1}/{len(stages)}] {stage}")
    from vipr.runs.report import build_report, markdown

    result = build_report([pipeline.out / stage for stage in stages], pipeline.out,
                          dataset=pipeline.dataset.identity(), name=pipeline.name, plane=pipeline.plane,
                          recall=pipeline.recall)
    log_report(pipeline.out, result, pipeline.name)
    print(markdown(result), end="", flush=True)
    say(f"report: {pipeline.out / 'report.md'} (and report.json, plots, trajectories/*.tum)")
    return pipeline.out
