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


def _published(folder: Path) -> tuple[int, int] | None:
    """Which ``last.ckpt`` is published (inode and mtime; None while there is none): a save replaces it."""
    try:
        stat = (folder / "last.ckpt").stat()
    except FileNotFoundError:
        return None
    return stat.st_ino, stat.st_mtime_ns


def _fresh_temps(folder: Path, since: float) -> list[Path]:
    """Temp files a writer started after ``since`` (older ones are leftovers of earlier kills)."""
    found = []
    for path in folder.glob(TEMP_STEM + "*"):
        try:
            if path.stat().st_mtime >= since - 1:
                found.append(path)
        except FileNotFoundError:  # published or removed meanwhile
            pass
    return found


def kill_fuzz(tmp_path: Path, kills: int, seed: int) -> dict:
    run = tmp_path / "run"
    config = tiny_config(tmp_path / "tiny.yaml", run, width=256)
    # Never finished during the fuzz; the final run goes 10 steps past the last checkpoint.
    args = ["fit", "--config", str(config), "--ckpt_path", "last", "--trainer.max_steps", "1000000"]
    context = multiprocessing.get_context("fork")
    chooser = random.Random(seed)
    counts = {"kills": 0, "during_write": 0, "checkpoints_loaded": 0, "steps_before_last_run": 0}
    folder = run / "checkpoints"
    while counts["kills"] < kills:
        started = time.time()
        published = _published(folder)
        child = context.Process(target=_fit, args=(args,))
        child.start()
        kind = counts["kills"] % 3
        if kind == 0:
            # Let the run get somewhere whatever the machine's load: wait for its next published
            # checkpoint (or 60 s), then kill at a random moment shortly after.
            deadline = time.monotonic() + 60
            while _published(folder) == published and time.monotonic() < deadline and child.is_alive():
                time.sleep(0.005)
            time.sleep(chooser.uniform(0.0, 0.3))
        elif kind == 1:
            time.sleep(chooser.uniform(0.2, 1.5))  # anywhere: start-up, training or a write
        else:
            # Aim at a write: kill the moment this run's temp file appears (or after 60 s).
            deadline = time.monotonic() + 60
            while not _fresh_temps(folder, started) and time.monotonic() < deadline and child.is_alive():
                time.sleep(0.001)
        if not child.is_alive():
            child.join()
            raise AssertionError(f"run {counts['kills']} ended by itself with status {child.exitcode}")
        writing = bool(_fresh_temps(folder, started))
        os.kill(child.pid, signal.SIGKILL)
        child.join()
        counts["kills"] += 1
        counts["during_write"] += writing or bool(_fresh_temps(folder, started))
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
