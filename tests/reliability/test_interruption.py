"""Interrupted training with the shipped configs and checkpoint defaults: real `vipr fit` and `vipr pipeline`
processes killed (SIGKILL) or stopped (SIGTERM, Ctrl-C's SIGINT) mid-run, then run again.

No test changes when checkpoints are written: the runs use configs/rpr_quickstart.yaml and
configs/apr_quickstart.yaml as shipped (only the data root, run folder and epoch count differ),
so what is tested is what a user gets. ``PauseAt`` holds a run at a chosen step until the signal
has been sent, so that it lands there.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import launcher
import pytest
import torch
import yaml
from reliability_helpers import CONFIGS, callbacks_overlay, subprocess_env, weights

from vipr.orchestration.cli import main


def records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def rpr_fit(root: Path, run: Path, epochs: int, *extra: str) -> list[str]:
    """`vipr fit` of the shipped RPR quickstart config on ``root``."""
    return ["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--dataset.root", str(root),
            "--dataset.cache_dir", str(run.parent / "cache"), "--trainer.default_root_dir", str(run),
            "--trainer.max_epochs", str(epochs), "--trainer.enable_progress_bar", "false", *extra]


def start(arguments: list[str]) -> launcher.Command:
    return launcher.start(arguments, env=subprocess_env())


def wait_until(path: Path, process: launcher.Command, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if process.poll() is not None:
            raise AssertionError(f"ended (status {process.returncode}) before {path.name}:\n{process.stderr.read()[-3000:]}")
        if time.monotonic() > deadline:
            process.kill()
            raise AssertionError(f"timed out waiting for {path}")
        time.sleep(0.05)


def interrupt(arguments: list[str], tmp_path: Path, epoch: int, batch: int, how: signal.Signals,
              during: str = "train") -> subprocess.CompletedProcess:
    """Run ``vipr`` (with a StepRecorder to ``interrupted.jsonl``), send ``how`` at (epoch, batch), wait for the end."""
    ready, go = tmp_path / "ready", tmp_path / "go"
    overlay = callbacks_overlay(tmp_path / "interrupted.yaml",
                                ("StepRecorder", {"path": str(tmp_path / "interrupted.jsonl")}),
                                ("PauseAt", {"epoch": epoch, "batch": batch, "ready": str(ready), "go": str(go),
                                             "during": during}))
    process = start([*arguments, "--config", str(overlay)])
    wait_until(ready, process)
    os.kill(process.pid, how)
    go.touch()
    _, stderr = process.communicate(timeout=240)
    return subprocess.CompletedProcess(process.args, process.returncode, "", stderr)


@pytest.fixture(scope="module")
def reference(synthetic_root, tmp_path_factory):
    """An uninterrupted 3-epoch RPR fit: its per-step records and final weights."""
    folder = tmp_path_factory.mktemp("reference")
    overlay = callbacks_overlay(folder / "reference.yaml", ("StepRecorder", {"path": str(folder / "steps.jsonl")}))
    assert main([*rpr_fit(synthetic_root, folder / "run", 3), "--config", str(overlay)]) == 0
    return records(folder / "steps.jsonl"), weights(folder / "run" / "checkpoints" / "last.ckpt")


def resume_and_compare(root: Path, run: Path, tmp_path: Path, reference) -> int:
    """Resume ``run`` with --ckpt_path last to the end; its steps and final weights must be the reference's."""
    steps, final = reference
    start_step = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"]
    overlay = callbacks_overlay(tmp_path / "resumed.yaml", ("StepRecorder", {"path": str(tmp_path / "resumed.jsonl")}))
    assert main([*rpr_fit(root, run, 3), "--config", str(overlay), "--ckpt_path", "last"]) == 0
    resumed = records(tmp_path / "resumed.jsonl")
    assert resumed == [record for record in steps if record["step"] > start_step]
    different = [name for name, value in weights(run / "checkpoints" / "last.ckpt").items()
                 if not torch.equal(value, final[name])]
    assert different == []
    return start_step


@pytest.mark.slow
def test_rpr_fit_killed_in_epoch_4_of_10_resumes_in_epoch_4(synthetic_root, tmp_path):
    run = tmp_path / "run"
    # SIGKILL after the first step of epoch 4 (0-based): four epochs are done and nothing ran on.
    result = interrupt(rpr_fit(synthetic_root, run, 10), tmp_path, epoch=4, batch=0, how=signal.SIGKILL)
    assert result.returncode == -signal.SIGKILL
    checkpoint = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    killed = records(tmp_path / "interrupted.jsonl")
    per_epoch = sum(record["epoch"] == 0 for record in killed)
    assert checkpoint["epoch"] == 3 and checkpoint["global_step"] == 4 * per_epoch

    overlay = callbacks_overlay(tmp_path / "resumed.yaml", ("StepRecorder", {"path": str(tmp_path / "resumed.jsonl")}))
    assert main([*rpr_fit(synthetic_root, run, 10), "--config", str(overlay), "--ckpt_path", "last"]) == 0
    resumed = records(tmp_path / "resumed.jsonl")
    assert resumed[0]["epoch"] == 4 and resumed[0]["step"] == 4 * per_epoch + 1
    assert resumed[-1]["epoch"] == 9 and resumed[-1]["step"] == 10 * per_epoch


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "ctrl-c"])
def test_a_stop_signal_writes_the_step_it_arrived_in_and_the_run_resumes_exactly(how, synthetic_root, tmp_path,
                                                                               reference):
    run = tmp_path / "run"
    result = interrupt(rpr_fit(synthetic_root, run, 3), tmp_path, epoch=1, batch=1, how=how)
    stopped_at = records(tmp_path / "interrupted.jsonl")[-1]
    assert result.returncode == 128 + how, result.stderr[-2000:]
    assert f"vipr: stopped by {how.name} at epoch 1, step {stopped_at['step']}" in result.stderr
    assert "--ckpt_path last" in result.stderr and "Traceback" not in result.stderr
    checkpoint = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert (checkpoint["epoch"], checkpoint["global_step"]) == (1, stopped_at["step"])
    assert resume_and_compare(synthetic_root, run, tmp_path, reference) == stopped_at["step"]


def test_a_run_killed_mid_epoch_resumes_exactly_from_the_previous_epoch_end(synthetic_root, tmp_path, reference):
    run = tmp_path / "run"
    result = interrupt(rpr_fit(synthetic_root, run, 3), tmp_path, epoch=2, batch=0, how=signal.SIGKILL)
    assert result.returncode == -signal.SIGKILL
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["epoch"] == 1
    resume_and_compare(synthetic_root, run, tmp_path, reference)


def test_sigterm_during_validation_writes_a_checkpoint_and_the_run_resumes_exactly(synthetic_root, tmp_path,
                                                                                   reference):
    run = tmp_path / "run"
    result = interrupt(rpr_fit(synthetic_root, run, 3), tmp_path, epoch=1, batch=0, how=signal.SIGTERM,
                       during="validation")
    assert result.returncode == 128 + signal.SIGTERM, result.stderr[-2000:]
    assert "vipr: stopped by SIGTERM" in result.stderr and "Traceback" not in result.stderr
    trained = records(tmp_path / "interrupted.jsonl")[-1]
    checkpoint = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    # Every training step of epoch 1 was done when validation began.
    assert (checkpoint["epoch"], checkpoint["global_step"]) == (1, trained["step"])
    resume_and_compare(synthetic_root, run, tmp_path, reference)


@pytest.mark.slow
def test_a_pipeline_killed_in_its_apr_stage_resumes_that_stage(synthetic_root, tmp_path):
    out = tmp_path / "runs"
    gate = callbacks_overlay(tmp_path / "gate.yaml", ("StepRecorder", {"path": str(tmp_path / "apr.jsonl")}),
                             ("PauseAt", {"epoch": 1, "batch": 1, "ready": str(tmp_path / "ready"),
                                          "go": str(tmp_path / "go")}))
    # The shipped APR stage config; two epochs instead of ten keep the test short: killed in the
    # second, it resumes from the first one's end.
    config = tmp_path / "pipeline.yaml"
    config.write_text(yaml.safe_dump({
        "name": "tiny", "out": str(out), "dataset": str(CONFIGS / "datasets" / "quickstart.yaml"),
        "stages": {"apr": {"configs": [str(CONFIGS / "apr_quickstart.yaml"), str(gate)],
                           "arguments": ["--trainer.max_epochs", "2", "--trainer.enable_progress_bar", "false"]}}}))
    process = start(["pipeline", "--config", str(config), "--dataset.root", str(synthetic_root)])
    wait_until(tmp_path / "ready", process)
    process.kill()
    process.wait(timeout=60)
    killed_in = records(tmp_path / "apr.jsonl")[-1]
    assert killed_in["epoch"] == 1
    checkpoint = torch.load(out / "apr" / "checkpoints" / "last.ckpt", weights_only=True)
    assert checkpoint["epoch"] == 0 and not (out / "apr" / "done.json").exists()

    (tmp_path / "apr.jsonl").unlink()
    rerun = launcher.run(["pipeline", "--config", str(config), "--dataset.root", str(synthetic_root)],
                         env=subprocess_env(), timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert "apr: resumed and tested" in rerun.stdout
    resumed = records(tmp_path / "apr.jsonl")
    assert resumed[0]["epoch"] == 1 and resumed[0]["step"] == checkpoint["global_step"] + 1
    assert resumed[-1]["epoch"] == 1 and (out / "apr" / "done.json").is_file()


@pytest.mark.slow
def test_a_pipeline_stopped_while_stages_train_side_by_side_resumes_them(pipeline_run, synthetic_root, tmp_path):
    from pipelines import write_pipeline

    _, trained = pipeline_run
    out = tmp_path / "runs"
    for stage in ("apr", "rpr"):
        shutil.copytree(trained / stage, out / stage)
    ready, go = tmp_path / "ready", tmp_path / "go"
    gate = callbacks_overlay(tmp_path / "gate.yaml", ("StepRecorder", {"path": str(tmp_path / "online.jsonl")}),
                             ("PauseAt", {"epoch": 1, "batch": 0, "ready": str(ready), "go": str(go)}))
    # The PE and the online PE (one thread each) side by side, as `jobs: 2` runs them on two cores;
    # the online PE held in its second epoch until the pipeline has been sent SIGTERM.
    config = write_pipeline(tmp_path, synthetic_root, out, stages=("apr", "rpr", "pe", "pe_online"), fusion=(),
                            extra={"pe_online": ["--config", str(gate), "--trainer.max_epochs", "2"]})
    config.write_text(yaml.safe_dump({**yaml.safe_load(config.read_text()), "jobs": 2}))
    env = subprocess_env(OMP_NUM_THREADS="2")
    process = launcher.start(["pipeline", "--config", str(config)], env=env)
    wait_until(ready, process)
    os.kill(process.pid, signal.SIGTERM)
    go.touch()
    stdout, stderr = process.communicate(timeout=240)
    assert process.returncode == 128 + signal.SIGTERM, stderr[-3000:]
    assert "beside other stages" in stdout and "Traceback" not in stderr
    assert "vipr: stopped by SIGTERM" in stderr and "the same vipr pipeline command resumes them" in stderr
    stopped_at = records(tmp_path / "online.jsonl")[-1]
    checkpoint = torch.load(out / "pe_online" / "checkpoints" / "last.ckpt", weights_only=True)
    assert (checkpoint["epoch"], checkpoint["global_step"]) == (1, stopped_at["step"])
    assert not (out / "pe_online" / "done.json").exists()

    rerun = launcher.run(["pipeline", "--config", str(config)], env=env, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert "pe_online: resumed and tested" in rerun.stdout
    steps = [record["step"] for record in records(tmp_path / "online.jsonl")]
    # The interrupted run's steps, then the resumed one's from the step after the stop.
    assert steps[steps.index(stopped_at["step"]) + 1] == stopped_at["step"] + 1
    assert (out / "pe_online" / "done.json").is_file() and (out / "pe" / "done.json").is_file()
