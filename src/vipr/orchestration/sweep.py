"""``vipr sweep``: grid searches (e.g. over β₂ of the RPR or α₃ of the PE), one run folder per point.

A sweep file names the base configs and the grid::

    # configs/sweep_beta2.yaml
    configs: [rpr_quickstart.yaml]          # --config files, relative to this file (or absolute)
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
* ``<out>/sweep.yaml`` is the sweep file as resolved (absolute config paths); ``--report``
  reads it, so a report needs only the folder.
* Every point runs with ``WANDB_RUN_GROUP`` set to the sweep's name (``name:``, or the sweep
  file's name without ``sweep_`` and ``.yaml``: ``beta2``) and ``WANDB_NAME`` to the point's name: one wandb group per sweep.

The local launcher runs the points one after another, each a ``vipr fit`` process. The slurm
launcher writes one sbatch job array, one task per point, selected by ``$SLURM_ARRAY_TASK_ID``;
SLURM sends SIGUSR1 90 s before the time limit, Lightning saves an hpc checkpoint and requeues
the task (``--requeue``), and the requeued task resumes from it.
"""

from __future__ import annotations

import argparse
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

import yaml

from vipr.core.errors import ConfigError, ViprError
from vipr.core.files import atomic_write_text

DONE = "done"
SWEEP_FILE = "sweep.yaml"
KEYS = {"name", "configs", "grid", "metric", "mode", "test", "args", "slurm"}


@dataclass(frozen=True)
class Point:
    """One grid point: its name (the run folder's) and its ``--key=value`` arguments."""

    index: int
    name: str
    values: dict
    arguments: list[str]


@dataclass
class Sweep:
    """A validated sweep file (see the module docstring for the keys)."""

    name: str
    configs: list[Path]
    grid: dict[str, list]
    metric: str
    mode: str = "min"
    test: bool = False
    args: list[str] = field(default_factory=list)
    slurm: list[str] = field(default_factory=list)

    @classmethod
    def load(cls, path: str | Path) -> "Sweep":
        """Read and check a sweep file; a problem raises ConfigError naming the file and key."""
        path = Path(path)
        try:
            content = yaml.safe_load(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"sweep file {path}: no such file") from None
        except yaml.YAMLError as error:
            raise ConfigError(f"sweep file {path}: not valid YAML ({str(error).splitlines()[0]})") from None
        if not isinstance(content, dict):
            raise ConfigError(f"sweep file {path}: expected a mapping with keys configs, grid, metric")
        unknown = sorted(set(content) - KEYS)
        if unknown:
            raise ConfigError(f"sweep file {path}: unknown key {unknown[0]!r}; expected some of {', '.join(sorted(KEYS))}")

        def problem(key: str, expected: str) -> ConfigError:
            return ConfigError(f"sweep file {path}: {key}: expected {expected}, got {content.get(key)!r}")

        for key in ("configs", "grid", "metric"):
            if key not in content:
                raise ConfigError(f"sweep file {path}: missing key {key!r}")
        configs = content["configs"]
        if isinstance(configs, str):
            configs = [configs]
        if not isinstance(configs, list) or not configs or not all(isinstance(item, str) for item in configs):
            raise problem("configs", "a non-empty list of config files")
        resolved = []
        for item in configs:
            config = Path(item).expanduser()
            config = config if config.is_absolute() else (path.parent / config)
            if not config.is_file():
                raise ConfigError(f"sweep file {path}: configs: {item!r}: no such file ({config})")
            resolved.append(config.resolve())
        grid = content["grid"]
        if not isinstance(grid, dict) or not grid:
            raise problem("grid", "a mapping of config keys to lists of values")
        for key, values in grid.items():
            if not isinstance(key, str) or not key or key.startswith("-"):
                raise ConfigError(f"sweep file {path}: grid: key {key!r}: expected a config key such as "
                                  "model.init_args.beta")
            if not isinstance(values, list) or not values:
                raise ConfigError(f"sweep file {path}: grid.{key}: expected a non-empty list of values, got {values!r}")
            if len({json.dumps(value, sort_keys=True) for value in values}) != len(values):
                raise ConfigError(f"sweep file {path}: grid.{key}: values repeat: {values!r}")
        if not isinstance(content["metric"], str) or not content["metric"]:
            raise problem("metric", "a logged metric such as val/displacement_median_m")
        mode = content.get("mode", "min")
        if mode not in ("min", "max"):
            raise problem("mode", "min or max")
        test = content.get("test", False)
        if not isinstance(test, bool):
            raise problem("test", "true or false")
        for key in ("args", "slurm"):
            value = content.get(key, [])
            if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
                raise problem(key, "a list of strings")
        name = content.get("name", path.stem.removeprefix("sweep_"))
        if not isinstance(name, str) or not name or "/" in name:
            raise problem("name", "a name without '/'")
        return cls(name=name, configs=resolved, grid=grid, metric=content["metric"], mode=mode, test=test,
                   args=list(content.get("args", [])), slurm=list(content.get("slurm", [])))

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
def run_local(sweep: Sweep, out: Path, vipr: list[str] | None = None) -> int:
    """Run the unfinished points one after another; returns the number of failed points.

    ``vipr`` is how to start the command (default: this Python's ``-m vipr``).
    """
    vipr = vipr or [sys.executable, "-m", "vipr"]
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
            code = subprocess.run([*vipr, *command[1:]], env=env).returncode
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
    sweep = Sweep.load(sweep_file)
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
def sweep(args: list[str]) -> None:
    """``vipr sweep``: parse the arguments and launch, print or report a grid search."""
    parser = argparse.ArgumentParser(prog="vipr sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", help="the sweep file (configs, grid, metric)")
    parser.add_argument("--launcher", choices=["local", "slurm"], default="local")
    parser.add_argument("--out", help="the sweep folder: one run folder per grid point")
    parser.add_argument("--submit", action="store_true", help="slurm: submit the job array with sbatch")
    parser.add_argument("--dry-run", action="store_true", help="print what would run (slurm: the script)")
    parser.add_argument("--report", metavar="DIR", help="tabulate the sweep folder DIR's validation metrics")
    options = parser.parse_args(args)
    if options.report:
        print(report(Path(options.report)))
        return
    if not options.config:
        raise ConfigError("vipr sweep: give --config SWEEP.yaml (or --report DIR)")
    sweep_spec = Sweep.load(options.config)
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
        raise ViprError(f"{failed} grid point(s) failed; rerun `vipr sweep --config {options.config} --out {out}` "
                          "to resume them")
