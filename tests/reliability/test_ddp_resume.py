"""A DDP fit (two CPU ranks, gloo) stopped mid-epoch by SIGTERM to all its processes resumes exactly.

The run is configs/rpr_quickstart.yaml as shipped (only the data root, run folder, epoch count
and ``--trainer.strategy ddp --trainer.devices 2 --trainer.accelerator cpu`` differ), started
as ``python -m vipr fit`` in its own process group (forked from the tests' server of vipr
commands, tests/launcher.py); Lightning's launcher starts rank 1 as its child, a fresh
process. As SLURM does at a preemption or time limit, the test sends SIGTERM to every process of
that group (both ranks and their DataLoader workers) while both ranks are held (``RankPause``)
after the first step of epoch 1, then runs the same command with ``--ckpt_path last``. Each
rank's per-step losses (``RankSteps``) and the final weights must be those of one uninterrupted
run. A second test signals rank 0 alone (``kill`` of the launcher): both ranks must stop after
the same step. The uninterrupted reference, the resumed run and the test of a signal before the
first step start their two ranks as srun or torchrun does instead (each rank a process of its
own, Lightning starting none), so both ways of starting ranks are covered, and the equal losses
show that the way changes nothing in the training. The callbacks live here and reach the ``vipr`` processes by ``class_path``
(``test_ddp_resume.RankSteps``): the tests' folder is on their PYTHONPATH.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import launcher
import pytest
import torch
import yaml
from lightning.pytorch import Callback
from reliability_helpers import CONFIGS, subprocess_env, weights

EPOCHS = 3
# Held after this (epoch, batch): the first step of epoch 1, of at least two per rank an epoch.
STOP_AT = (1, 0)


class RankSteps(Callback):
    """Appends ``{"step", "epoch", "batch", "loss"}`` per training batch to ``<folder>/steps-<rank>.jsonl``."""

    def __init__(self, folder: str):
        self.folder = folder

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        record = {"step": trainer.global_step, "epoch": trainer.current_epoch, "batch": batch_idx,
                  "loss": float(loss)}
        with open(Path(self.folder) / f"steps-{trainer.global_rank}.jsonl", "a") as handle:
            handle.write(json.dumps(record) + "\n")


class RankPause(Callback):
    """At the end of training batch ``batch`` of epoch ``epoch``: each rank writes its pid to
    ``<folder>/ready-<rank>``, then waits (≤ 120 s) until ``<folder>/go`` exists.

    Both ranks wait at the same point, so that the test's SIGTERM lands there on each; the
    ranks then go on as they would have. (reliability_helpers.PauseAt holds one process: under
    DDP the other rank would run on into the next step and wait there in its collectives.)
    """

    def __init__(self, folder: str, epoch: int, batch: int):
        self.folder, self.epoch, self.batch = Path(folder), epoch, batch

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if (trainer.current_epoch, batch_idx) != (self.epoch, self.batch):
            return
        (self.folder / f"ready-{trainer.global_rank}").write_text(str(os.getpid()))
        deadline = time.monotonic() + 120
        while not (self.folder / "go").exists() and time.monotonic() < deadline:
            time.sleep(0.02)


class SanityPause(Callback):
    """At the start of the sanity check, before any training step: each rank writes its pid to
    ``<folder>/ready-<rank>``, then waits (≤ 120 s) until ``<folder>/go`` exists."""

    def __init__(self, folder: str):
        self.folder = Path(folder)

    def on_sanity_check_start(self, trainer, pl_module):
        (self.folder / f"ready-{trainer.global_rank}").write_text(str(os.getpid()))
        deadline = time.monotonic() + 120
        while not (self.folder / "go").exists() and time.monotonic() < deadline:
            time.sleep(0.02)


def overlay(path: Path, *callbacks: tuple[str, dict]) -> Path:
    entries = [{"class_path": f"test_ddp_resume.{name}", "init_args": args} for name, args in callbacks]
    path.write_text(yaml.safe_dump({"trainer": {"callbacks": entries}}))
    return path


def fit_command(root: Path, run: Path, cache: Path, *extra: str) -> list[str]:
    """`vipr fit` of the shipped RPR quickstart config under DDP on two CPU ranks (the arguments)."""
    return ["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"),
            "--dataset.root", str(root), "--dataset.cache_dir", str(cache), "--trainer.default_root_dir", str(run),
            "--trainer.max_epochs", str(EPOCHS), "--trainer.enable_progress_bar", "false",
            "--trainer.strategy", "ddp", "--trainer.devices", "2", "--trainer.accelerator", "cpu", *extra]


def start(arguments: list[str], log: Path) -> launcher.Command:
    """Start ``python -m vipr <arguments>`` in its own process group (as a job step's processes are:
    the test signals the whole group), its stderr and rank 1's (inherited) into the file ``log``."""
    return launcher.start(arguments, env=subprocess_env(), stderr=log, new_session=True)


def finish(process: launcher.Command, log: Path, timeout: float = 240) -> str:
    """Wait until rank 0 (the launcher) and every other process of its group have ended; the log."""
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        raise AssertionError(f"rank 0 still running after {timeout} s (ranks deadlocked?):\n"
                             f"{log.read_text()[-3000:]}") from None
    deadline = time.monotonic() + 30
    while group_members(process.pid):
        if time.monotonic() > deadline:
            os.killpg(process.pid, signal.SIGKILL)
            raise AssertionError(f"a rank outlived rank 0 by 30 s (deadlocked?):\n{log.read_text()[-3000:]}")
        time.sleep(0.05)
    return log.read_text()


def start_ranks(arguments: list[str], log: Path) -> list[launcher.Command]:
    """Start both ranks of ``python -m vipr <arguments>`` as srun or torchrun would, each a process of
    its own (:func:`launcher.start_ranks`), their stderr into the file ``log``."""
    if not log.exists():
        log.write_text("")
    return launcher.start_ranks(arguments, 2, subprocess_env(), stderr=log, new_session=True)


def finish_ranks(ranks: list[launcher.Command], log: Path, timeout: float = 240) -> str:
    """Wait until every rank has ended (killing them all if one outlives ``timeout``); the log."""
    try:
        for process in ranks:
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                raise AssertionError(f"a rank still running after {timeout} s (deadlocked?):\n"
                                     f"{log.read_text()[-3000:]}") from None
    finally:
        launcher.end_all(ranks)
    return log.read_text()


def wait_until_paused(process: launcher.Command, ready: list[Path], log: Path, timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while not all(path.exists() for path in ready):
        if process.poll() is not None:
            raise AssertionError(f"ended (status {process.returncode}) before both ranks paused:\n"
                                 f"{log.read_text()[-3000:]}")
        if time.monotonic() > deadline:
            os.killpg(process.pid, signal.SIGKILL)
            raise AssertionError(f"timed out waiting for both ranks to pause:\n{log.read_text()[-3000:]}")
        time.sleep(0.05)


def group_members(group: int) -> list[int]:
    """The live processes (not zombies) of process group ``group``, from /proc."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, _, process_group = stat.read_text().rsplit(")", 1)[1].split()[:3]
        except OSError:  # ended meanwhile
            continue
        if int(process_group) == group and state != "Z":
            members.append(int(stat.parent.name))
    return members


def records(folder: Path) -> dict[int, list[dict]]:
    """``{rank: its RankSteps records}``."""
    return {rank: [json.loads(line) for line in (folder / f"steps-{rank}.jsonl").read_text().splitlines()]
            for rank in (0, 1)}


@pytest.fixture(scope="module")
def reference(synthetic_root, tmp_path_factory):
    """An uninterrupted DDP fit: per-rank step records, final weights, and its (filled) flow cache.

    Its two ranks start as torchrun starts them, both forked from the tests' server
    (:func:`launcher.start_ranks`), where the interrupted runs use Lightning's launcher: the
    comparisons then also show that how the ranks were started changes nothing in the training."""
    folder = tmp_path_factory.mktemp("ddp-reference")
    cache, log = folder / "cache", folder / "stderr.txt"
    ranks = start_ranks(fit_command(synthetic_root, folder / "run", cache, "--config", str(overlay(
        folder / "steps.yaml", ("RankSteps", {"folder": str(folder)})))), log)
    stderr = finish_ranks(ranks, log)
    assert [process.returncode for process in ranks] == [0, 0], stderr[-3000:]
    return records(folder), weights(folder / "run" / "checkpoints" / "last.ckpt"), cache


def interrupt(root: Path, run: Path, cache: Path, folder: Path, send) -> str:
    """A DDP fit into ``run`` recording steps in ``folder``, held after STOP_AT, where ``send(rank 0's
    pid)`` signals it; waits until every process has ended and returns the stderr."""
    folder.mkdir()
    log = folder / "stderr.txt"
    process = start(fit_command(root, run, cache, "--config", str(overlay(
        folder / "callbacks.yaml", ("RankSteps", {"folder": str(folder)}),
        ("RankPause", {"folder": str(folder), "epoch": STOP_AT[0], "batch": STOP_AT[1]})))), log)
    ready = [folder / f"ready-{rank}" for rank in (0, 1)]
    wait_until_paused(process, ready, log)
    assert int(ready[0].read_text()) == process.pid  # rank 0 is the launcher
    send(process.pid)
    (folder / "go").touch()
    stderr = finish(process, log)
    assert process.returncode == 128 + signal.SIGTERM, stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    return stderr


def check_stopped_mid_epoch(run: Path, folder: Path, steps: dict[int, list[dict]]) -> int:
    """The checkpoint is of epoch 1 after its first step (not an epoch end), and every rank had
    trained as in the reference until then; returns its global step."""
    per_epoch = sum(record["epoch"] == 0 for record in steps[0])
    assert per_epoch >= 2 and steps[0][-1]["step"] == EPOCHS * per_epoch
    checkpoint = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    # Written in on_train_batch_end, before Lightning counts the batch as completed.
    progress = checkpoint["loops"]["fit_loop"]["epoch_loop.batch_progress"]
    assert (checkpoint["epoch"], progress["current"]["processed"]) == (STOP_AT[0], STOP_AT[1] + 1)
    assert not progress["is_last_batch"]
    assert checkpoint["global_step"] == per_epoch + 1 and checkpoint["global_step"] % per_epoch != 0
    before = records(folder)
    for rank in (0, 1):
        assert before[rank] == [record for record in steps[rank] if record["step"] <= checkpoint["global_step"]]
    return checkpoint["global_step"]


@pytest.mark.slow
def test_ddp_fit_stopped_mid_epoch_by_sigterm_to_all_ranks_resumes_with_the_same_losses(synthetic_root, tmp_path,
                                                                                        reference):
    steps, final, cache = reference
    run = tmp_path / "run"
    # SLURM signals every process of the job step: both ranks and their DataLoader workers.
    stderr = interrupt(synthetic_root, run, cache, tmp_path / "interrupted",
                       lambda launcher: os.killpg(launcher, signal.SIGTERM))
    assert "vipr: stopped by SIGTERM" in stderr
    stopped = check_stopped_mid_epoch(run, tmp_path / "interrupted", steps)

    # The job's next start resumes, its ranks started as srun starts them (each a process of its own).
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    ranks = start_ranks(fit_command(synthetic_root, run, cache, "--config", str(overlay(
        resumed / "callbacks.yaml", ("RankSteps", {"folder": str(resumed)}))), "--ckpt_path", "last"),
        resumed / "stderr.txt")
    stderr = finish_ranks(ranks, resumed / "stderr.txt")
    assert [process.returncode for process in ranks] == [0, 0], stderr[-3000:]
    after = records(resumed)
    for rank in (0, 1):
        assert after[rank] == [record for record in steps[rank] if record["step"] > stopped]
    different = [name for name, value in weights(run / "checkpoints" / "last.ckpt").items()
                 if not torch.equal(value, final[name])]
    assert different == []


@pytest.mark.slow
def test_sigterm_to_rank_0_alone_stops_both_ranks_after_the_same_step(synthetic_root, tmp_path, reference):
    # `kill` of the launcher, `timeout` or a container stop signal rank 0 only: rank 1 stops
    # with it, in the same step, by the ranks' common decision (vipr.callbacks.ResumeCheckpoint).
    steps, _, cache = reference
    run = tmp_path / "run"
    stderr = interrupt(synthetic_root, run, cache, tmp_path / "interrupted",
                       lambda launcher: os.kill(launcher, signal.SIGTERM))
    stopped = check_stopped_mid_epoch(run, tmp_path / "interrupted", steps)
    # Both ranks print it (rank 1 shares rank 0's stderr).
    assert stderr.count(f"vipr: stopped by SIGTERM at epoch {STOP_AT[0]}, step {stopped}") == 2, stderr[-3000:]


@pytest.mark.slow
def test_sigterm_before_the_first_step_goes_through_our_handler(synthetic_root, tmp_path, reference):
    # A preemption during the set-up's sanity check: both ranks note it (no collective inside a
    # signal handler, no deadlock), take the first step together, save it and stop.
    # Its ranks started as srun starts them, each a process of its own, and each signalled, as
    # SLURM signals every task of the step.
    _, _, cache = reference
    run, folder = tmp_path / "run", tmp_path / "early"
    folder.mkdir()
    log = folder / "stderr.txt"
    ranks = start_ranks(fit_command(synthetic_root, run, cache, "--config", str(overlay(
        folder / "callbacks.yaml", ("SanityPause", {"folder": str(folder)})))), log)
    for rank, process in enumerate(ranks):
        wait_until_paused(process, [folder / f"ready-{rank}"], log)
    for process in ranks:
        process.send_signal(signal.SIGTERM)
    (folder / "go").touch()
    stderr = finish_ranks(ranks, log)
    assert [process.returncode for process in ranks] == [128 + signal.SIGTERM] * 2, stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    assert stderr.count("vipr: stopped by SIGTERM at epoch 0, step 1") == 2, stderr[-3000:]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 1
