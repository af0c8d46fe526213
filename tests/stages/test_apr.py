"""APR stage: network, pretrained loading, on-device augmentation, DataModule, fit and test."""

import json
import math

import kornia
import pytest
import torch
from datasets import known_poses, write_seven_scenes, pose_datamodule
from torchvision.models import googlenet

from vipr.orchestration.cli import main
from vipr.data.augmentation import RandomHueRotation, WindowAugmentation
from vipr.data.datamodule import split_holdout
from vipr.core.errors import ConfigError
from vipr.stages.apr import APRModule
from vipr.nets.apr import AbsolutePoseNet

from pathlib import Path

CONFIGS = Path(__file__).parents[2] / "configs"


@pytest.fixture(scope="module")
def tiny_scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny7")
    write_seven_scenes(root, {"seq-01": known_poses(30), "seq-02": known_poses(10, 0.5)}, ["seq-01"], ["seq-02"],
                       released=True, image_size=48)
    return root


@pytest.mark.parametrize("frames,temporal", [(3, "none"), (1, "none"), (3, "lstm")])
def test_network_shapes(frames, temporal):
    network = AbsolutePoseNet(frames=frames, temporal=temporal, head_width=64)
    p, q = network(torch.rand(2, frames, 3, 64, 64))
    assert p.shape == (2, frames, 3) and q.shape == (2, frames, 4)
    with pytest.raises(ValueError, match=r"\(B, 3, 3, H, W\)"):
        AbsolutePoseNet(frames=3, head_width=8)(torch.rand(2, 1, 3, 64, 64))


def test_frames_share_the_encoder_but_not_the_heads():
    network = AbsolutePoseNet(frames=3, head_width=32, dropout=0.0).eval()
    frame = torch.rand(1, 1, 3, 64, 64)
    features = network.encode(frame.expand(1, 3, 3, 64, 64))
    torch.testing.assert_close(features[:, 0], features[:, 2])  # one encoder for all frames
    p, _ = network.regress(features)
    assert not torch.allclose(p[:, 0], p[:, 2])  # three separate heads (§3.1)


@pytest.mark.parametrize("temporal", ["none", "lstm"])
def test_a_checkpoint_from_before_the_network_held_its_normalisation_gives_the_same_poses(temporal):
    torch.manual_seed(0)
    apr = APRModule(backbone="resnet18", head_width=16, temporal=temporal, lstm_hidden=8).eval()
    apr.network.normalise.image_mean.copy_(torch.tensor([0.4, 0.5, 0.6]))
    apr.network.regressor.position_mean.copy_(torch.tensor([4.0, -2.0, 1.5]))
    apr.network.regressor.position_scale.fill_(2.5)
    # The keys as the APR stage stored them before: normalisation buffers on the module, heads
    # (and the LSTM) on the network.
    earlier = {}
    for key, value in apr.state_dict().items():
        key = key.replace("network.normalise.", "").replace("network.regressor.position_", "position_")
        earlier[key.replace("network.regressor.", "network.")] = value
    assert "image_mean" in earlier and "network.heads.0.layers.0.weight" in earlier
    loaded = APRModule(backbone="resnet18", head_width=16, temporal=temporal, lstm_hidden=8).eval()
    loaded.load_state_dict(earlier, strict=True)
    images = torch.rand(2, 3, 3, 32, 32)
    with torch.no_grad():
        for mine, theirs in zip(apr(images), loaded(images)):
            torch.testing.assert_close(mine, theirs)


def test_pretrained_googlenet_loads_from_a_local_file(tmp_path):
    reference = googlenet(weights=None, aux_logits=True, init_weights=True)
    path = tmp_path / "googlenet.pth"
    torch.save(reference.state_dict(), path)
    network = AbsolutePoseNet(frames=1, head_width=8, pretrained_backbone=str(path))
    torch.testing.assert_close(network.encoder.network.conv1.conv.weight, reference.conv1.conv.weight)

    state = reference.state_dict()
    state["inception3a.branch1.conv.weight"] = torch.zeros(1, 1, 1, 1)
    torch.save(state, tmp_path / "wrong.pth")
    with pytest.raises(ConfigError, match=r"wrong\.pth.*wrong shapes 1: inception3a\.branch1\.conv\.weight"):
        AbsolutePoseNet(frames=1, head_width=8, pretrained_backbone=str(tmp_path / "wrong.pth"))
    with pytest.raises(ConfigError, match="no such file"):
        AbsolutePoseNet(frames=1, head_width=8, pretrained_backbone=str(tmp_path / "absent.pth"))


def test_pretrained_weights_refuse_pickled_code(tmp_path):
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (Path.touch, (marker,))

    path = tmp_path / "evil.pth"
    torch.save({"state_dict": Payload()}, path)
    with pytest.raises(ConfigError, match="not a weights-only"):
        AbsolutePoseNet(frames=1, head_width=8, pretrained_backbone=str(path))
    assert not marker.exists()


def test_augmentation_same_on_frames_different_across_samples():
    torch.manual_seed(0)
    augmentation = WindowAugmentation(crop=32)
    frame = torch.rand(1, 1, 3, 48, 64)
    images = frame.expand(4, 3, 3, 48, 64).contiguous()
    out = augmentation(images, train=True)
    assert out.shape == (4, 3, 3, 32, 32)
    torch.testing.assert_close(out[:, 0], out[:, 1])  # one parameter set per sample
    torch.testing.assert_close(out[:, 0], out[:, 2])
    assert not torch.allclose(out[0, 0], out[1, 0])  # different across samples
    evaluation = augmentation((images * 255).to(torch.uint8), train=False)
    torch.testing.assert_close(evaluation, augmentation((images * 255).to(torch.uint8), train=False))
    # The centre crop of a 48×64 image to 32×32 keeps rows 8-39 and columns 16-47.
    expected = (images * 255).to(torch.uint8)[:, :, :, 8:40, 16:48].float() / 255
    torch.testing.assert_close(evaluation, expected)


def test_hue_rotation_shifts_the_hsv_hue_by_the_drawn_angle():
    torch.manual_seed(0)
    # Colours away from the cube's faces, so that no channel is clipped by a 7° rotation.
    images = torch.rand(64, 3, 8, 8) * 0.6 + 0.2
    augmentation = RandomHueRotation((-0.02, 0.02))
    out = augmentation(images)
    turns = augmentation._params["hue_factor"]
    assert turns.abs().max() <= 0.02 and turns.std() > 0.005  # kornia's sampling, one angle per image
    hue_in, hue_out = kornia.color.rgb_to_hsv(images)[:, 0], kornia.color.rgb_to_hsv(out)[:, 0]
    shift = torch.remainder(hue_out - hue_in + math.pi, 2 * math.pi) - math.pi
    error_deg = torch.rad2deg(shift - 2 * math.pi * turns[:, None, None]).abs()
    # HSV's hue is a hexagonal angle, the rotation a circular one: equal on average, a degree or so apart at most.
    assert error_deg.median() < 0.3 and error_deg.max() < 2.0
    torch.testing.assert_close(out.mean(1), images.mean(1))  # the rotation keeps the mean of R, G and B
    grey = torch.full((2, 3, 4, 4), 0.4)
    torch.testing.assert_close(RandomHueRotation((0.1, 0.1))(grey), grey)
    # A positive shift turns red towards green (HSV's direction); a third of a turn maps red onto green.
    red = torch.zeros(1, 3, 1, 1)
    red[0, 0] = 1.0
    torch.testing.assert_close(RandomHueRotation((1 / 3, 1 / 3))(red).flatten(), torch.tensor([0.0, 1.0, 0.0]),
                               atol=1e-6, rtol=0)


def test_datamodule_batches_and_statistics(tiny_scenes):
    datamodule = pose_datamodule(str(tiny_scenes), short_side=48, crop=32, batch_size=4, num_workers=0)
    datamodule.setup("fit")
    assert datamodule.statistics is not None
    assert list((tiny_scenes / ".vipr-cache").glob("statistics-*.json"))  # kept beside the data
    batch = next(iter(datamodule.train_dataloader()))
    assert batch["images"].shape == (4, 3, 3, 48, 48) and batch["images"].dtype == torch.uint8
    assert batch["positions"].shape == (4, 4, 3) and batch["quaternions"].shape == (4, 4, 4)
    # Validation is the held-out tail of the training sequence (3 of its 30 frames would be
    # too few for a window, so 10 % of 30 keeps the sequence whole).
    train, validation = split_holdout(datamodule._read("train"), 0.2)
    assert len(train[0]) == 24 and len(validation[0]) == 6
    assert train[0].images[-1] != validation[0].images[0]


def test_datamodule_rejects_bad_settings(tmp_path):
    with pytest.raises(ConfigError, match="short_side"):
        pose_datamodule(str(tmp_path), short_side=32, crop=64)
    with pytest.raises(ConfigError, match="image_frames"):
        pose_datamodule(str(tmp_path), image_frames=[0, 4])


def test_fit_then_test_writes_the_stage_artifacts(tiny_scenes, tmp_path):
    run = tmp_path / "run"
    args = ["--config", str(CONFIGS / "apr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(tiny_scenes), "--dataset.short_side", "48", "--dataset.crop", "32",
            "--model.head_width", "64", "--trainer.default_root_dir", str(run)]
    assert main(["fit", *args]) == 0
    checkpoint = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert checkpoint["vipr_stage"] == "apr"
    assert (run / "config.yaml").is_file()
    assert main(["test", *args, "--ckpt_path", str(run / "checkpoints" / "last.ckpt")]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["method"] == "apr" and metrics["frames"] > 0
    assert set(metrics["sequences"]) == {"scene/seq-02"}
    lines = (run / "predictions" / "test.csv").read_text().splitlines()
    assert lines[0] == "sequence,frame,x,y,z,qw,qx,qy,qz" and len(lines) == metrics["frames"] + 1
    model = APRModule.load_from_checkpoint(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert bool(model.has_statistics)  # normalisation travels with the weights


def test_apr_learns_a_small_batch(synthetic_root):
    """A few optimiser steps on one batch of synthetic frames cut the loss: the wiring can learn."""
    torch.manual_seed(0)
    datamodule = pose_datamodule(str(synthetic_root), short_side=48, crop=48, batch_size=8, num_workers=0,
                                augment=False)
    datamodule.setup("fit")
    model = APRModule(head_width=64, dropout=0.0, learning_rate=1e-3)
    model.set_statistics(datamodule.statistics)
    batch = next(iter(datamodule.train_dataloader()))
    batch["images"] = datamodule.augmentation(batch["images"], train=False)
    optimizer = model.configure_optimizers()
    losses = []
    for _ in range(25):
        loss, *_ = model._step(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss))
    assert losses[-1] < 0.5 * losses[0]


def test_batchnorm_recalibration_matches_batch_statistics(synthetic_root):
    """After recalibration, eval mode reproduces what batch statistics give on the same batch."""
    from types import SimpleNamespace

    datamodule = pose_datamodule(str(synthetic_root), short_side=48, crop=48, batch_size=128, num_workers=0,
                                augment=False)
    datamodule.setup("fit")
    model = APRModule(head_width=32, dropout=0.0, batchnorm_batches=1)
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.fill_(100.0)  # stale statistics
    model._trainer = SimpleNamespace(datamodule=datamodule)
    batch = next(iter(datamodule.train_dataloader()))  # the only batch
    images = datamodule.augmentation(batch["images"], train=False)
    with torch.no_grad():
        model.train()
        p_batch, _ = model(images)
        model.recalibrate_batchnorm()
        model.eval()
        p_eval, _ = model(images)
    assert not model.training
    torch.testing.assert_close(p_eval, p_batch, rtol=0.05, atol=0.05)
