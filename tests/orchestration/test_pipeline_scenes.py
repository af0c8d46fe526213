"""`vipr pipeline --config configs/7scenes.yaml`: one model per scene, a report with a row per scene.

The data is the tiny synthetic warehouse rewritten in the released 7-Scenes layout: two scene
folders, colour frames in the released 4:3 shape (at 64×48 rather than 640×480, and the
pipeline's 256/224 resize and crop scaled to 48/40 with them, so that the sixteen runs stay
small), no intrinsics file, comment lines in the split files and the released 65535 depth holes. The APR's ImageNet GoogLeNet comes through torchvision's weight enum
from the torch hub cache tests/conftest.py pre-seeds.
"""

import json
import shutil
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torchvision

from vipr.core.weights import hub_cache_file
from vipr.orchestration.cli import main
from vipr.orchestration.plan import read_plan

CONFIGS = Path(__file__).parents[2] / "configs"
SCENES = ("chess", "fire")
SIZE = (64, 48)
# The 7-Scenes dataset section's resize and crop (256, 224), scaled down with the frames.
SMALL = ["--dataset.short_side", "48", "--dataset.crop", "40",
         "--dataset.flow.short_side", "48", "--dataset.flow.crop", "40"]


def released_layout(synthetic: Path, out: Path) -> Path:
    """``synthetic``'s one scene copied into the scene folders of SCENES as the released 7-Scenes has
    them; the second scene keeps the first 32 frames of each sequence, so that the scenes differ."""
    source = next(path for path in synthetic.iterdir() if (path / "TrainSplit.txt").is_file())
    for scene, frames in zip(SCENES, (None, 32)):
        target = out / scene
        for sequence in sorted(source.glob("seq-*")):
            (target / sequence.name).mkdir(parents=True)
            for path in sorted(sequence.iterdir()):
                if frames is not None and int(path.name.split(".")[0].split("-")[1]) >= frames:
                    continue
                if path.name.endswith(".color.png"):
                    image = cv2.resize(cv2.imread(str(path)), SIZE, interpolation=cv2.INTER_LINEAR)
                    cv2.imwrite(str(target / sequence.name / path.name), image)
                elif path.name.endswith(".depth.png"):
                    depth = cv2.resize(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), SIZE,
                                       interpolation=cv2.INTER_NEAREST)
                    depth[:40, :40] = 65535  # the released data marks missing depth so
                    cv2.imwrite(str(target / sequence.name / path.name), depth.astype(np.uint16))
                else:
                    shutil.copy(path, target / sequence.name / path.name)
        for split in ("TrainSplit.txt", "TestSplit.txt"):
            lines = (source / split).read_text().split()
            (target / split).write_text("# sequences of this split\n" + "\n".join(lines) + "\n\n")
    assert not list(out.rglob("intrinsics.json"))
    return out


@pytest.fixture(scope="module")
def scenes_run(synthetic_root, tmp_path_factory):
    folder = tmp_path_factory.mktemp("seven-scenes")
    root = released_layout(synthetic_root, folder / "7scenes")
    out = folder / "runs"
    started = time.monotonic()
    status = main(["pipeline", "--config", str(CONFIGS / "7scenes.yaml"), "--data.root", str(root),
                   "--data.scenes", "[chess, fire]", "--out", str(out), "--flow.backend", "dis",
                   "--overlay", str(CONFIGS / "overlays" / "debug.yaml"),
                   # 40 frames a sequence: the EKF's noise estimate needs a few held-out windows.
                   "--dataset.holdout_fraction", "0.3", *SMALL])
    assert status == 0
    return root, out, time.monotonic() - started


@pytest.mark.slow
def test_every_stage_runs_per_scene_and_the_report_has_a_row_per_scene(scenes_run):
    _, out, _ = scenes_run
    for scene in SCENES:
        for stage in read_plan(CONFIGS / "pipelines" / "paper.yaml"):
            assert (out / scene / stage / "done.json").is_file(), (scene, stage)
        # Each scene's runs read only that scene.
        metrics = json.loads((out / scene / "apr" / "metrics.json").read_text())
        assert metrics["dataset"]["scenes"] == [scene]
        assert all(name.startswith(scene) for name in metrics["sequences"])
    report = json.loads((out / "report.json").read_text())
    assert report["rows"] == "scene" and report["scenes"] == list(SCENES)
    assert {"posenet", "apr", "apr_lstm", "vipr_paper", "vipr_project", "e2e", "fusion_ekf", "fusion_ekf_causal",
            "pe_online"} <= set(report["methods"])
    for method in report["methods"].values():
        assert set(method["sequences"]) == set(SCENES)
        # ∅ total: the mean of the scenes' medians; the pooled row has every scene's test frames.
        assert method["mean_of_rows"]["position_median_m"] == pytest.approx(
            statistics.fmean(method["sequences"][scene]["position_median_m"] for scene in SCENES))
        assert method["overall"]["frames"] == sum(method["sequences"][scene]["frames"] for scene in SCENES)
        assert set(method["overall"]["recall"]) == {"0.05m_5deg", "0.25m_2deg", "0.5m_5deg", "5m_10deg"}
    apr, vipr = report["methods"]["apr"]["sequences"], report["methods"]["vipr_paper"]["sequences"]
    gains = [100 * (apr[s]["position_median_m"] - vipr[s]["position_median_m"]) / apr[s]["position_median_m"]
             for s in SCENES]
    assert report["improvement_percent"] == pytest.approx(statistics.fmean(gains))
    table = (out / "report.md").read_text()
    assert "| scene |" in table and "| chess |" in table and "| fire |" in table and "**∅ total**" in table
    assert "Recall" in table and "[chess](chess/report.md)" in table


def test_the_apr_started_from_torchvisions_imagenet_weights(scenes_run):
    _, out, _ = scenes_run
    assert "pretrained_backbone: imagenet" in (out / "chess" / "apr" / "config.yaml").read_text()
    # The generated file under torchvision's name in the hub cache is what the APR started from:
    # two steps at the backbone's learning rate leave its first convolution next to the file's.
    cached = torch.load(hub_cache_file(torchvision.models.get_model_weights("googlenet")["IMAGENET1K_V1"].url),
                        weights_only=True)["conv1.conv.weight"]
    state = torch.load(out / "chess" / "apr" / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    (trained,) = [value for key, value in state.items() if key.endswith("conv1.conv.weight")]
    assert (trained - cached).abs().max() < 1e-3 < (torch.randn_like(cached) * cached.std() - cached).abs().max()


def test_a_rerun_skips_every_finished_scene(scenes_run, capsys):
    root, out, _ = scenes_run
    before = (out / "report.json").read_text()
    assert main(["pipeline", "--config", str(CONFIGS / "7scenes.yaml"), "--data.root", str(root),
                 "--data.scenes", "[chess, fire]", "--out", str(out), "--flow.backend", "dis",
                 "--overlay", str(CONFIGS / "overlays" / "debug.yaml"), "--dataset.holdout_fraction", "0.3",
                 *SMALL]) == 0
    printed = capsys.readouterr().out
    assert printed.count("finished earlier, skipped") == len(SCENES) * len(read_plan(CONFIGS / "pipelines" / "paper.yaml"))
    assert json.loads((out / "report.json").read_text())["methods"] == json.loads(before)["methods"]


def test_an_unknown_scene_is_named(scenes_run, capsys):
    root, out, _ = scenes_run
    assert main(["pipeline", "--config", str(CONFIGS / "7scenes.yaml"), "--data.root", str(root),
                 "--data.scenes", "[chess, kitchen]", "--out", str(out / "other")]) == 2
    error = capsys.readouterr().err
    assert "kitchen" in error and "chess, fire" in error


def test_seeds_go_one_scene_at_a_time(tmp_path, capsys):
    assert main(["pipeline", "--config", str(CONFIGS / "7scenes.yaml"), "--data.root", str(tmp_path),
                 "--data.scenes", "[chess, fire]", "--seeds", "[0, 1]", "--out", str(tmp_path / "out")]) == 2
    assert "one scene at a time" in capsys.readouterr().err
    assert main(["pipeline", "--config", str(CONFIGS / "7scenes.yaml"), "--flow.backend", "pwc"]) == 2
    assert "flow.backend" in capsys.readouterr().err
