"""SIGKILL fuzz: `vipr fit` killed at random moments, many during checkpoint writes, then resumed with
`--ckpt_path last`. After every kill each checkpoint on disk loads with weights_only=True (or is absent);
every resume succeeds; the last run finishes.

Children are forked from the test process (already importing torch and Lightning), so that a kill
costs about a second; `VIPR_KILLS=200 pytest -m slow tests/reliability/test_kill_fuzz.py` runs the long
fuzz (200 kills: about 2 minutes here).
"""

from __future__ import annotations

import multiprocessing
import os
import random
import signal
import time
from pathlib import Path

import pytest
import torch
from reliability_helpers import tiny_config

from vipr.orchestration.checkpoint_io import BACKUP_SUFFIX, TEMP_STEM


def _fit(args: list[str]) -> None:
    torch.set_num_threads(1)
    from vipr.orchestration.cli import main

    os._exit(main(args))


def checkpoints_on_disk(run: Path) -> list[Path]:
    """Every checkpoint file (published, backup or hpc) under the run folder; temp files are not checkpoints."""
    return [path for path in run.rglob("*") if path.is_file()
            and (path.suffix == ".ckpt" or path.name.endswith(".ckpt" + BACKUP_SUFFIX))]


def kill_fuzz(tmp_path: Path, kills: int, seed: int) -> dict:
    run = tmp_path / "run"
    config = tiny_config(tmp_path / "tiny.yaml", run, width=256)
    # Never finished during the fuzz; the final run goes 10 steps past the last checkpoint.
    args = ["fit", "--config", str(config), "--ckpt_path", "last", "--trainer.max_steps", "1000000"]
    context = multiprocessing.get_context("fork")
    chooser = random.Random(seed)
    counts = {"kills": 0, "during_write": 0, "checkpoints_loaded": 0, "steps_before_last_run": 0}
    while counts["kills"] < kills:
        child = context.Process(target=_fit, args=(args,))
        child.start()
        folder = run / "checkpoints"
        if counts["kills"] % 3 == 2:
            # Aim at a write: kill the moment a temp file appears (or after 5 s).
            deadline = time.monotonic() + 5
            while not list(folder.glob(TEMP_STEM + "*")) and time.monotonic() < deadline and child.is_alive():
                time.sleep(0.001)
        else:
            time.sleep(chooser.uniform(0.2, 1.5))
        if not child.is_alive():
            child.join()
            raise AssertionError(f"run {counts['kills']} ended by itself with status {child.exitcode}")
        writing = bool(list(folder.glob(TEMP_STEM + "*")))
        os.kill(child.pid, signal.SIGKILL)
        child.join()
        counts["kills"] += 1
        counts["during_write"] += writing or bool(list(folder.glob(TEMP_STEM + "*")))
        for path in checkpoints_on_disk(run):
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
            assert checkpoint["vipr_stage"] == "tiny" and "state_dict" in checkpoint, path
            counts["checkpoints_loaded"] += 1
    last = run / "checkpoints" / "last.ckpt"
    if last.exists():
        counts["steps_before_last_run"] = torch.load(last, weights_only=True)["global_step"]
    target = counts["steps_before_last_run"] + 10
    child = context.Process(target=_fit, args=([*args, "--trainer.max_steps", str(target)],))
    child.start()
    child.join(timeout=300)
    assert child.exitcode == 0
    assert torch.load(last, weights_only=True)["global_step"] == target
    print(f"kill fuzz: {counts}")
    return counts


def test_twenty_kills_leave_loadable_checkpoints_and_resume(tmp_path):
    counts = kill_fuzz(tmp_path, kills=20, seed=0)
    assert counts["kills"] == 20
    assert counts["during_write"] >= 3  # the aimed kills did land inside writes
    assert counts["steps_before_last_run"] > 0  # the kills interrupted a run that was resuming


@pytest.mark.slow
@pytest.mark.skipif("VIPR_KILLS" not in os.environ, reason="set VIPR_KILLS=<number of kills> to run the long fuzz")
def test_many_kills(tmp_path):
    kills = int(os.environ["VIPR_KILLS"])
    assert kill_fuzz(tmp_path, kills=kills, seed=1)["kills"] == kills
