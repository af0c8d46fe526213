"""Numerics: a NaN/Inf loss or gradient stops or skips its step (named), no checkpoint holds non-finite
weights, q and -q give the same loss and metric, gradients stay finite at ±q and near zero (float32)."""

from __future__ import annotations

import pytest
import torch
import yaml
from reliability_helpers import tiny_config, weights

from vipr.callbacks.nonfinite import non_finite_gradients
from vipr.orchestration.cli import main
from vipr.stages.metrics import PoseEvaluation
from vipr.core.geometry import pose_loss, quaternion_normalize
from vipr.stages.rpr import RPRModule


def fit_tiny(tmp_path, *extra, callbacks=(), **model):
    run = tmp_path / "run"
    config = tiny_config(tmp_path / "tiny.yaml", run, **model)
    if callbacks:
        data = yaml.safe_load(config.read_text())
        data["trainer"]["callbacks"] = [{"class_path": f"reliability_helpers.{name}", "init_args": args}
                                        for name, args in callbacks]
        config.write_text(yaml.safe_dump(data))
    return main(["fit", "--config", str(config), "--trainer.max_steps", "8", *extra]), run


@pytest.mark.parametrize("fault,named", [({"nan_at_step": 11}, "non-finite loss nan at step 11 (epoch 1, batch 3)"),
                                         ({"inf_grad_at_step": 11}, "non-finite gradient of net.0.bias at step 11")])
def test_a_non_finite_step_stops_training_by_default_and_is_named(tmp_path, capsys, fault, named):
    code, run = fit_tiny(tmp_path, "--trainer.max_steps", "16", **fault)
    error = capsys.readouterr().err
    assert code == 2 and f"vipr: error: {named}" in error and "--nonfinite.action skip" in error
    last = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert last["global_step"] == 8  # the checkpoint of the last good epoch (8 steps an epoch)
    assert all(torch.isfinite(value).all() for value in last["state_dict"].values())


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_the_gradient_check_names_each_non_finite_gradient_and_no_finite_one(value):
    net = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.Linear(3, 2))
    assert non_finite_gradients(net) == []  # no gradients yet
    for parameter in net.parameters():
        parameter.grad = torch.ones_like(parameter)
    assert non_finite_gradients(net) == []
    # Finite gradients whose 2-norm overflows float32 are finite.
    net[0].weight.grad.fill_(3e38)
    assert non_finite_gradients(net) == []
    net[0].weight.grad[1, 2] = value
    net[1].bias.grad[0] = value
    assert non_finite_gradients(net) == ["0.weight", "1.bias"]


def test_skip_leaves_weights_and_optimizer_untouched_and_goes_on(tmp_path, caplog):
    saves = [("SaveAt", {"step": step, "path": str(tmp_path / f"step{step}.ckpt")}) for step in (3, 4, 5, 6)]
    with caplog.at_level("WARNING", logger="vipr.callbacks.nonfinite"):
        code, run = fit_tiny(tmp_path, "--nonfinite.action", "skip", callbacks=saves, nan_at_step=3,
                             inf_grad_at_step=5)
    assert code == 0
    assert "non-finite loss nan at step 3" in caplog.text and "non-finite gradient of net.0.bias at step 5" in caplog.text
    for skipped in (3, 5):
        before = torch.load(tmp_path / f"step{skipped}.ckpt", weights_only=True)
        after = torch.load(tmp_path / f"step{skipped + 1}.ckpt", weights_only=True)
        assert all(torch.equal(before["state_dict"][k], after["state_dict"][k]) for k in before["state_dict"])
        moments = [(b["exp_avg"], a["exp_avg"]) for b, a in zip(before["optimizer_states"][0]["state"].values(),
                                                                after["optimizer_states"][0]["state"].values())]
        assert all(torch.equal(b, a) for b, a in moments)
    final = weights(run / "checkpoints" / "last.ckpt")
    assert all(torch.isfinite(value).all() for value in final.values())


def test_skip_gives_up_after_max_skips(tmp_path, capsys):
    code, _ = fit_tiny(tmp_path, "--nonfinite.action", "skip", "--nonfinite.max_skips", "0", nan_at_step=2)
    assert code == 2 and "more than nonfinite.max_skips=0" in capsys.readouterr().err


def test_no_checkpoint_is_saved_with_non_finite_weights(tmp_path, capsys):
    code, run = fit_tiny(tmp_path, "--trainer.max_steps", "16", callbacks=[("PoisonWeights", {"step": 16})])
    assert code == 2
    assert f"refusing to save checkpoint {run / 'checkpoints' / 'last.ckpt'}: non-finite weights in net.0.weight" \
        in capsys.readouterr().err
    last = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert last["global_step"] == 8 and all(torch.isfinite(v).all() for v in last["state_dict"].values())


def test_the_rpr_stage_loss_and_metric_do_not_depend_on_the_quaternion_sign():
    torch.manual_seed(0)
    model = RPRModule().eval()
    q = quaternion_normalize(torch.randn(5, 4, 4))
    batch = {"zones": torch.randn(5, 3, 512), "positions": torch.randn(5, 4, 3), "quaternions": q}
    flipped = dict(batch, quaternions=q * torch.tensor([1.0, -1.0, 1.0, -1.0]).view(1, 4, 1))  # frames 1 and 3
    with torch.no_grad():
        loss, dp_hat, dq_hat, dp, dq = model._step(batch)
        loss_flipped, _, _, dp_f, dq_f = model._step(flipped)
    torch.testing.assert_close(loss_flipped, loss)
    metrics = []
    for target in (dq, dq_f, -dq):
        evaluation = PoseEvaluation()
        evaluation.update(["s"] * 5, torch.arange(5), dp_hat[:, 1], dq_hat[:, 1], dp[:, 1], target[:, 1])
        metrics.append(evaluation.summary()["orientation_median_deg"])
    assert metrics[0] == pytest.approx(metrics[1], abs=1e-4) and metrics[0] == pytest.approx(metrics[2], abs=1e-4)


@pytest.mark.parametrize("start", ["q", "-q", "q+1e-30", "zero", "1e-30"])
def test_float32_gradients_stay_finite_at_plus_minus_q_and_near_zero(start):
    torch.manual_seed(1)
    q = quaternion_normalize(torch.randn(6, 4))
    p = torch.randn(6, 3)
    q_hat = {"q": q, "-q": -q, "q+1e-30": q + 1e-30, "zero": torch.zeros_like(q), "1e-30": torch.full_like(q, 1e-30)}[start]
    q_hat = q_hat.clone().requires_grad_()
    p_hat = p.clone().requires_grad_()
    loss = pose_loss(p_hat, q_hat, p, q)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(q_hat.grad).all() and torch.isfinite(p_hat.grad).all()
