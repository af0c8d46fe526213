"""Where the test suite's CPU time goes, from a py-spy recording of the whole run.

The suite is CPU-bound on a 2-core machine (pytest-xdist keeps both cores busy), so its wall time
is its CPU time over the cores: this splits that CPU time by what the code was doing. Record the
suite with py-spy (a sampling profiler, ``pip install py-spy``, not a vipr dependency) following
every process it starts, then summarise::

    py-spy record --subprocesses --nonblocking -r 25 -f raw -o suite.spy -- python -m pytest -q
    python benchmarks/suite_cpu.py suite.spy

Each sample goes to the first category in CATEGORIES whose pattern one of its frames matches,
so the shares add up to 100 %: an import inside a training run counts as an import, a training
loop inside a LightningCLI command counts as training, and what is left of the command
(parsing, checking and instantiating the config) counts as configuration.
"""

from __future__ import annotations

import argparse
import collections
import re
from pathlib import Path

# (name, pattern over one frame), first match wins.
CATEGORIES = (
    ("imports", r"_find_and_load"),
    ("torch.export and ONNX", r"torch/export/|torch/_export/|torch/onnx/|onnxscript|onnx_ir"),
    ("report and plots", r"vipr/runs/(report|plots)\.py"),
    ("training (Lightning fit loop)", r"_fit_impl \("),
    ("testing (Lightning test loop)", r"_test_impl \("),
    ("prediction (Lightning predict loop)", r"_predict_impl \("),
    ("configuration (LightningCLI parse, check, instantiate)", r"LightningCLI|jsonargparse/"),
    ("synthetic data", r"vipr/synth/"),
    ("optical flow", r"vipr/flow/"),
)
SAMPLE = re.compile(r"^(.*) (\d+)$")
# A frame in a test module or conftest (py-spy prints the file's name, or its path under tests/).
TEST_FILE = re.compile(r" \(((?:[\w]+/)*(?:test_\w+|conftest)\.py):\d+\)$")


def summarise(path: Path, rate: float) -> tuple[float, collections.Counter, collections.Counter]:
    """Seconds of CPU in all, per category and per test module (the innermost test file in the stack)."""
    categories, modules, total = collections.Counter(), collections.Counter(), 0
    patterns = [(name, re.compile(pattern)) for name, pattern in CATEGORIES]
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            match = SAMPLE.match(line.rstrip("\n"))
            if not match:
                continue
            frames, count = match.group(1).split(";"), int(match.group(2))
            total += count
            name = next((name for name, pattern in patterns if any(pattern.search(frame) for frame in frames)),
                        "other (the tests' own code and tensors, pytest, processes' start)")
            categories[name] += count
            files = [found.group(1) for found in map(TEST_FILE.search, frames) if found]
            modules[files[-1] if files else "(no test file in the stack: servers, forked commands)"] += count
    scale = 1.0 / rate
    return total * scale, collections.Counter({k: v * scale for k, v in categories.items()}), \
        collections.Counter({k: v * scale for k, v in modules.items()})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help="py-spy's raw output (-f raw)")
    parser.add_argument("--rate", type=float, default=25.0, help="the samples per second it was recorded at (-r)")
    parser.add_argument("--modules", type=int, default=15, help="how many test modules to list")
    options = parser.parse_args()
    if not options.recording.is_file():
        parser.error(f"{options.recording}: no such file (record one as the module docstring shows)")
    total, categories, modules = summarise(options.recording, options.rate)
    if total == 0:
        parser.error(f"{options.recording}: no samples in it (expected py-spy's raw format, -f raw)")
    print(f"CPU seconds sampled: {total:.0f}")
    for name, seconds in categories.most_common():
        print(f"  {seconds:7.1f} s  {100 * seconds / total:5.1f} %  {name}")
    print(f"test modules, most CPU first ({options.modules}):")
    for name, seconds in modules.most_common(options.modules):
        print(f"  {seconds:7.1f} s  {name}")


if __name__ == "__main__":
    main()
