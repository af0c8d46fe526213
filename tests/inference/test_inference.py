"""Streaming inference: the online path gives the DataModule's window-by-window poses, frame by frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from vipr.data.datamodule import PoseDataModule
from vipr.core.images import load_rgb
from vipr.data.readers import read_sequences
from vipr.core.errors import ConfigError
from vipr.flow.settings import FlowSettings
from vipr.core.geometry import quaternion_normalize
from vipr.inference import LATENCY_FRAMES, InputSettings, StreamingViPR
from vipr.inference.predict import csv_text, output_format, stream_poses, tum_text
from vipr.orchestration.commands import is_streaming_predict
from vipr.core.images import decode_bgr, resized_rgb
from vipr.inference.frames import folder_frames, folder_images, video_frames
from vipr.inference.settings import input_settings
from vipr.stages.apr import APRModule
from vipr.stages.rpr import RPRModule
from vipr.nets.pe import PoseEstimationNet, pose_estimation_inputs

from datasets import pose_datamodule

# Small but not trivial: APR frames resized (64×48 → 53×40) and cropped, flow frames cropped.
SHORT_SIDE, CROP = 40, 32
FLOW = FlowSettings(backend="dis", options={"preset": "fast"}, short_side=None, crop=40)


class NetPE(nn.Module):
    """A PE with the PEModule contract, ``estimate(p, q, dp, dq) -> (p_t, q_t)``, on PoseEstimationNet."""

    def __init__(self):
        super().__init__()
        self.network = PoseEstimationNet()

    def estimate(self, p, q, dp, dq):
        p_t, q_t = self.network(pose_estimation_inputs(p, q, dp, dq))
        return p_t, quaternion_normalize(q_t)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def datamodule(synthetic_root, tmp_path_factory) -> PoseDataModule:
    module = pose_datamodule(str(synthetic_root), image_frames=[0, 1, 2], short_side=SHORT_SIDE, crop=CROP,
                            batch_size=8, num_workers=0, validation="none", flow=FLOW,
                            cache_dir=str(tmp_path_factory.mktemp("cache")))
    module.setup("test")
    return module


@pytest.fixture(scope="module")
def stages(datamodule):
    torch.manual_seed(0)
    apr = APRModule(head_width=64, dropout=0.0)
    apr.set_statistics(datamodule.statistics)
    return apr.eval(), RPRModule().eval(), NetPE().eval()


@pytest.fixture(scope="module")
def vipr(stages) -> StreamingViPR:
    return StreamingViPR(*stages, InputSettings(SHORT_SIDE, CROP, FLOW))


def test_decode_and_resize_give_load_rgb_bytes(synthetic_root):
    path = next(synthetic_root.glob("*/seq-*/frame-000003.color.png"))
    for short_side in (None, 40, 30):
        assert torch.equal(resized_rgb(decode_bgr(path), short_side), load_rgb(path, short_side))


def test_encoder_input_is_the_evaluation_crop(vipr, synthetic_root):
    from vipr.data.augmentation import WindowAugmentation

    path = next(synthetic_root.glob("*/seq-*/frame-000003.color.png"))
    for short_side, crop in ((40, 32), (37, 33), (48, 48)):
        vipr.settings = InputSettings(short_side, crop, FLOW)
        expected = WindowAugmentation(crop)(load_rgb(path, short_side)[None, None], train=False)[0]
        assert torch.equal(vipr.encoder_input(decode_bgr(path)), expected)
    vipr.settings = InputSettings(SHORT_SIDE, CROP, FLOW)


@pytest.mark.parametrize("overlap", [True, False], ids=["overlap", "sequential"])
@torch.inference_mode()
def test_streaming_equals_the_window_computation(datamodule, stages, overlap):
    """Each pose equals APR, RPR (zones from the flow cache) and PE run on that frame's window as training batches them."""
    apr, rpr, pe = stages
    sequence = datamodule.sequences["test"][0]
    expected = {}
    for batch in datamodule.test_dataloader():
        p, q = apr(datamodule.augmentation(batch["images"], train=False))
        dp, dq = rpr(batch["zones"])
        p_t, q_t = pe.estimate(p, q, dp, dq)
        for row, name in enumerate(batch["sequence"]):
            if name == sequence.name:
                expected[int(batch["start"][row]) + 1] = (p_t[row], q_t[row])

    folder = sequence.images[0].parent
    assert folder_images(folder) == list(sequence.images)
    vipr = StreamingViPR(*stages, InputSettings(SHORT_SIDE, CROP, FLOW), overlap=overlap)
    results = stream_poses(vipr, folder_frames(folder, fps=10.0))
    assert [frame.index for frame, _ in results] == list(range(1, len(sequence) - LATENCY_FRAMES))
    assert sorted(expected) == [frame.index for frame, _ in results]
    for frame, pose in results:
        torch.testing.assert_close(pose.position, expected[frame.index][0], rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(pose.quaternion, expected[frame.index][1], rtol=1e-4, atol=1e-4)
    # Each frame went through the encoder once and each pair through the flow once.
    assert vipr.frames_seen == len(sequence)


@torch.inference_mode()
def test_streaming_with_a_longer_pe_context_equals_the_offline_context(datamodule, stages):
    """A PE over 5 frames: each streamed pose is the PE on the centre predictions of the 5 windows
    around it, gathered as the PE's DataModule gathers them for training and testing."""
    from vipr.stages.pe_inputs import WindowPredictions, context_rows, gather_context
    from vipr.stages.pe import PEModule

    apr, rpr, _ = stages
    torch.manual_seed(1)
    pe = PEModule(inputs="relative", context=5).eval()
    for parameter in pe.network.head[-1].parameters():
        nn.init.normal_(parameter, std=0.1)  # not the zero correction it starts from
    sequence = datamodule.sequences["test"][0]
    parts = {"sequences": [], "starts": [], "p": [], "q": [], "dp": [], "dq": []}
    for batch in datamodule.test_dataloader():
        p, q = apr(datamodule.augmentation(batch["images"], train=False))
        dp, dq = rpr(batch["zones"])
        keep = [row for row, name in enumerate(batch["sequence"]) if name == sequence.name]
        parts["sequences"] += [sequence.name] * len(keep)
        for name, value in (("starts", batch["start"]), ("p", p), ("q", q), ("dp", dp), ("dq", dq)):
            parts[name].append(value[keep])
    predictions = WindowPredictions(sequences=parts["sequences"],
                                    **{name: torch.cat(parts[name]) for name in list(parts)[1:]})
    inputs = gather_context(predictions, context_rows(predictions, 5))
    p_t, q_t = pe.estimate(inputs["p"], inputs["q"], inputs["dp"], inputs["dq"], inputs["valid"])
    expected = {int(start) + 1: (p_t[row], q_t[row]) for row, start in enumerate(predictions.starts)
                if bool(inputs["valid"][row].all())}

    vipr = StreamingViPR(apr, rpr, pe, InputSettings(SHORT_SIDE, CROP, FLOW), overlap=False)
    assert vipr.latency == LATENCY_FRAMES + 2
    results = stream_poses(vipr, folder_frames(sequence.images[0].parent, fps=10.0))
    assert [frame.index for frame, _ in results] == sorted(expected) == list(range(3, len(sequence) - 4))
    for frame, pose in results:
        torch.testing.assert_close(pose.position, expected[frame.index][0], rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(pose.quaternion, expected[frame.index][1], rtol=1e-4, atol=1e-4)


def quickstart_stages(tmp_path, pe: str = "pe_votes"):
    """Untrained APR, RPR and PE (the vote PE by default: the window PE with a long context) as the
    shipped quickstart configs build them, and their input settings."""
    from vipr.orchestration.lightning_cli import run_lightning_cli

    configs = Path(__file__).parents[2] / "configs"
    clis = {stage: run_lightning_cli(["--config", str(configs / f"{stage}_quickstart.yaml"),
                                      "--trainer.default_root_dir", str(tmp_path / stage)], run=False)
            for stage in ("apr", "rpr", pe)}
    clis["pe"] = clis[pe]
    dataset = clis["apr"].datamodule.dataset
    settings = InputSettings(dataset.short_side, dataset.crop, clis["rpr"].datamodule.dataset.flow)
    return clis["apr"].model.eval(), clis["rpr"].model.eval(), clis["pe"].model.eval(), settings


@torch.inference_mode()
def test_streaming_at_the_quickstart_configuration_equals_window_by_window(synthetic_root, tmp_path):
    """The shipped quickstart stages (ResNet-18 on whole frames, per-image normalisation, the vote PE
    over 31 windows' centre predictions): each streamed pose equals the pose computed with nothing
    reused, every one of its windows from its own four frames."""
    from vipr.inference.window import WindowViPR

    torch.manual_seed(2)
    apr, rpr, pe, settings = quickstart_stages(tmp_path)
    apr.network.regressor.position_mean.copy_(torch.tensor([4.0, -2.0, 1.5]))
    apr.network.regressor.position_scale.fill_(2.5)
    for parameter in pe.network.head[-1].parameters():
        nn.init.normal_(parameter, std=0.1)  # not the zero correction it starts from
    vipr = StreamingViPR(apr, rpr, pe, settings)
    assert vipr.context > 3  # the path that runs only the centre head
    half = vipr.context // 2
    folder = read_sequences(synthetic_root, "7scenes", "test")[0].images[0].parent
    frames = [decode_bgr(path) for path in folder_images(folder)]
    results = stream_poses(vipr, folder_frames(folder, fps=10.0))
    assert [frame.index for frame, _ in results] == list(range(half + 1, len(frames) - half - 2))
    window = WindowViPR(apr, rpr, pe, settings, vipr.flow_backend)
    # The first pose, one in the middle and the last (each reference pose costs K windows).
    for frame, pose in (results[0], results[len(results) // 2], results[-1]):
        t = frame.index
        p_t, q_t = window.estimate(frames[t - half - 1:t + half + 3])
        torch.testing.assert_close(pose.position, p_t[0], rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(pose.quaternion, q_t[0], rtol=1e-4, atol=1e-4)


def test_first_pose_comes_with_the_fourth_frame(vipr, synthetic_root):
    frames = [decode_bgr(path) for path in sorted(synthetic_root.glob("*/seq-01/*.color.png"))[:5]]
    vipr.reset()
    poses = [vipr.push(frame) for frame in frames]
    assert poses[:3] == [None, None, None]
    assert [pose.frame for pose in poses[3:]] == [1, 2]
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8 BGR"):
        vipr.push(frames[0].astype(np.float32))


def test_outputs_tum_xyzw_and_csv_wxyz(vipr, synthetic_root, tmp_path):
    folder = next(synthetic_root.glob("*/seq-01"))
    results = stream_poses(vipr, folder_frames(folder, fps=10.0))
    tum = [line.split() for line in tum_text(results).splitlines() if not line.startswith("#")]
    csv = [line.split(",") for line in csv_text(results, "seq-01").splitlines()]
    assert csv[0] == ["sequence", "frame", "x", "y", "z", "qw", "qx", "qy", "qz"]
    assert len(tum) == len(csv) - 1 == len(results)
    frame, pose = results[0]
    w, x, y, z = pose.quaternion.tolist()
    assert float(tum[0][0]) == pytest.approx(frame.index / 10.0)
    assert [float(value) for value in tum[0][4:]] == pytest.approx([x, y, z, w], abs=1e-6)
    assert csv[1][:2] == ["seq-01", str(frame.index)]
    assert [float(value) for value in csv[1][5:]] == pytest.approx([w, x, y, z], abs=1e-5)
    with pytest.raises(ConfigError, match=r"--out poses\.json: unknown suffix"):
        output_format("poses.json")


def test_video_gives_the_folder_poses_of_its_frames(vipr, synthetic_root, tmp_path):
    """A lossless video of the frames (FFV1, else MJPG) streams like the folder."""
    paths = sorted(next(synthetic_root.glob("*/seq-01")).glob("*.color.png"))[:8]
    images = [decode_bgr(path) for path in paths]
    height, width = images[0].shape[:2]
    video = tmp_path / "drive.avi"
    for codec in ("FFV1", "MJPG"):
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*codec), 10.0, (width, height))
        if writer.isOpened():
            break
    assert writer.isOpened(), "no video codec for the test video"
    for image in images:
        writer.write(image)
    writer.release()
    decoded = list(video_frames(video))
    assert [frame.index for frame in decoded] == list(range(8))
    assert decoded[2].timestamp == pytest.approx(0.2)
    from_video = stream_poses(vipr, decoded)
    assert [frame.index for frame, _ in from_video] == list(range(1, 6))
    if codec == "FFV1":  # lossless: the very same poses
        vipr.reset()
        from_images = [pose for pose in (vipr.push(image) for image in images) if pose is not None]
        for (_, video_pose), image_pose in zip(from_video, from_images):
            torch.testing.assert_close(video_pose.position, image_pose.position)


def test_settings_come_from_the_checkpoints_and_an_old_one_is_named(tmp_path):
    rpr = RPRModule()
    checkpoint = {"state_dict": rpr.state_dict(), "hyper_parameters": dict(rpr.hparams), "vipr_stage": "rpr"}
    old = tmp_path / "old.ckpt"
    torch.save(checkpoint, old)
    torch.save({**checkpoint, "vipr_stage": "apr"}, tmp_path / "old_apr.ckpt")
    with pytest.raises(ConfigError, match=r"apr_checkpoint .*old_apr\.ckpt: the checkpoint does not record"):
        input_settings(tmp_path / "old_apr.ckpt", old)
    flow = {"backend": "dis", "options": {"preset": "medium"}, "crop": None}
    torch.save({**checkpoint, "vipr_data": {"short_side": None, "crop": 64, "flow": flow}}, tmp_path / "rpr.ckpt")
    apr = tmp_path / "apr.ckpt"
    torch.save({**checkpoint, "vipr_stage": "apr", "vipr_data": {"short_side": 72, "crop": 64, "flow": None}}, apr)
    settings = input_settings(apr, tmp_path / "rpr.ckpt")
    assert (settings.short_side, settings.crop) == (72, 64)
    assert (settings.flow.backend, settings.flow.options, settings.flow.crop) == ("dis", {"preset": "medium"}, None)


def test_predict_arguments_go_to_streaming_only_without_a_config():
    assert is_streaming_predict(["--pe_checkpoint", "x.ckpt", "--images", "d", "--out", "p.tum"])
    assert is_streaming_predict(["--video=drive.avi"]) and is_streaming_predict(["--help"])
    assert not is_streaming_predict(["--config", "configs/apr_quickstart.yaml", "--ckpt_path", "last"])


def test_predict_command_refuses_missing_inputs(tmp_path, capsys):
    from vipr.orchestration.cli import main

    assert main(["predict", "--pe_checkpoint", str(tmp_path / "none.ckpt"), "--images", str(tmp_path / "nowhere"),
                 "--out", str(tmp_path / "p.tum")]) == 2
    assert "vipr: error: --images" in capsys.readouterr().err
    assert main(["predict", "--pe_checkpoint", str(tmp_path / "none.ckpt"), "--images", str(tmp_path),
                 "--out", str(tmp_path / "p.tum")]) == 2
    assert "no image files" in capsys.readouterr().err
    (tmp_path / "frame.png").write_bytes(b"")
    assert main(["predict", "--pe_checkpoint", str(tmp_path / "none.ckpt"), "--images", str(tmp_path),
                 "--out", str(tmp_path / "p.tum")]) == 2
    assert "vipr: error: pe_checkpoint" in capsys.readouterr().err


def stage_checkpoint(module, stage: str, settings: dict | None = None) -> dict:
    """A stage checkpoint as ``vipr fit`` writes it (the parts :func:`load_stage` reads)."""
    checkpoint = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams), "vipr_stage": stage}
    if settings is not None:
        checkpoint["vipr_data"] = settings
    return checkpoint


def write_stage_checkpoints(folder, datamodule, stages) -> dict:
    """APR, RPR and a PEModule (its correction head randomised, so it is not the APR's pose) naming them."""
    from vipr.stages.pe import PEModule

    apr, rpr, _ = stages
    folder.mkdir(parents=True, exist_ok=True)
    paths = {stage: folder / f"{stage}.ckpt" for stage in ("apr", "rpr", "pe")}
    settings = {"image_frames": [0, 1, 2], "short_side": SHORT_SIDE, "crop": CROP,
                "flow": {"backend": FLOW.backend, "options": FLOW.options, "short_side": FLOW.short_side,
                         "crop": FLOW.crop, "units": FLOW.units}}
    torch.save(stage_checkpoint(apr, "apr", settings), paths["apr"])
    torch.save(stage_checkpoint(rpr, "rpr", {**settings, "image_frames": []}), paths["rpr"])
    torch.manual_seed(1)
    pe = PEModule()
    torch.nn.init.normal_(pe.network.head[-1].weight, std=0.1)
    torch.save(stage_checkpoint(pe, "pe", {"apr_checkpoint": str(paths["apr"]), "rpr_checkpoint": str(paths["rpr"])}),
               paths["pe"])
    return paths


def test_predict_command_writes_the_streaming_poses(datamodule, stages, synthetic_root, tmp_path):
    from vipr.orchestration.cli import main

    paths = write_stage_checkpoints(tmp_path / "checkpoints", datamodule, stages)
    folder = next(synthetic_root.glob("*/seq-01"))
    assert main(["predict", "--pe_checkpoint", str(paths["pe"]), "--images", str(folder), "--fps", "10",
                 "--out", str(tmp_path / "poses.tum"), "--out", str(tmp_path / "poses.csv")]) == 0
    vipr = StreamingViPR.from_checkpoints(paths["pe"])
    expected = stream_poses(vipr, folder_frames(folder, fps=10.0))
    assert (tmp_path / "poses.tum").read_text() == tum_text(expected)
    assert (tmp_path / "poses.csv").read_text() == csv_text(expected, "seq-01")
    # The PE is wired in: its pose of t is not the APR's.
    features = torch.stack(list(vipr.features))[None]
    assert not torch.allclose(vipr.estimate()[0], vipr.heads(features)[0][:, 1])


@pytest.mark.parametrize("temporal", ["none", "lstm"])
def test_heads_stage_is_the_apr_forward_after_the_encoder(temporal):
    from vipr.inference.deployable import DeployedEncoder, DeployedHeads

    torch.manual_seed(3)
    apr = APRModule(head_width=32, temporal=temporal, lstm_hidden=16).eval()
    apr.network.regressor.position_mean.copy_(torch.tensor([4.0, -2.0, 1.5]))
    apr.network.regressor.position_scale.fill_(2.5)
    images = torch.rand(2, 3, 3, 32, 32)
    with torch.inference_mode():
        features = DeployedEncoder(apr)(images.flatten(0, 1)).view(2, 3, -1)
        for got, expected in zip(DeployedHeads(apr)(features), apr(images)):
            torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        # One window position alone (what streaming with a longer PE context runs) is that slice.
        for index in range(3):
            for got, expected in zip(DeployedHeads(apr).at(features, index), apr(images)):
                torch.testing.assert_close(got, expected[:, index], rtol=1e-5, atol=1e-5)


def test_predict_keeps_every_pose_so_far_and_skips_or_stops_at_a_bad_frame(datamodule, stages, synthetic_root,
                                                                         tmp_path, monkeypatch, capsys):
    import shutil

    from vipr.inference import predict as predicting
    from vipr.orchestration.cli import main

    paths = write_stage_checkpoints(tmp_path / "checkpoints", datamodule, stages)
    folder = tmp_path / "frames"
    shutil.copytree(next(synthetic_root.glob("*/seq-01")), folder)
    bad = sorted(folder.glob("*.color.png"))[10]
    bad.write_bytes(b"not a png")
    out = tmp_path / "poses.tum"
    assert main(["predict", "--pe_checkpoint", str(paths["pe"]), "--images", str(folder), "--out", str(out)]) == 2
    assert f"{bad}: not a decodable image" in capsys.readouterr().err
    # The poses before the bad frame were written as they came: complete TUM lines.
    lines = out.read_text().splitlines()
    assert lines[0].startswith("#") and [float(line.split()[0]) for line in lines[1:]] == [float(frame) for frame in range(1, 8)]
    assert all(len(line.split()) == 8 for line in lines[1:])

    assert main(["predict", "--pe_checkpoint", str(paths["pe"]), "--images", str(folder), "--out", str(out),
                 "--on_bad_frame", "skip"]) == 0
    assert "skipped frame 10" in capsys.readouterr().err
    stamps = [float(line.split()[0]) for line in out.read_text().splitlines()[1:]]
    assert 10.0 not in stamps and stamps[-1] == len(sorted(folder.glob("*.color.png"))) - 3

    # Interrupted by a signal after a few poses: those poses stay, complete.
    written = []

    def interrupt_after_three(frame, pose, original=predicting.PoseWriters.__call__):
        def call(self, frame, pose):
            original(self, frame, pose)
            written.append(frame.index)
            if len(written) == 3:
                raise KeyboardInterrupt
        return call

    monkeypatch.setattr(predicting.PoseWriters, "__call__", interrupt_after_three(None, None))
    with pytest.raises(KeyboardInterrupt):
        predicting.predict(images=str(folder), video=None, pe_checkpoint=str(paths["pe"]), outputs=[str(out)],
                           on_bad_frame="skip", progress=False)
    assert len(out.read_text().splitlines()) == 4


def test_streaming_threads_leave_the_flow_thread_a_share_of_the_cores(monkeypatch):
    from vipr.inference.streaming import streaming_threads

    monkeypatch.setattr(torch, "get_num_threads", lambda: 16)
    assert streaming_threads("cpu", overlap=True) == 8
    assert streaming_threads("cpu", overlap=False) == 16
    assert streaming_threads("cuda", overlap=True) == 16
    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)
    assert streaming_threads("cpu", overlap=True) == 1
