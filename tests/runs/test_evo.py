"""evo (``evo_ape``, the evo package) reads vipr's TUM trajectories frame by frame.

The report's ``trajectories/<sequence>_<method>.tum`` and ``<sequence>_gt.tum`` and the poses of
``vipr predict`` go through the real evo_ape command line, as a user runs it: without alignment,
on the translation part, its median APE is the report's ``position_median_m``, and it pairs every
pose with the ground truth of the same frame (the timestamps are the frame indices).
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from vipr.core.geometry import median_summary, position_error, quaternion_normalize
from vipr.data.readers import read_sequences
from vipr.data.statistics import compute_statistics
from vipr.runs.artifacts import ABSOLUTE_COLUMNS, ground_truth, read_predictions
from vipr.runs.report import build_report, file_stem
from vipr.stages.metrics import PoseEvaluation

from datasets import known_poses, write_seven_scenes

# The evo_ape of the environment the tests run in (the dev extra installs it beside python).
EVO_APE = Path(sys.executable).with_name("evo_ape")


def evo_ape(reference: Path, estimate: Path, work: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    """``evo_ape tum REF EST -r trans_part --save_results`` (no alignment): its stats, and per
    associated pose its timestamp and error. evo's settings and matplotlib's caches go to a
    temporary home, never the user's."""
    home = work / "home"
    home.mkdir(parents=True, exist_ok=True)
    results = work / f"{estimate.stem}.zip"
    environment = {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
                   "XDG_CACHE_HOME": str(home / ".cache"), "MPLCONFIGDIR": str(home / "matplotlib"),
                   "MPLBACKEND": "Agg"}
    completed = subprocess.run([str(EVO_APE), "tum", str(reference), str(estimate), "--pose_relation", "trans_part",
                                "--save_results", str(results)], env=environment, capture_output=True, text=True,
                               timeout=120)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    assert "(not aligned)" in completed.stdout
    with zipfile.ZipFile(results) as archive:
        stats = json.loads(archive.read("stats.json"))
        stamps = np.load(io.BytesIO(archive.read("timestamps.npy")))
        errors = np.load(io.BytesIO(archive.read("error_array.npy")))
    return stats, stamps, errors


def write_tested_run(folder: Path, method: str, dataset: dict, truth: dict, frames_of, noise: float, seed: int) -> None:
    """A run folder as ``vipr test`` writes it (PoseEvaluation: predictions/test.csv, metrics.json)
    with the truth plus Gaussian noise as predictions, on the frames ``frames_of(count)``."""
    generator = torch.Generator().manual_seed(seed)
    evaluation = PoseEvaluation()
    for sequence, (positions, quaternions, _) in truth.items():
        frames = frames_of(len(positions))
        noisy = positions[frames] + noise * torch.randn(len(frames), 3, generator=generator, dtype=torch.float64)
        rotated = quaternion_normalize(quaternions[frames] + 0.05 * torch.randn(len(frames), 4, generator=generator,
                                                                                dtype=torch.float64))
        # At the 6 decimals of the CSV and TUM files, so that both hold exactly the evaluated poses.
        evaluation.update([sequence] * len(frames), frames, noisy.round(decimals=6), rotated,
                          positions[frames], quaternions[frames])
    evaluation.write(folder, "test", {"stage": method, "method": method, "dataset": dataset})


def test_evo_ape_of_the_report_trajectories_is_the_reports_median(tmp_path):
    poses = {"seq-01": known_poses(30), "seq-02": known_poses(30, offset=2.0), "seq-03": known_poses(23, offset=-1.0)}
    write_seven_scenes(tmp_path / "data", poses, train=["seq-01"], test=["seq-02", "seq-03"], depth=False)
    dataset = {"root": str(tmp_path / "data"), "format": "7scenes", "scenes": None}
    truth = ground_truth(dataset["root"], dataset["format"], None)
    assert sorted(truth) == ["scene/seq-02", "scene/seq-03"]
    # The APR on every frame; ViPR on the windows' frames 1 … N-3, so that evo has to pair its
    # poses with the right frames of a ground truth that covers more.
    write_tested_run(tmp_path / "apr", "apr", dataset, truth, lambda count: torch.arange(count), 0.3, seed=1)
    write_tested_run(tmp_path / "vipr", "vipr_paper", dataset, truth, lambda count: torch.arange(1, count - 2), 0.1, seed=2)
    report = build_report([tmp_path / "apr", tmp_path / "vipr"], tmp_path / "report", name="tiny")

    folder = tmp_path / "report" / "trajectories"
    for sequence, (positions, _, _) in truth.items():
        for method, first, last in (("apr", 0, len(positions)), ("vipr_paper", 1, len(positions) - 2)):
            stats, stamps, errors = evo_ape(folder / f"{file_stem(sequence)}_gt.tum",
                                            folder / f"{file_stem(sequence)}_{method}.tum", tmp_path / "evo")
            assert stats["median"] == pytest.approx(
                report["methods"][method]["sequences"][sequence]["position_median_m"], abs=1e-6)
            # Frame by frame: every pose, each at its frame index in seconds.
            assert stamps.tolist() == [float(frame) for frame in range(first, last)]
            predictions = read_predictions(tmp_path / {"vipr_paper": "vipr"}.get(method, method) / "predictions" / "test.csv",
                                           ABSOLUTE_COLUMNS)[sequence]
            expected = [position_error(predictions[frame][:3], positions[frame]).item() for frame in range(first, last)]
            np.testing.assert_allclose(errors, expected, rtol=0, atol=1e-6)


def test_evo_ape_of_vipr_predict_poses_against_the_reports_ground_truth(synthetic_root, tmp_path):
    from vipr.orchestration.cli import main
    from vipr.stages.apr import APRModule
    from vipr.stages.pe import PEModule
    from vipr.stages.rpr import RPRModule

    dataset = {"root": str(synthetic_root), "format": "7scenes", "scenes": None}
    truth = ground_truth(dataset["root"], dataset["format"], None)
    sequence = sorted(truth)[0]
    write_tested_run(tmp_path / "apr", "apr", dataset, truth, lambda count: torch.arange(count), 0.3, seed=1)
    build_report([tmp_path / "apr"], tmp_path / "report", name="synthetic")
    ground_truth_tum = tmp_path / "report" / "trajectories" / f"{file_stem(sequence)}_gt.tum"

    # Untrained stages as `vipr fit` checkpoints them (the poses mean nothing; their frames do).
    torch.manual_seed(0)
    short_side, crop = 40, 32
    apr = APRModule(head_width=64, dropout=0.0)
    apr.set_statistics(compute_statistics(read_sequences(synthetic_root, "7scenes", "train"), short_side))
    settings = {"image_frames": [0, 1, 2], "short_side": short_side, "crop": crop,
                "flow": {"backend": "dis", "options": {"preset": "fast"}, "short_side": None, "crop": 40,
                         "units": "pixels"}}
    checkpoints = {stage: tmp_path / "checkpoints" / f"{stage}.ckpt" for stage in ("apr", "rpr", "pe")}
    checkpoints["pe"].parent.mkdir()
    trained_on = {"apr_checkpoint": str(checkpoints["apr"]), "rpr_checkpoint": str(checkpoints["rpr"])}
    for stage, module, data in (("apr", apr.eval(), settings),
                                ("rpr", RPRModule().eval(), {**settings, "image_frames": []}),
                                ("pe", PEModule().eval(), trained_on)):
        torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams), "vipr_stage": stage,
                    "vipr_data": data}, checkpoints[stage])

    predicted_tum, predicted_csv = tmp_path / "poses.tum", tmp_path / "poses.csv"
    assert main(["predict", "--pe_checkpoint", str(checkpoints["pe"]), "--images", str(synthetic_root / sequence),
                 "--out", str(predicted_tum), "--out", str(predicted_csv)]) == 0
    stats, stamps, errors = evo_ape(ground_truth_tum, predicted_tum, tmp_path / "evo")

    # vipr predict gives no pose to frame 0 and the last two; evo pairs the others with their frames.
    positions = truth[sequence][0]
    frames = list(range(1, len(positions) - 2))
    assert stamps.tolist() == [float(frame) for frame in frames]
    predicted = read_predictions(predicted_csv, ABSOLUTE_COLUMNS)[Path(sequence).name]
    assert sorted(predicted) == frames
    expected = position_error(torch.stack([predicted[frame][:3] for frame in frames]), positions[frames])
    # The CSV holds 7 significant digits, the TUM files 6 decimals.
    np.testing.assert_allclose(errors, expected.numpy(), rtol=0, atol=1e-5)
    ours = median_summary(expected, torch.zeros_like(expected))["position_median_m"]
    assert stats["median"] == pytest.approx(ours, abs=1e-5)
