"""SLURM requeue on this machine: fake SLURM variables, a fake `scontrol` on PATH, a real SIGUSR1 to a real
`vipr fit` process, then SIGKILL (as SLURM ends the job) and the requeued run resuming mid-epoch."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from types import SimpleNamespace

import launcher
import pytest
import torch
from reliability_helpers import apr_args, callbacks_overlay, read_steps, rpr_args, subprocess_env, weights

from vipr.orchestration.checkpoint_io import resolve_ckpt_path
from vipr.orchestration.cli import main
from vipr.core.errors import ConfigError

SLURM = {"SLURM_NTASKS": "1", "SLURM_JOB_NAME": "vipr-test", "SLURM_JOB_ID": "4242", "SLURM_PROCID": "0",
         "SLURM_LOCALID": "0", "SLURM_NODEID": "0"}


def fake_scontrol(folder: Path) -> tuple[Path, Path]:
    """A `scontrol` that records its arguments; returns (its folder, the record file)."""
    folder.mkdir()
    record = folder / "calls.txt"
    script = folder / "scontrol"
    script.write_text(f'#!/bin/sh\necho "$@" >> "{record}"\n')
    script.chmod(0o755)
    return folder, record


def wait_for(condition, what: str, process: launcher.Command, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if process.poll() is not None:
            raise AssertionError(f"vipr fit ended (status {process.returncode}) before {what}:\n"
                                 f"{process.stderr.read()[-3000:]}")
        if time.monotonic() > deadline:
            process.kill()
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.slow
def test_sigusr1_requeue_then_sigkill_resumes_mid_epoch(synthetic_root, tmp_path, monkeypatch):
    # The uninterrupted reference (12 steps: 6 an epoch, 2 epochs).
    overlay = callbacks_overlay(tmp_path / "reference.yaml", ("StepRecorder", {"path": str(tmp_path / "reference.jsonl")}))
    assert main(["fit", *rpr_args(synthetic_root, tmp_path / "reference"), "--config", str(overlay)]) == 0
    reference = read_steps(tmp_path / "reference.jsonl")

    run = tmp_path / "run"
    bin_folder, calls = fake_scontrol(tmp_path / "bin")
    env = subprocess_env(**SLURM, PATH=f"{bin_folder}{os.pathsep}{os.environ['PATH']}")
    ready = tmp_path / "ready"
    overlay = callbacks_overlay(tmp_path / "job.yaml", ("StepRecorder", {"path": str(tmp_path / "job.jsonl")}),
                                ("SignalGate", {"step": 8, "ready": str(ready)}))
    command = ["fit", *rpr_args(synthetic_root, run), "--config", str(overlay), "--ckpt_path", "last"]
    job = launcher.start(command, env=env)
    try:
        wait_for(ready.exists, "step 8", job)
        job.send_signal(signal.SIGUSR1)
        hpc = run / "hpc_ckpt_1.ckpt"
        wait_for(lambda: hpc.exists() and calls.exists(), "the hpc checkpoint and the requeue", job)
        job.send_signal(signal.SIGKILL)  # SLURM ends the job
        job.wait(timeout=60)
    finally:
        if job.poll() is None:
            job.kill()
        job.close()
    assert calls.read_text().split() == ["requeue", "4242"]
    checkpoint = torch.load(hpc, weights_only=True)
    assert checkpoint["global_step"] == 8 and checkpoint["vipr_stage"] == "rpr"
    before = read_steps(tmp_path / "job.jsonl")
    assert before == {step: reference[step] for step in before} and max(before) >= 8

    # The requeued job: the same command line into the same run folder (its saved config is
    # overwritten, not an error); `--ckpt_path last` picks the newer hpc checkpoint.
    overlay = callbacks_overlay(tmp_path / "requeued.yaml", ("StepRecorder", {"path": str(tmp_path / "requeued.jsonl")}))
    command[command.index(str(tmp_path / "job.yaml"))] = str(overlay)
    requeued = launcher.run(command, env=env)
    assert requeued.returncode == 0, requeued.stderr[-3000:]
    assert read_steps(tmp_path / "requeued.jsonl") == {step: loss for step, loss in reference.items() if step > 8}
    final, expected = weights(run / "checkpoints" / "last.ckpt"), weights(tmp_path / "reference" / "checkpoints" / "last.ckpt")
    assert all(torch.equal(final[name], expected[name]) for name in expected)

    # Stage isolation on SLURM: Lightning would load this RPR hpc checkpoint by itself.
    for name, value in SLURM.items():
        monkeypatch.setenv(name, value)
    assert main(["fit", *apr_args(synthetic_root, run)]) == 2
    assert main(["test", *rpr_args(synthetic_root, run)]) == 2


def test_stage_mismatch_and_slurm_test_without_ckpt_path_are_refused(synthetic_root, tmp_path, monkeypatch, capsys):
    rpr = tmp_path / "rpr"
    assert main(["fit", *rpr_args(synthetic_root, rpr), "--trainer.max_epochs", "1"]) == 0
    last = rpr / "checkpoints" / "last.ckpt"
    capsys.readouterr()
    assert main(["fit", *apr_args(synthetic_root, tmp_path / "apr"), "--ckpt_path", str(last)]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error == (f"vipr: error: ckpt_path {last}: a checkpoint of the rpr stage, expected one of the apr stage "
                     "(each stage resumes from, and builds on, its own run folder only)")
    # On SLURM with an hpc checkpoint and no --ckpt_path, Lightning would test that checkpoint.
    hpc = rpr / "hpc_ckpt_3.ckpt"
    hpc.write_bytes(last.read_bytes())
    for name, value in SLURM.items():
        monkeypatch.setenv(name, value)
    assert main(["test", *rpr_args(synthetic_root, rpr)]) == 2
    error = capsys.readouterr().err
    assert f"Lightning would test the mid-training checkpoint {hpc}; pass --ckpt_path" in error
    # …and an APR fit into that folder refuses the RPR checkpoint Lightning picks there by itself.
    assert main(["fit", *apr_args(synthetic_root, rpr)]) == 2
    assert f"ckpt_path {hpc}: a checkpoint of the rpr stage, expected one of the apr stage" in capsys.readouterr().err


def test_last_means_the_newest_of_last_and_hpc(tmp_path, monkeypatch):
    from lightning.pytorch.callbacks import ModelCheckpoint

    callback = ModelCheckpoint(dirpath=tmp_path / "checkpoints")
    trainer = SimpleNamespace(default_root_dir=str(tmp_path), checkpoint_callbacks=[callback])
    assert resolve_ckpt_path(trainer, "fit", "last") == "last"  # nothing yet: Lightning starts fresh
    (tmp_path / "checkpoints").mkdir()
    last = tmp_path / "checkpoints" / "last.ckpt"
    last.write_bytes(b"x")
    os.utime(last, (1_000, 1_000))
    assert resolve_ckpt_path(trainer, "fit", "last") == str(last)
    for number, when in ((2, 2_000), (10, 3_000)):
        path = tmp_path / f"hpc_ckpt_{number}.ckpt"
        path.write_bytes(b"x")
        os.utime(path, (when, when))
    assert resolve_ckpt_path(trainer, "fit", "last") == str(tmp_path / "hpc_ckpt_10.ckpt")
    os.utime(last, (4_000, 4_000))  # a later epoch-end checkpoint wins over an old hpc one
    assert resolve_ckpt_path(trainer, "fit", "last") == str(last)
    assert resolve_ckpt_path(trainer, "test", None) is None  # not on SLURM: unchanged
    for name, value in SLURM.items():
        monkeypatch.setenv(name, value)
    assert resolve_ckpt_path(trainer, "fit", None) is None  # Lightning itself resumes from hpc_ckpt_10
    with pytest.raises(ConfigError, match="hpc_ckpt_10.ckpt; pass --ckpt_path"):
        resolve_ckpt_path(trainer, "validate", None)
