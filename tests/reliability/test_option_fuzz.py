"""A seeded sample of the option fuzz (tests/reliability/option_fuzz.py): boundary and wrong values
for the options of the shipped stage configs and the tools; each ends with exit 0 or one error line.

The sample changes from day to day; `VIPR_FUZZ_SEED=<seed>` replays one, and
`python benchmarks/option_fuzz.py --data DIR` runs every case.
"""

from __future__ import annotations

import datetime
import os

from option_fuzz import problem, run_case, sample

CASES_PER_RUN = 16


def test_a_sample_of_boundary_and_wrong_values(synthetic_root, tmp_path):
    seed = int(os.environ.get("VIPR_FUZZ_SEED", datetime.date.today().toordinal()))
    print(f"option fuzz: seed {seed} (VIPR_FUZZ_SEED={seed} replays this sample)")
    problems = []
    for index, case in enumerate(sample(CASES_PER_RUN, seed)):
        code, stderr = run_case(case, tmp_path / str(index), synthetic_root)
        found = problem(case, code, stderr)
        if found:
            problems.append(found)
    assert not problems, f"seed {seed}:\n" + "\n\n".join(problems)
