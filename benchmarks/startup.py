"""Where a command's start-up goes: the imports of a fresh ``vipr`` process, and the LightningCLI's
parsing, instantiation and config dumps around a short in-process ``vipr fit``.

    python benchmarks/startup.py [--repeats 3]

Each import is timed in a fresh interpreter (``python -c "import torch"``, then torchvision, then
``lightning.pytorch``, then vipr's CLI module), so each figure includes the ones before it; then
``vipr fit --help`` as a user starts it, and as the test suite starts it (forked from a server
that has imported vipr's CLI, tests/launcher.py). Then, in this process, ``vipr fit`` of the shipped
quickstart APR and RPR configs with the debug overlay (two batches, one epoch) on a generated
64×48 dataset, ``--repeats`` times each after one warm-up, with the seconds spent in the CLI's
phases (parse, instantiate, the config dumps, the fit itself). The test suite runs hundreds of
such commands, so these seconds are much of its time. Prints the figures and writes
benchmarks/results/startup.json.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("OMP_NUM_THREADS", "1")

CONFIGS = Path(__file__).parents[1] / "configs"
RESULTS = Path(__file__).parent / "results"
IMPORTS = ("torch", "torchvision", "lightning.pytorch", "vipr.orchestration.lightning_cli")


def fresh_process_seconds(command: list[str], repeats: int) -> float:
    """The median wall time of ``command`` in a new process."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def forked_seconds(arguments: list[str], repeats: int) -> float:
    """The median wall time of ``vipr <arguments>`` forked from the test suite's server of vipr
    commands (``tests/launcher.py``), once that server has started and imported vipr's CLI."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
    import launcher

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    assert launcher.run(arguments, env=env).returncode == 0  # starts the server
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        assert launcher.run(arguments, env=env).returncode == 0
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def timed_phases(totals: collections.Counter) -> None:
    """Wrap the LightningCLI's phases (and jsonargparse's dump) so that ``totals`` sums their seconds."""
    import jsonargparse
    import lightning.pytorch.cli as lightning_cli

    def wrap(owner, name: str, label: str) -> None:
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            started = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                totals[label] += time.perf_counter() - started

        setattr(owner, name, timed)

    wrap(lightning_cli.LightningCLI, "setup_parser", "build the parser")
    wrap(lightning_cli.LightningCLI, "parse_arguments", "parse and validate")
    wrap(lightning_cli.LightningCLI, "instantiate_classes", "instantiate (model, data, trainer)")
    wrap(jsonargparse.ArgumentParser, "dump", "dump the config (hyperparameters, config.yaml)")
    wrap(lightning_cli.LightningCLI, "_run_subcommand", "run (fit: 2 batches, validation, checkpoint)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    options = parser.parse_args()

    imports = {name: fresh_process_seconds([sys.executable, "-c", f"import {name}"], options.repeats)
               for name in IMPORTS}
    imports["vipr fit --help"] = fresh_process_seconds([sys.executable, "-m", "vipr", "fit", "--help"],
                                                       options.repeats)
    for name, seconds in imports.items():
        print(f"fresh process, {name:36s} {seconds:6.2f} s", flush=True)
    forked = forked_seconds(["fit", "--help"], options.repeats)
    print(f"forked from a preloaded server (tests/launcher.py), vipr fit --help {forked:6.2f} s", flush=True)

    from vipr.orchestration.cli import main as vipr
    from vipr.synth import synth

    # Only the figures on the console: the commands' model summaries, tips and warnings go.
    warnings.filterwarnings("ignore")
    logging.getLogger("lightning").setLevel(logging.ERROR)

    totals: collections.Counter = collections.Counter()
    commands: dict[str, list[float]] = {"apr": [], "rpr": []}
    with tempfile.TemporaryDirectory(prefix="vipr-startup-") as folder:
        root = synth(preset="quickstart", out=f"{folder}/data", width=64, height=48, frames=40, progress=False,
                     workers=1)
        for run in range(options.repeats + 1):
            if run == 1:  # the first of each is a warm-up (lazy imports, the first frame cache)
                timed_phases(totals)
            for stage in commands:
                started = time.perf_counter()
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    status = vipr(["fit", "--config", str(CONFIGS / f"{stage}_quickstart.yaml"),
                                   "--config", str(CONFIGS / "overlays" / "debug.yaml"), "--dataset.root", str(root),
                                   "--trainer.default_root_dir", f"{folder}/runs/{stage}-{run}"])
                assert status == 0, f"vipr fit of {stage} exited {status}"
                if run:
                    commands[stage].append(time.perf_counter() - started)
    count = sum(len(times) for times in commands.values())
    per_command = {phase: seconds / count for phase, seconds in totals.items()}
    print(f"\nin-process vipr fit with the debug overlay, {options.repeats} each after a warm-up:")
    for stage, times in commands.items():
        print(f"  {stage}: {statistics.median(times):.2f} s a command (median)")
    print("  per command, by phase (nested: the dumps run inside instantiate and run):")
    for phase, seconds in sorted(per_command.items(), key=lambda item: -item[1]):
        print(f"    {phase:48s} {seconds:5.2f} s")
    load = os.getloadavg()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "startup.json").write_text(json.dumps({
        "date": time.strftime("%Y-%m-%d %H:%M"), "load_average": load, "fresh_process_seconds": imports,
        "forked_vipr_fit_help_seconds": forked,
        "fit_seconds_median": {stage: statistics.median(times) for stage, times in commands.items()},
        "seconds_per_command_by_phase": per_command}, indent=2) + "\n")
    print(f"\nload average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; benchmarks/results/startup.json")


if __name__ == "__main__":
    main()
