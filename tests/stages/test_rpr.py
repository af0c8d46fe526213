"""RPR stage: zone features from the flow cache, no image opened after the first epoch, fit and test."""

import builtins
import json
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import torch

from vipr.orchestration.cli import main
from vipr.data.datamodule import PoseDataModule
from vipr.flow.settings import FlowSettings
from vipr.stages.rpr import RPRModule, window_relative_poses

from datasets import pose_datamodule

CONFIGS = Path(__file__).parents[2] / "configs"


@contextmanager
def record_image_opens(monkeypatch):
    """Record every path of a colour image opened through open, np.fromfile or cv2.imread."""
    opened: list[str] = []
    real_open, real_fromfile, real_imread = builtins.open, np.fromfile, cv2.imread

    def note(path):
        if ".color." in str(path):
            opened.append(str(path))

    def recording_open(file, *args, **kwargs):
        note(file)
        return real_open(file, *args, **kwargs)

    def recording_fromfile(file, *args, **kwargs):
        note(file)
        return real_fromfile(file, *args, **kwargs)

    def recording_imread(file, *args, **kwargs):
        note(file)
        return real_imread(file, *args, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(builtins, "open", recording_open)
        patch.setattr(np, "fromfile", recording_fromfile)
        patch.setattr(cv2, "imread", recording_imread)
        yield opened


def rpr_datamodule(root: Path, cache_dir: Path) -> PoseDataModule:
    return pose_datamodule(str(root), image_frames=[], short_side=None, crop=32, batch_size=8, num_workers=0,
                          cache_dir=str(cache_dir), flow=FlowSettings(backend="dis"))


def test_relative_targets_follow_the_design_convention():
    positions = torch.tensor([[[0.0, 0, 0], [0, 0, 1], [0, 0, 3], [1, 0, 3]]])
    identity = torch.tensor([1.0, 0, 0, 0]).expand(1, 4, 4)
    dp, dq = window_relative_poses(positions, identity)
    torch.testing.assert_close(dp, torch.tensor([[[0.0, 0, 1], [0, 0, 2], [1, 0, 0]]]))
    torch.testing.assert_close(dq, identity[:, :3])


def test_second_epoch_opens_no_image(synthetic_root, tmp_path, monkeypatch):
    datamodule = rpr_datamodule(synthetic_root, tmp_path / "cache")
    datamodule.setup("fit")
    # The first epoch: training and validation batches fill the cache.
    first = [batch["zones"] for batch in [*datamodule.train_dataloader(), *datamodule.val_dataloader()]]
    assert first[0].shape == (8, 3, 512)
    # Every pair of every sequence was computed in the first epoch (no window left out).
    assert datamodule.flow_cache.stats["misses"] == len(datamodule.flow_pairs(["train", "validation"]))
    with record_image_opens(monkeypatch) as opened:
        second = rpr_datamodule(synthetic_root, tmp_path / "cache")  # as a new process would
        second.setup("fit")
        batches = list(second.train_dataloader()) + list(second.val_dataloader())
    assert opened == []
    assert second.flow_cache.stats["misses"] == 0 and second.flow_cache.stats["hits"] == 3 * sum(
        len(batch["sequence"]) for batch in batches)
    # The same pairs give the same cached features, whatever the order.
    assert torch.isfinite(torch.cat([batch["zones"] for batch in batches])).all()


def test_fit_resume_in_a_new_folder_and_test(synthetic_root, tmp_path, monkeypatch):
    args = ["--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(synthetic_root), "--dataset.cache_dir", str(tmp_path / "cache"),
            # Batches of 32: the first epoch covers every window, so every pair is cached (epoch 2 of
            # a resumed run sees another order than epoch 1, as an uninterrupted run does).
            "--data.batch_size", "32", "--trainer.limit_train_batches", "4"]
    assert main(["fit", *args, "--trainer.default_root_dir", str(tmp_path / "first")]) == 0
    checkpoint = tmp_path / "first" / "checkpoints" / "last.ckpt"
    assert torch.load(checkpoint, weights_only=True)["vipr_stage"] == "rpr"
    first_steps = torch.load(checkpoint, weights_only=True)["global_step"]
    with record_image_opens(monkeypatch) as opened:
        code = main(["fit", *args, "--trainer.default_root_dir", str(tmp_path / "second"),
                     "--trainer.max_epochs", "2", "--ckpt_path", str(checkpoint)])
    assert code == 0 and opened == []
    # Resumed, not restarted: the second run went on from the first run's steps.
    assert torch.load(tmp_path / "second" / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 2 * first_steps
    assert main(["test", *args, "--trainer.default_root_dir", str(tmp_path / "second"),
                 "--ckpt_path", str(tmp_path / "second" / "checkpoints" / "last.ckpt")]) == 0
    metrics = json.loads((tmp_path / "second" / "metrics.json").read_text())
    assert metrics["stage"] == "rpr" and set(metrics["displacement_axis_median_m"]) == {"x", "y", "z"}
    header = (tmp_path / "second" / "predictions" / "test.csv").read_text().splitlines()[0]
    assert header == "sequence,frame,dx,dy,dz,dqw,dqx,dqy,dqz"


def test_cache_flow_command_fills_then_hits(synthetic_root, tmp_path, capsys):
    args = ["cache-flow", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--dataset.root", str(synthetic_root),
            "--dataset.cache_dir", str(tmp_path / "cache"), "--trainer.default_root_dir", str(tmp_path / "run")]
    assert main(args) == 0
    assert "0 pairs already cached" in capsys.readouterr().out
    assert main(args) == 0
    assert " 0 computed" in capsys.readouterr().out


def test_rpr_learns_motion_from_flow(synthetic_root, tmp_path):
    """After a short training, predicted displacements beat predicting no motion."""
    torch.manual_seed(0)
    datamodule = rpr_datamodule(synthetic_root, tmp_path / "cache")
    datamodule.setup("fit")
    batches = list(datamodule.train_dataloader())
    model = RPRModule(beta=1.0, learning_rate=3e-3, hidden=128, fc_hidden=64)  # configs/rpr_quickstart.yaml
    optimizer = model.configure_optimizers()
    for _ in range(15):
        for batch in batches:
            loss, *_ = model._step(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        errors, zero_errors = [], []
        for batch in batches:
            _, dp_hat, _, dp, _ = model._step(batch)
            errors.append((dp_hat - dp).norm(dim=-1).flatten())
            zero_errors.append(dp.norm(dim=-1).flatten())
    assert torch.cat(errors).median() < 0.5 * torch.cat(zero_errors).median()


def test_network_backend_fills_the_cache_in_setup(synthetic_root, tmp_path, monkeypatch):
    """FlowNet2-S (random weights: only the plumbing is under test) computes every pair in setup."""
    settings = FlowSettings(backend="flownet2s", options={"random_weights": True}, batch_size=32)
    datamodule = pose_datamodule(str(synthetic_root), image_frames=[], short_side=None, crop=32, batch_size=8,
                                num_workers=0, cache_dir=str(tmp_path / "cache"), flow=settings)
    datamodule.setup("fit")
    pairs = datamodule.flow_pairs(["train", "validation"])
    assert datamodule.flow_cache.stats["misses"] == len(pairs)
    with record_image_opens(monkeypatch) as opened:
        batch = next(iter(datamodule.train_dataloader()))
    assert opened == [] and batch["zones"].shape == (8, 3, 512)


def test_the_rpr_has_the_papers_parameter_count_up_to_pytorchs_second_lstm_bias_and_the_head():
    """215,687 against the paper's 214,605 (docs/training.md, "RPR"): a Keras-counted 3×LSTM(64) over
    the 512 zone features is 213,760 with one bias vector per layer, and the paper's 845 more are one
    dense layer of 13 outputs; PyTorch's LSTM has two bias vectors (b_ih, b_hh: 3 × 256 more) and
    vipr's head is Dense(16) + Dense(7) (1,159 against 845)."""
    from vipr.stages.rpr import RPRModule

    network = RPRModule().network
    lstm = sum(parameter.numel() for name, parameter in network.named_parameters() if name.startswith("lstm."))
    head = sum(parameter.numel() for name, parameter in network.named_parameters() if name.startswith("head."))
    keras_lstm = 4 * 64 * (512 + 64 + 1) + 2 * 4 * 64 * (64 + 64 + 1)
    assert lstm == keras_lstm + 3 * 4 * 64
    assert head == 64 * 16 + 16 + 16 * 7 + 7
    assert lstm + head == sum(parameter.numel() for parameter in network.parameters()) == 215_687
    assert 215_687 - 214_605 == 3 * 4 * 64 + head - (64 * 13 + 13)


def test_flow_zones_is_one_setting_the_rpr_its_checkpoint_and_the_cache_follow(synthetic_root, tmp_path, capsys):
    """`dataset.flow.zones` (the shipped 3 × 3 overlay) builds an RPR on 2·3² features a pair; its
    checkpoint tests at that size; data of another zone count is refused by name; 3 × 3 and
    16 × 16 entries never share a cache key."""
    run = tmp_path / "zones3"
    args = ["--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--config", str(CONFIGS / "overlays" / "zones3.yaml"), "--dataset.root", str(synthetic_root),
            "--dataset.cache_dir", str(tmp_path / "cache"), "--trainer.logger", "false",
            "--trainer.default_root_dir", str(run)]
    assert main(["fit", *args]) == 0
    last = run / "checkpoints" / "last.ckpt"
    checkpoint = torch.load(last, weights_only=True)
    assert checkpoint["hyper_parameters"]["zones"] == 3
    assert checkpoint["state_dict"]["network.lstm.weight_ih_l0"].shape == (4 * 128, 18)
    assert main(["test", *args, "--ckpt_path", str(last)]) == 0
    assert json.loads((run / "metrics.json").read_text())["stage"] == "rpr"
    capsys.readouterr()
    code = main(["test", *args, "--dataset.flow.zones", "16", "--ckpt_path", str(last)])
    last_line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "model.zones is 3 but dataset.flow.zones is 16" in last_line, last_line
    code = main(["fit", *args, "--model.zones", "4", "--trainer.default_root_dir", str(tmp_path / "other")])
    last_line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "model.zones is 4 but dataset.flow.zones is 3" in last_line, last_line
    keys = {zones: FlowSettings(backend="dis", zones=zones).build_cache(tmp_path / "keys", FlowSettings(backend="dis")
                                                                       .build_backend()).key_for_digests("a", "b")
            for zones in (3, 16)}
    assert keys[3] != keys[16]
