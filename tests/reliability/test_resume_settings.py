"""Resuming with other settings (docs/design.md §6): a longer run stretches the one-cycle schedule;
another batch size, dataset or model argument is refused with one line before any step."""

from __future__ import annotations

import shutil

import pytest
import torch
from reliability_helpers import CONFIGS

from vipr.orchestration.cli import main


def rpr_fit(run, root, cache, *extra):
    """`vipr fit` of the shipped RPR quickstart recipe (its OneCycle schedule) on the tiny data."""
    return main(["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--dataset.root", str(root),
                 "--dataset.cache_dir", str(cache), "--dataset.num_workers", "0", "--trainer.logger", "false",
                 "--trainer.enable_progress_bar", "false", "--trainer.default_root_dir", str(run), *extra])


@pytest.fixture(scope="module")
def trained(synthetic_root, tmp_path_factory):
    """An RPR run of four epochs (enough steps that the schedule is the run's length); each test resumes a copy."""
    folder = tmp_path_factory.mktemp("resume")
    assert rpr_fit(folder / "run", synthetic_root, folder / "cache", "--trainer.max_epochs", "4") == 0
    return folder


def copy_of(trained, tmp_path):
    """A copy of the trained run folder elsewhere (as one copied off a cluster): it resumes into its own last.ckpt."""
    run = tmp_path / "run"
    shutil.copytree(trained / "run", run)
    return run, run / "checkpoints" / "last.ckpt"


def test_a_longer_run_resumes_and_stretches_the_schedule(trained, synthetic_root, tmp_path):
    run, last = copy_of(trained, tmp_path)
    first = torch.load(last, weights_only=True)
    steps = first["global_step"]
    assert first["lr_schedulers"][0]["total_steps"] == steps  # four epochs planned, four done
    assert rpr_fit(run, synthetic_root, trained / "cache", "--trainer.max_epochs", "8", "--ckpt_path", str(last)) == 0
    second = torch.load(last, weights_only=True)
    assert second["epoch"] == 7 and second["global_step"] == 2 * steps
    assert sorted(path.name for path in last.parent.glob("*.ckpt")) == ["last.ckpt"]
    schedule = second["lr_schedulers"][0]
    assert schedule["total_steps"] == 2 * steps and schedule["last_epoch"] == 2 * steps
    # The warm-up keeps its share of the new total: its end moved with it.
    assert schedule["_schedule_phases"][0]["end_step"] == pytest.approx(0.2 * 2 * steps - 1)


@pytest.mark.parametrize("change,expected", [
    (["--data.batch_size", "7"], "trained with data.batch_size 32, this one has 7"),
    (["--model.hidden", "32"], "model.hidden 128 → 32"),
    (["--model.learning_rate", "0.01"], "model.learning_rate 0.003 → 0.01"),
    (["--dataset.root", "{other}"], "trained with dataset {'format': '7scenes', 'scenes': None, 'name': 'quickstart'}"),
], ids=["batch size", "network width", "learning rate", "dataset"])
def test_other_settings_are_refused_by_name(trained, synthetic_root, tmp_path, capsys, change, expected):
    run, last = copy_of(trained, tmp_path)
    before = last.read_bytes()
    other = tmp_path / "other"
    shutil.copytree(synthetic_root, other, ignore=shutil.ignore_patterns(".vipr-cache"))
    change = [argument.format(other=other) for argument in change]
    code = rpr_fit(run, synthetic_root, trained / "cache", "--trainer.max_epochs", "8", "--ckpt_path", str(last),
                   *change)
    error = capsys.readouterr().err
    assert code == 2, error[-2000:]
    line = error.strip().splitlines()[-1]
    assert line.startswith(f"vipr: error: ckpt_path {last}: ") and expected in line, line
    assert "Traceback" not in error and last.read_bytes() == before
