"""Every option of every shipped stage config and tool, with every boundary and wrong value.

    python benchmarks/option_fuzz.py --data DATASET_ROOT [--only fit|TOOL] [--start N]

Prints each case that ends in a traceback, a silent failure or an overlong error line, then the
counts (cases, exit 0, one-line errors, problems) and the time taken. The suite runs a seeded
sample of the same cases (tests/reliability/test_option_fuzz.py); this is the whole sweep. Each
case runs in its own temporary folder as the working directory.
DATASET_ROOT is a synthetic dataset, e.g. `vipr synth --out /tmp/fuzz-data --frames 40 --width 64 --height 48`.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1] / "tests" / "reliability"))
os.environ.setdefault("WANDB_MODE", "disabled")

import torch  # noqa: E402
from option_fuzz import all_cases, problem, run_case  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a synthetic dataset root")
    parser.add_argument("--only", default=None, help="fit, or a tool's name")
    parser.add_argument("--start", type=int, default=0, help="skip the first N cases")
    options = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    cases = [case for case in all_cases() if options.only in (None, case.command)][options.start:]
    started, counts = time.monotonic(), {"cases": 0, "exit 0": 0, "one-line error": 0, "problems": 0}
    with tempfile.TemporaryDirectory() as folder:
        for index, case in enumerate(cases):
            code, stderr = run_case(case, Path(folder) / str(index), options.data)
            found = problem(case, code, stderr)
            counts["cases"] += 1
            counts["problems" if found else "exit 0" if code == 0 else "one-line error"] += 1
            if found:
                print(f"[{options.start + index}] {found}\n", flush=True)
    print(f"option fuzz: {counts} in {time.monotonic() - started:.0f} s")
    return 1 if counts["problems"] else 0


if __name__ == "__main__":
    sys.exit(main())
