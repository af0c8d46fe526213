"""Option fuzzing: every option of every shipped stage config and tool, given boundary and wrong values.

The options come from the program itself: ``vipr fit --config C --print_config`` for each shipped
stage config, and each tool's parser. Every value in :data:`VALUES` is tried on an option; the
run must end with exit status 0, or with a non-zero one and one ``vipr: error:`` line, never a
traceback. A value the option allows runs a ``fast_dev_run`` (fit) or reaches the tool's first
missing input (a path under the case's folder): both are cheap.

Each case runs in its own folder as the working directory: an empty path is the working
directory, and a case must never write (or replace) anything outside its folder.

Used by tests/reliability/test_option_fuzz.py (a seeded sample per run) and by
benchmarks/option_fuzz.py (every case).
"""

from __future__ import annotations

import contextlib
import io
import os
import random
import traceback
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import yaml

from vipr.orchestration.cli import main
from vipr.orchestration.commands import STREAMING_PREDICT, TOOLS, tool_parser
from vipr.orchestration.ranges import display_key, leaves

CONFIGS = Path(__file__).parents[2] / "configs"
VALUES = ("0", "-1", "nan", "inf", "1e12", "", "[1, 2]", "{missing}")
# Options that choose where a run writes, or what it is, rather than a value of it.
NOT_FUZZED = ("trainer.default_root_dir", "trainer.logger", "trainer.callbacks", "trainer.plugins",
              "trainer.profiler", "trainer.strategy", "trainer.accelerator", "trainer.devices", "trainer.num_nodes",
              "trainer.precision", "model.class_path", "data.class_path", "dataset.cache_dir", "config")
TOOL_NAMES = ("synth", "fetch", "report", "fuse", "export", "predict", "pipeline", "sweep")
# A valid value's fast_dev_run on small frames and batches: the paper-sized configs (224² crops of
# 256-pixel frames, batches of 32) would take a minute each on a CPU. Given before the case's own
# option, so that a case of one of these keys still tries its value.
SMALL = ("--dataset.short_side", "48", "--dataset.crop", "null", "--data.batch_size", "2")


@dataclass(frozen=True)
class Case:
    command: str  # "fit" or a tool's name
    target: str  # the stage config (fit) or ""
    key: str
    value: str

    def __str__(self) -> str:
        where = f" --config {Path(self.target).name}" if self.target else ""
        return f"vipr {self.command}{where} --{self.key} {self.value!r}"


def stage_configs() -> list[Path]:
    """The shipped stage configs (the pipeline and sweep files are not `vipr fit` configs)."""
    return sorted(path for path in CONFIGS.glob("*.yaml") if "_" in path.stem)


@cache
def fit_options(config: Path) -> dict[str, object]:
    """The options of ``vipr fit --config config`` with a scalar value, as ``--print_config`` gives them."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        main(["fit", "--config", str(config), "--print_config"])
    options = {}
    for key, value in leaves(yaml.safe_load(out.getvalue())):
        shown = display_key(key)
        if isinstance(value, (bool, list, dict)) or shown.endswith("class_path") or shown.startswith(NOT_FUZZED):
            continue
        options[shown] = value
    return options


def tool_options(name: str) -> list[str]:
    """The dotted options of a tool's parser (positional and switch options left out)."""
    tool = STREAMING_PREDICT if name == "predict" else TOOLS[name]
    keys = []
    for action in tool_parser(name, tool)._actions:
        flags = [flag for flag in action.option_strings if flag.startswith("--")]
        if not flags or action.dest in ("help", "config", "print_config") or action.nargs == 0:
            continue
        if type(action).__name__ in ("ActionYesNo", "_ActionConfigLoad", "_ActionPrintConfig"):
            continue
        keys.append(flags[0][2:])
    return keys


def missing_path(folder: Path) -> Path:
    """A path that does not exist and cannot be made: its parent is a file. (vipr pipeline
    generates a missing dataset root, and a whole pipeline is no cheap case.)"""
    (folder / "not-a-folder").touch()
    return folder / "not-a-folder" / "missing"


def tool_base(name: str, folder: Path) -> list[str]:
    """Arguments that make a valid run of a tool cheap: every input it reads is missing, or tiny."""
    missing = str(missing_path(folder))
    return {
        "synth": ["--out", str(folder / "synth"), "--frames", "2", "--width", "32", "--height", "24", "--overwrite"],
        "fetch": ["7scenes", "--out", str(folder / "fetch"), "--mirror", "http://127.0.0.1:9", "--scenes", "[chess]"],
        "report": [missing, "--out", str(folder / "report")],
        "fuse": ["--apr", missing, "--rpr", missing, "--out", str(folder / "fuse")],
        "export": ["--pe_checkpoint", missing, "--out", str(folder / "export")],
        "predict": ["--images", missing, "--pe_checkpoint", missing, "--out", str(folder / "poses.tum")],
        # A missing dataset root is generated from --preset: an unknown one stops that at once.
        "pipeline": ["--config", str(CONFIGS / "quickstart.yaml"), "--dataset.root", missing,
                     "--preset", "no-such-preset", "--out", str(folder / "runs")],
        "sweep": ["--config", str(CONFIGS / "sweeps" / "beta2.yaml"), "--dry_run", "--out", str(folder / "sweep")],
    }[name]


def all_cases() -> list[Case]:
    """Every (command, option, value); an option every stage config shares is tried on the first that has it."""
    cases, seen = [], set()
    for config in stage_configs():
        for key in fit_options(config):
            if key not in seen:
                seen.add(key)
                cases += [Case("fit", str(config), key, value) for value in VALUES]
    for name in TOOL_NAMES:
        for key in tool_options(name):
            cases += [Case(name, "", key, value) for value in VALUES]
    return cases


def sample(count: int, seed: int) -> list[Case]:
    """``count`` cases drawn with ``seed``; the options are gathered from a few drawn configs and tools only."""
    chooser = random.Random(seed)
    configs = chooser.sample(stage_configs(), 2)
    pool = [Case("fit", str(config), key, value) for config in configs for key in fit_options(config)
            for value in VALUES]
    for name in chooser.sample(TOOL_NAMES, 3):
        pool += [Case(name, "", key, value) for key in tool_options(name) for value in VALUES]
    return chooser.sample(pool, min(count, len(pool)))


def arguments(case: Case, folder: Path, dataset_root: Path) -> list[str]:
    value = case.value.format(missing=missing_path(folder))
    if case.command != "fit":
        return [case.command, *tool_base(case.command, folder), f"--{case.key}", value]
    options = fit_options(Path(case.target))
    checkpoints = [argument for key in options if key.endswith("_checkpoint") and key != case.key
                   for argument in (f"--{key}", str(folder / "missing.ckpt"))]
    return ["fit", "--config", case.target, "--dataset.root", str(dataset_root),
            "--dataset.cache_dir", str(folder / "cache"), "--dataset.num_workers", "0",
            "--trainer.fast_dev_run", "true", "--trainer.logger", "false", "--trainer.enable_progress_bar", "false",
            "--trainer.default_root_dir", str(folder / "run"), *checkpoints, *SMALL, f"--{case.key}", value]


def run_case(case: Case, folder: Path, dataset_root: Path) -> tuple[int, str]:
    """``(exit status, stderr)`` of the case, run in this process with ``folder`` as the working
    directory (an exception escaping ``main``: its traceback)."""
    folder = folder.absolute()
    folder.mkdir(parents=True, exist_ok=True)
    error = io.StringIO()
    here = os.getcwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stderr(error), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(arguments(case, folder, Path(dataset_root).absolute()))
            except SystemExit as stop:  # argparse's own exit (a --help the value spelled)
                code = stop.code if isinstance(stop.code, int) else 2
            except Exception:  # noqa: BLE001 - what escapes main is what a user would see as a traceback
                code = 1
                error.write(traceback.format_exc())
    finally:
        os.chdir(here)
    return code, error.getvalue()


def problem(case: Case, code: int, stderr: str) -> str | None:
    """What is wrong with the outcome of a case (None: exit 0, or non-zero with one error line and no traceback)."""
    if "Traceback" in stderr:
        return f"{case}: a traceback\n{stderr[-3000:]}"
    if code == 0:
        return None
    lines = [line for line in stderr.strip().splitlines() if line.startswith("vipr:")]
    if not lines or not lines[-1].startswith("vipr: error:"):
        return f"{case}: exit {code} without a `vipr: error:` line\n{stderr[-2000:]}"
    if len(lines[-1]) > 600:
        return f"{case}: an error line of {len(lines[-1])} characters\n{lines[-1]}"
    return None
