"""``vipr sweep``: grid searches (e.g. over β₂ of the RPR or α₃ of the PE), one run folder per point.

A sweep file is the ``--config`` of this command; it names the base configs and the grid::

    # configs/sweeps/beta2.yaml
    configs: [../rpr_quickstart.yaml]       # --config files, relative to this file (or absolute)
    grid:                                   # every combination (cartesian product) is a point
      model.init_args.beta: [1, 10, 100]
    metric: val/displacement_median_m       # what `--report` ranks by
    mode: min                               # min or max
    test: false                             # also `vipr test` each point after its fit
    args: []                                # extra arguments for every point's `vipr fit`/`vipr test`
    slurm: ["--time=04:00:00", "--gres=gpu:1"]   # extra #SBATCH options (--launcher slurm)

Conventions:

* A point's name is its grid values, ``beta=10`` (``alpha=1,beta=10`` for two keys; a key's
  last component unless two keys share it); its run folder is ``<out>/<name>``, its
  ``trainer.default_root_dir``.
* A point is **finished** when ``<out>/<name>/done`` exists. It is created only after the
  point's fit (and test, if asked) exited with status 0, so an interrupted point is not
  finished: it is run again with ``--ckpt_path last``, which resumes from its newest checkpoint
  (``checkpoints/last.ckpt``, or Lightning's ``hpc_ckpt_N.ckpt`` after SIGUSR1 and requeue on
  SLURM; see :func:`vipr.orchestration.checkpoint_io.resolve_ckpt_path`) or starts fresh when it has none.
  Finished points are skipped.
* ``<out>/sweep.yaml`` is the sweep file as resolved (absolute config paths, the command line's
  extra options in ``args``); ``--report`` reads it, so a report needs only the folder.
* Dotted options the command does not know (``--dataset.root DIR``, ``--trainer.max_epochs 3``)
  go to every point's ``vipr fit`` and ``vipr test``.
* Every point runs with ``WANDB_RUN_GROUP`` set to the sweep's name (``name:``, or the sweep
  file's name without ``sweep_`` and ``.yaml``: ``beta2``) and ``WANDB_NAME`` to the point's name: one wandb group per sweep.

The local launcher runs the points one after another, each a ``vipr fit`` process forked from
the sweep's (:func:`run_forked`). The slurm
launcher writes one sbatch job array, one task per point, selected by ``$SLURM_ARRAY_TASK_ID``;
SLURM sends SIGUSR1 90 s before the time limit, Lightning saves an hpc checkpoint and requeues
the task (``--requeue``), and the requeued task resumes from it.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml
from jsonargparse import ActionYesNo
from jsonargparse.typing import Path_fr

from vipr.core.errors import ConfigError, ViprError
from vipr.core.files import atomic_write_text

DONE = "done"
SWEEP_FILE = "sweep.yaml"


@dataclass(frozen=True)
class Point:
    """One grid point: its name (the run folder's) and its ``--key=value`` arguments."""

    index: int
    name: str
    values: dict
    arguments: list[str]


@dataclass
class Sweep:
    """A sweep (see the module docstring for the keys)."""

    name: str
    configs: list[Path]
    grid: dict[str, list]
    metric: str
    mode: str = "min"
    test: bool = False
    args: list[str] = field(default_factory=list)
    slurm: list[str] = field(default_factory=list)

    @classmethod
    def from_options(cls, options, source: str) -> "Sweep":
        """A checked sweep from parsed options; ``source`` (the sweep file) names it in errors."""
        if not options.configs:
            raise ConfigError(f"sweep {source}: configs: expected a non-empty list of config files")
        if not options.grid:
            raise ConfigError(f"sweep {source}: grid: expected a mapping of config keys to lists of values")
        for key, values in options.grid.items():
            if not key or key.startswith("-"):
                raise ConfigError(f"sweep {source}: grid: key {key!r}: expected a config key such as model.init_args.beta")
            if not isinstance(values, list) or not values:
                raise ConfigError(f"sweep {source}: grid.{key}: expected a non-empty list of values, got {values!r}")
            if len({json.dumps(value, sort_keys=True) for value in values}) != len(values):
                raise ConfigError(f"sweep {source}: grid.{key}: values repeat: {values!r}")
        if not options.metric:
            raise ConfigError(f"sweep {source}: metric: expected a logged metric such as val/displacement_median_m")
        name = options.name or Path(source).stem.removeprefix("sweep_")
        if "/" in name:
            raise ConfigError(f"sweep {source}: name: expected a name without '/', got {name!r}")
        return cls(name=name, configs=[Path(config.absolute).resolve() for config in options.configs], grid=dict(options.grid),
                   metric=options.metric, mode=options.mode, test=options.test, args=list(options.args),
                   slurm=list(options.slurm))

    def to_yaml(self) -> str:
        return yaml.safe_dump({"name": self.name, "configs": [str(config) for config in self.configs],
                               "grid": self.grid, "metric": self.metric, "mode": self.mode, "test": self.test,
                               "args": self.args, "slurm": self.slurm}, sort_keys=False)

    def points(self) -> list[Point]:
        """Every combination of the grid's values, the first key varying slowest."""
        keys = list(self.grid)
        short = [key.rsplit(".", 1)[-1] for key in keys]
        labels = short if len(set(short)) == len(short) else keys
        points = []
        for index, values in enumerate(itertools.product(*self.grid.values())):
            name = ",".join(f"{label}={format_value(value)}" for label, value in zip(labels, values))
            arguments = [f"--{key}={format_value(value)}" for key, value in zip(keys, values)]
            points.append(Point(index, name.replace("/", "_"), dict(zip(keys, values)), arguments))
        return points

    def arguments(self, point: Point, run: str | Path) -> list[str]:
        """The configs, the sweep's args, the point's values and its run folder."""
        configs = [argument for config in self.configs for argument in ("--config", str(config))]
        return [*configs, *self.args, *point.arguments, f"--trainer.default_root_dir={run}"]

    def fit_command(self, point: Point, run: Path) -> list[str]:
        """``vipr fit`` of a point; resumes from its newest checkpoint if it has one."""
        return ["vipr", "fit", *self.arguments(point, run), "--ckpt_path=last"]

    def test_command(self, point: Point, run: Path) -> list[str]:
        return ["vipr", "test", *self.arguments(point, run), f"--ckpt_path={run / 'checkpoints' / 'last.ckpt'}"]


def declare_sweep_file(parser) -> None:
    """The keys of a sweep file (options of ``vipr sweep``)."""
    parser.add_argument("--name", type=str | None, default=None,
                        help="the sweep's name (wandb group); default: the sweep file's name")
    parser.add_argument("--configs", type=list[Path_fr], default=[],
                        help="the points' --config files, relative to the sweep file")
    parser.add_argument("--grid", type=dict[str, list], default={},
                        help="config keys and their values; every combination is a point")
    parser.add_argument("--metric", type=str, default="", help="what --report ranks by, e.g. val/displacement_median_m")
    parser.add_argument("--mode", type=Literal["min", "max"], default="min", help="min or max of the metric is best")
    parser.add_argument("--test", action=ActionYesNo, default=False, help="also `vipr test` each point after its fit")
    parser.add_argument("--args", type=list[str], default=[], help="extra arguments of every point's fit and test")
    parser.add_argument("--slurm", type=list[str], default=[], help="extra #SBATCH options (--launcher slurm)")


def declare(parser) -> None:
    """The options of ``vipr sweep``: a sweep file's keys, and how to run it."""
    declare_sweep_file(parser)
    parser.add_argument("--launcher", type=Literal["local", "slurm"], default="local",
                        help="local: the points one after another; slurm: one sbatch job array")
    parser.add_argument("--out", type=str | None, default=None, help="the sweep folder: one run folder per point "
                                                                     "(default: runs/sweep-<name>)")
    parser.add_argument("--submit", action=ActionYesNo, default=False, help="slurm: submit the job array with sbatch")
    parser.add_argument("--dry_run", action=ActionYesNo, default=False, help="print what would run (slurm: the script)")
    parser.add_argument("--report", type=str | None, default=None,
                        help="tabulate the validation metrics of the sweep folder REPORT and stop")


def load_sweep(path: Path) -> Sweep:
    """A sweep file (e.g. a sweep folder's resolved sweep.yaml), parsed as ``vipr sweep --config`` parses it."""
    from vipr.orchestration.parsing import tool_parser

    if not path.is_file():
        raise ConfigError(f"sweep file {path}: no such file")
    parser = tool_parser("vipr sweep", "a sweep file")
    declare_sweep_file(parser)
    return Sweep.from_options(parser.instantiate_classes(parser.parse_args(["--config", str(path)])), str(path))


def format_value(value) -> str:
    """A grid value as the command line and the folder name write it: ``10``, ``0.5``, ``[1, 2]``."""
    if isinstance(value, str):
        return value
    return json.dumps(value)


def point_environment(sweep: Sweep, point: Point) -> dict[str, str]:
    """wandb's own variables: one group per sweep, the point's name as the run's."""
    return {"WANDB_RUN_GROUP": sweep.name, "WANDB_NAME": point.name}


def write_sweep_file(sweep: Sweep, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / SWEEP_FILE, sweep.to_yaml())


# -- local -----------------------------------------------------------------------------------
def run_forked(arguments: list[str], env: dict[str, str]) -> int:
    """``vipr <arguments>`` in a child process forked from this one, with the environment ``env``;
    its exit status (negative: the signal that ended it), as :func:`subprocess.run` gives it.

    A point is a process of its own, so a crash or a leak ends with it, but it starts with this
    process's imports (torch, Lightning) instead of a fresh interpreter's; on a small machine
    those took longer than a short point's training."""
    import multiprocessing

    process = multiprocessing.get_context("fork").Process(target=_point, args=(arguments, env))
    process.start()
    process.join()
    return process.exitcode


def _point(arguments: list[str], env: dict[str, str]) -> None:
    os.environ.clear()
    os.environ.update(env)
    # As `python -m vipr <arguments>` runs (the command a fresh interpreter was given before):
    # __main__ and sys.argv are the module's, from which Lightning's DDP launcher starts the
    # other ranks. Its SystemExit carries the status.
    import runpy

    sys.argv = ["-m", *arguments]
    try:
        runpy.run_module("vipr", run_name="__main__", alter_sys=True)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()


def run_local(sweep: Sweep, out: Path, vipr: list[str] | None = None) -> int:
    """Run the unfinished points one after another; returns the number of failed points.

    ``vipr`` is how to start the command (default: :func:`run_forked`, forked from this process;
    ``[sys.executable, "-m", "vipr"]`` would start a fresh interpreter for each).
    """
    write_sweep_file(sweep, out)
    failed = 0
    points = sweep.points()
    for point in points:
        run = out / point.name
        if (run / DONE).exists():
            print(f"[{point.index + 1}/{len(points)}] {point.name}: finished, skipped", flush=True)
            continue
        # Without a checkpoint, --ckpt_path last would only make Lightning warn.
        resume = run.is_dir() and any(run.rglob("*.ckpt"))
        print(f"[{point.index + 1}/{len(points)}] {point.name}: {'resuming' if resume else 'fit'}", flush=True)
        env = {**os.environ, **point_environment(sweep, point)}
        started = time.monotonic()
        fit = sweep.fit_command(point, run)
        if not resume:
            fit.remove("--ckpt_path=last")
        commands = [fit]
        if sweep.test:
            commands.append(sweep.test_command(point, run))
        for command in commands:
            code = (run_forked(command[1:], env) if vipr is None
                    else subprocess.run([*vipr, *command[1:]], env=env).returncode)
            if code != 0:
                print(f"{point.name}: `{shlex.join(command[:2])}` exited with status {code}; "
                      f"run the sweep again to resume it", file=sys.stderr, flush=True)
                failed += 1
                break
        else:
            atomic_write_text(run / DONE, f"{time.monotonic() - started:.1f} s\n")
    return failed


# -- slurm -----------------------------------------------------------------------------------
def sbatch_script(sweep: Sweep, out: Path) -> str:
    """One sbatch job array, one task per grid point (see the module docstring)."""
    out = out.resolve()
    points = sweep.points()
    lines = [
        "#!/bin/bash",
        f"# vipr sweep {sweep.name}: {len(points)} grid points, one array task each.",
        f"#SBATCH --job-name=vipr-{sweep.name}",
        f"#SBATCH --array=0-{len(points) - 1}",
        # Lightning saves hpc_ckpt_N.ckpt on SIGUSR1 and requeues the task with scontrol.
        "#SBATCH --signal=SIGUSR1@90",
        "#SBATCH --requeue",
        f"#SBATCH --output={out}/slurm-%A_%a.out",
        # Relative paths in the configs (data.root) mean what they meant where the sweep was made.
        f"#SBATCH --chdir={Path.cwd()}",
        "#SBATCH --open-mode=append",
        *(f"#SBATCH {option}" for option in sweep.slurm),
        "set -euo pipefail",
        "",
        f"out={shlex.quote(str(out))}",
        'case "${SLURM_ARRAY_TASK_ID:?not an array task}" in',
    ]
    for point in points:
        lines.append(f"  {point.index}) name={shlex.quote(point.name)}; "
                     f"point=({' '.join(shlex.quote(argument) for argument in point.arguments)}) ;;")
    lines += [
        '  *) echo "vipr sweep: no grid point $SLURM_ARRAY_TASK_ID (0-' + str(len(points) - 1) + ')" >&2; exit 2 ;;',
        "esac",
        'run="$out/$name"',
        'if [ -e "$run/done" ]; then echo "$name: finished"; exit 0; fi',
        'mkdir -p "$run"',
        f"export WANDB_RUN_GROUP={shlex.quote(sweep.name)} WANDB_NAME=\"$name\"",
    ]
    configs = " ".join(f"--config {shlex.quote(str(config))}" for config in sweep.configs)
    args = " ".join(shlex.quote(argument) for argument in sweep.args)
    common = f'{configs} {args} "${{point[@]}}" --trainer.default_root_dir "$run"'.replace("  ", " ")
    # "last": the newest of hpc_ckpt_N.ckpt (SIGUSR1, requeue) and last.ckpt; none: a fresh start.
    lines.append(f'srun vipr fit {common} --ckpt_path last')
    if sweep.test:
        lines.append(f'srun vipr test {common} --ckpt_path "$run/checkpoints/last.ckpt"')
    lines += ['touch "$run/done"', ""]
    return "\n".join(lines)


def write_slurm(sweep: Sweep, out: Path, submit: bool) -> Path:
    write_sweep_file(sweep, out)
    path = out / "sweep.sbatch"
    atomic_write_text(path, sbatch_script(sweep, out))
    print(f"wrote {path} ({len(sweep.points())} array tasks)")
    if submit:
        if shutil.which("sbatch") is None:
            raise ConfigError("--submit: sbatch is not on PATH (run on a SLURM login node, or submit "
                              f"{path} yourself)")
        subprocess.run(["sbatch", str(path)], check=True)
    return path


# -- report ----------------------------------------------------------------------------------
def last_metrics(run: Path) -> dict[str, float]:
    """The last logged value of every ``val/*`` metric of the run's fits (CSV logs, newest version wins)."""
    metrics: dict[str, float] = {}
    versions = sorted((run / "logs" / "fit").glob("version_*/metrics.csv"),
                      key=lambda path: int(path.parent.name.split("_")[-1]))
    for path in versions:
        with open(path, newline="") as file:
            for row in csv.DictReader(file):
                for key, value in row.items():
                    if key and key.startswith("val/") and value not in ("", None):
                        metrics[key] = float(value)
    return metrics


def report(out: Path) -> str:
    """A table of every point's last validation metrics, the best by the sweep's metric marked ``*``."""
    sweep_file = out / SWEEP_FILE
    if not sweep_file.is_file():
        raise ConfigError(f"--report {out}: no {SWEEP_FILE} there (not a sweep folder; launch one with --out {out})")
    sweep = load_sweep(sweep_file)
    rows = []
    for point in sweep.points():
        run = out / point.name
        status = "finished" if (run / DONE).exists() else ("started" if run.exists() else "not run")
        rows.append((point, status, last_metrics(run)))
    columns = sorted({key for _, _, metrics in rows for key in metrics}, key=lambda key: (key != sweep.metric, key))
    scored = [(metrics[sweep.metric], point.index) for point, _, metrics in rows if sweep.metric in metrics]
    best = (min(scored) if sweep.mode == "min" else max(scored))[1] if scored else None
    header = ["", "point", "status", *columns]
    table = [header]
    for point, status, metrics in rows:
        table.append(["*" if point.index == best else "", point.name, status,
                      *(f"{metrics[key]:.4g}" if key in metrics else "-" for key in columns)])
    widths = [max(len(row[column]) for row in table) for column in range(len(header))]
    lines = [f"sweep {sweep.name}: {len(rows)} points, best by {sweep.metric} ({sweep.mode}) marked *"]
    lines += ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in table]
    if best is None:
        lines.append(f"no point has logged {sweep.metric} yet")
    return "\n".join(lines)


# -- command ---------------------------------------------------------------------------------
def sweep_from_options(options, overrides: list[str]) -> None:
    """``vipr sweep``: launch, print or report a grid search."""
    if options.report:
        print(report(Path(options.report)))
        return
    source = str(options.config[0]) if getattr(options, "config", None) else "(command line)"
    sweep_spec = Sweep.from_options(options, source)
    sweep_spec.args += overrides
    out = Path(options.out or Path("runs") / f"sweep-{sweep_spec.name}")
    if options.dry_run:
        if options.launcher == "slurm":
            print(sbatch_script(sweep_spec, out), end="")
        else:
            for point in sweep_spec.points():
                print(shlex.join(sweep_spec.fit_command(point, out / point.name)))
        return
    if options.launcher == "slurm":
        write_slurm(sweep_spec, out, options.submit)
        return
    started = time.monotonic()
    failed = run_local(sweep_spec, out)
    print(f"sweep {sweep_spec.name}: {time.monotonic() - started:.0f} s")
    print(report(out))
    if failed:
        raise ViprError(f"{failed} grid point(s) failed; run the same vipr sweep command again to resume them")
