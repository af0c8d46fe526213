"""Resume parity: N steps in one run equal K steps + a resume to N (per-step losses and final weights).

Exact on CPU: the checkpoint carries the random states (vipr.stages.base) and the training
order depends only on (seed, epoch) and the trainer's progress (vipr.data.resumable), so the
resumed steps see the same batches, augmentation and dropout as the uninterrupted run.
"""

from __future__ import annotations

import pytest
import torch
from reliability_helpers import apr_args, callbacks_overlay, pe_args, read_steps, rpr_args, weights

from vipr.orchestration.cli import main

STAGES = {"apr": (apr_args, 5, 7), "rpr": (rpr_args, 6, 8), "pe": (None, 4, 6)}  # (arguments, steps an epoch, mid-epoch step)


@pytest.fixture(scope="module")
def stage_checkpoints(synthetic_root, tmp_path_factory):
    """One-epoch APR and RPR runs whose checkpoints the PE fuses."""
    out = tmp_path_factory.mktemp("stages")
    for name, args in (("apr", apr_args), ("rpr", rpr_args)):
        assert main(["fit", *args(synthetic_root, out / name), "--trainer.max_epochs", "1"]) == 0
    return out / "apr" / "checkpoints" / "last.ckpt", out / "rpr" / "checkpoints" / "last.ckpt"


def assert_same_weights(a, b):
    assert a.keys() == b.keys()
    different = [name for name in a if not torch.equal(a[name], b[name])]
    assert different == []


@pytest.mark.parametrize("stage", ["apr", "rpr", "pe"])
def test_resume_at_an_epoch_boundary_and_mid_epoch_repeats_the_run(stage, synthetic_root, tmp_path, request):
    args, per_epoch, middle = STAGES[stage]
    if stage == "pe":
        apr, rpr = request.getfixturevalue("stage_checkpoints")
        args = lambda root, run, *extra: pe_args(root, run, apr, rpr, *extra)  # noqa: E731
    straight = tmp_path / "straight"
    # One uninterrupted run of 2 epochs, keeping the epoch-1 checkpoint and one from mid-epoch 2.
    overlay = callbacks_overlay(tmp_path / "straight.yaml", ("StepRecorder", {"path": str(tmp_path / "straight.jsonl")}),
                                ("SaveAt", {"step": middle, "path": str(tmp_path / "mid.ckpt")}))
    assert main(["fit", *args(synthetic_root, straight), "--config", str(overlay),
                 "--checkpoint.save_top_k", "-1", "--checkpoint.filename", "{epoch}"]) == 0
    reference = read_steps(tmp_path / "straight.jsonl")
    assert sorted(reference) == list(range(1, 2 * per_epoch + 1))
    final = weights(straight / "checkpoints" / "last.ckpt")

    for name, checkpoint in (("boundary", straight / "checkpoints" / "epoch=0.ckpt"), ("mid", tmp_path / "mid.ckpt")):
        start = torch.load(checkpoint, weights_only=True)["global_step"]
        assert start == (per_epoch if name == "boundary" else middle)
        overlay = callbacks_overlay(tmp_path / f"{name}.yaml", ("StepRecorder", {"path": str(tmp_path / f"{name}.jsonl")}))
        run = tmp_path / name
        assert main(["fit", *args(synthetic_root, run), "--config", str(overlay), "--ckpt_path", str(checkpoint)]) == 0
        resumed = read_steps(tmp_path / f"{name}.jsonl")
        assert resumed == {step: loss for step, loss in reference.items() if step > start}, name
        assert_same_weights(weights(run / "checkpoints" / "last.ckpt"), final)
