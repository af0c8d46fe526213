"""The PE's relative inputs and longer context, the spread validation split, and reports over seeds."""

from __future__ import annotations

import json

import pytest
import torch

from vipr.core.errors import ConfigError
from vipr.core.geometry import orientation_error_deg, quaternion_normalize, relative_pose
from vipr.data.datamodule import WINDOW_SIZE, split_holdout
from vipr.data.records import Sequence
from vipr.stages.pe_inputs import WindowPredictions, context_rows, gather_context
from vipr.nets.pe import relative_pose_votes
from vipr.runs.report import seed_report
from vipr.stages.pe import PEModule


def track(frames: int, seed: int = 0):
    torch.manual_seed(seed)
    p = torch.randn(2, frames + 1, 3, dtype=torch.float64).cumsum(1)
    q = quaternion_normalize(torch.randn(2, frames + 1, 4, dtype=torch.float64))
    dp, dq = relative_pose(p[:, :-1], q[:, :-1], p[:, 1:], q[:, 1:])
    return p[:, :frames], q[:, :frames], dp, dq


def test_votes_are_zero_for_exact_poses_and_show_an_error_of_the_centre():
    p, q, dp, dq = track(7)
    votes = relative_pose_votes(p, q, dp, dq)
    assert votes.shape == (2, 7, 10)
    assert votes[..., :6].abs().max() < 1e-9
    assert torch.equal(votes[..., 9], torch.ones(2, 7))
    # An APR position off by δ at t only: every other frame votes -δ.
    shifted = p.clone()
    shifted[:, 3] += torch.tensor([0.5, -0.2, 0.1], dtype=torch.float64)
    votes = relative_pose_votes(shifted, q, dp, dq)
    expected = -torch.tensor([0.5, -0.2, 0.1], dtype=torch.float64)
    for j in (0, 1, 2, 4, 5, 6):
        torch.testing.assert_close(votes[:, j, :3], expected.expand(2, 3))
    # An APR orientation off at t only: the other frames' rotation votes undo it.
    small = quaternion_normalize(torch.tensor([1.0, 0.05, 0.0, 0.0], dtype=torch.float64))
    from vipr.core.geometry import quaternion_multiply

    turned = q.clone()
    turned[:, 3] = quaternion_multiply(q[:, 3], small.expand(2, 4))
    votes = relative_pose_votes(p, turned, dp, dq)
    torch.testing.assert_close(votes[:, 0, 3:6], torch.tensor([[-0.1, 0.0, 0.0]] * 2, dtype=torch.float64), atol=1e-3,
                               rtol=0)


def test_missing_frames_are_zero_and_do_not_move_the_path():
    p, q, dp, dq = track(5)
    valid = torch.tensor([[0.0, 1, 1, 1, 1], [0.0, 0, 1, 1, 0]], dtype=torch.float64)
    dp_bad = dp.clone()
    dp_bad[valid == 0] = 1e3
    votes = relative_pose_votes(p, q, dp_bad, dq, valid)
    assert votes[valid == 0].abs().max() == 0
    assert votes[valid == 1][..., :6].abs().max() < 1e-9


def predictions(layout: dict[str, list[int]]) -> WindowPredictions:
    names = [name for name, starts in layout.items() for _ in starts]
    starts = torch.tensor([start for starts in layout.values() for start in starts])
    n = len(names)
    values = torch.arange(n, dtype=torch.float32)[:, None, None].expand(n, 3, 3).clone()
    return WindowPredictions(sequences=names, starts=starts, p=values, q=torch.ones(n, 3, 4), dp=values.clone(),
                             dq=torch.ones(n, 3, 4))


def test_context_rows_stop_at_sequence_ends_and_missing_windows():
    table = predictions({"a": [0, 1, 2, 3, 5, 6], "b": [0, 1]})
    rows = context_rows(table, 5)
    assert rows[0].tolist() == [-1, -1, 0, 1, 2]
    assert rows[2].tolist() == [0, 1, 2, 3, -1]  # start 4 is missing: nothing beyond it either
    assert rows[4].tolist() == [-1, -1, 4, 5, -1]  # start 5: its left neighbour 4 is missing
    assert rows[6].tolist() == [-1, -1, 6, 7, -1]  # another sequence is never a neighbour
    gathered = gather_context(table, rows)
    assert gathered["p"].shape == (8, 5, 3) and gathered["valid"][2].tolist() == [1, 1, 1, 1, 0]
    # Each context frame is its window's centre prediction.
    assert gathered["p"][1, :, 0].tolist()[1:] == [0.0, 1.0, 2.0, 3.0]


def test_relative_pe_starts_as_the_apr_and_refuses_bad_contexts():
    pe = PEModule(inputs="relative", context=5)
    p, q, dp, dq = (value.float() for value in track(5))
    p_t, q_t = pe.estimate(p, q, dp, dq)
    torch.testing.assert_close(p_t, p[:, 2])
    assert orientation_error_deg(q_t, q[:, 2]).max() < 1e-2
    with pytest.raises(ConfigError, match="relative"):
        PEModule(context=5)
    with pytest.raises(ConfigError, match="odd"):
        PEModule(inputs="relative", context=4)
    with pytest.raises(ValueError, match="5 context frames"):
        pe.estimate(p[:, :3], q[:, :3], dp[:, :3], dq[:, :3])


def sequence(frames: int) -> Sequence:
    from pathlib import Path

    return Sequence(name="scene/seq-01", scene="scene", camera="cam0",
                    images=tuple(Path(f"frame-{i:06d}.png") for i in range(frames)),
                    positions=torch.zeros(frames, 3, dtype=torch.float64),
                    quaternions=torch.tensor([[1.0, 0, 0, 0]] * frames, dtype=torch.float64))


def test_holdout_segments_spread_along_the_sequence():
    train, validation = split_holdout([sequence(300)], 0.1, 3)
    held = [[int(path.stem.split("-")[1]) for path in piece.images] for piece in validation]
    assert [(piece[0], piece[-1]) for piece in held] == [(90, 99), (190, 199), (290, 299)]
    kept = [int(path.stem.split("-")[1]) for piece in train for path in piece.images]
    assert sorted(kept + [frame for piece in held for frame in piece]) == list(range(300))
    names = [piece.name for piece in train + validation]
    assert len(set(names)) == len(names) and names[0] == "scene/seq-01[0:90]"
    # One segment is the tail, under the sequence's own name.
    train, validation = split_holdout([sequence(300)], 0.1, 1)
    assert [len(piece) for piece in train + validation] == [270, 30]
    assert validation[0].name == "scene/seq-01"
    # Fewer, longer pieces where three would each be shorter than a window.
    train, validation = split_holdout([sequence(60)], 0.15, 3)
    assert len(validation) == 2 and all(len(piece) >= WINDOW_SIZE for piece in validation)


def test_seed_report_gives_mean_sd_and_the_seeds_that_improved(tmp_path):
    def report(apr, vipr, degrees):
        return {"dataset": "tiny", "improvement_percent": 100 * (apr - vipr) / apr,
                "methods": {"apr": {"overall": {"position_median_m": apr, "orientation_median_deg": degrees}},
                            "vipr_paper": {"overall": {"position_median_m": vipr, "orientation_median_deg": degrees - 1}}}}

    result = seed_report({0: report(1.0, 0.8, 5.0), 1: report(1.0, 1.1, 6.0), 2: report(2.0, 1.0, 7.0)}, tmp_path)
    assert result["methods"]["apr"]["position_median_m"]["mean"] == pytest.approx(4 / 3)
    assert result["methods"]["vipr_paper"]["orientation_median_deg"]["sd"] == pytest.approx(1.0)
    assert result["improvement_percent"]["values"] == pytest.approx([20.0, -10.0, 50.0])
    assert result["improved"] == 2
    assert json.loads((tmp_path / "report.json").read_text())["seeds"] == [0, 1, 2]
    assert "improved in 2 of 3 seeds" in (tmp_path / "report.md").read_text()


@torch.inference_mode()
def test_each_frame_is_encoded_once_and_gives_the_windows_poses(synthetic_root, tmp_path):
    """The PE's inputs from an APR without a temporal model: every frame through the encoder once,
    the same poses as the APR run on each window."""
    from datasets import pose_datamodule
    from vipr.stages.pe_inputs import compute_window_predictions
    from vipr.flow.settings import FlowSettings
    from vipr.stages.apr import APRModule
    from vipr.stages.rpr import RPRModule

    frames = pose_datamodule(str(synthetic_root), image_frames=[0, 1, 2], short_side=32, crop=None, batch_size=8,
                             num_workers=0, validation="none", cache_dir=str(tmp_path / "cache"),
                             flow=FlowSettings(backend="dis", options={"preset": "ultrafast"}))
    frames.setup("test")
    torch.manual_seed(0)
    apr, rpr = APRModule(backbone="resnet18", head_width=16).eval(), RPRModule().eval()
    encoded = []
    apr.network.encoder.register_forward_hook(lambda module, inputs, output: encoded.append(len(output)))
    loader = frames._loader("test", shuffle=False)
    predictions = compute_window_predictions(apr, rpr, loader, frames.augmentation, torch.device("cpu"), progress=False)
    windows = len(predictions)
    assert sum(encoded) == windows + 2 * len(frames.sequences["test"])  # each frame once
    row = 0
    for batch in loader:
        p, q = apr(frames.augmentation(batch["images"], train=False))
        torch.testing.assert_close(predictions.p[row:row + len(p)], p, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(predictions.q[row:row + len(q)], q, rtol=1e-4, atol=1e-4)
        row += len(p)
    assert row == windows


def test_a_missing_dataset_names_the_preset_that_fits_it(tmp_path):
    from vipr.core.errors import DataError
    from datasets import pose_datamodule

    for name, expected in (("industry3", "vipr synth --preset industry3 --out"), ("mine", "presets: quickstart")):
        datamodule = pose_datamodule(str(tmp_path / "data" / name), num_workers=0)
        with pytest.raises(DataError, match=expected):
            datamodule.setup("fit")


def test_timestamps_decide_frame_gaps_where_a_stream_has_them(tmp_path):
    from vipr.data.validation import frame_gaps, timestamp_gaps

    # Nanosecond file names of a 20 Hz recording jitter by a few milliseconds: no gap there.
    times = torch.tensor([0.0, 0.051, 0.099, 0.152, 0.2, 0.35, 0.401], dtype=torch.float64)
    paths = [tmp_path / f"{int(1e9 * (100 + t))}.png" for t in times.tolist()]
    problems = timestamp_gaps(paths, times)
    assert len(problems) == 1 and problems[0].startswith(f"{paths[5]}: about 2 frame(s) missing")
    assert frame_gaps(paths)  # the file names alone would flag the jitter
    backwards = timestamp_gaps(paths[:3], torch.tensor([0.0, 0.05, 0.05], dtype=torch.float64))
    assert len(backwards) == 1 and "does not follow" in backwards[0]


def test_the_paper_pipeline_reports_the_papers_pe_as_vipr_paper_and_the_projects_beside_it():
    import yaml
    from pathlib import Path

    configs = Path(__file__).parents[2] / "configs"
    assert yaml.safe_load((configs / "pe_industry3.yaml").read_text())["recipe"] == "recipes/paper/pe.yaml"
    paper = yaml.safe_load((configs / "recipes" / "paper" / "pe.yaml").read_text())
    assert paper["model"]["init_args"]["residual"] is False and paper["data"]["init_args"]["remedy"] == "none"
    plan = yaml.safe_load((configs / "pipelines" / "paper.yaml").read_text())
    assert "arguments" not in plan["pe"] and plan["pe_project"]["arguments"][1] == "true"
    # The method names follow from the settings: the paper's PE, the paper's inputs with the
    # project's residual, and the vote PE (with and without the remedy).
    names = []
    for module, remedy in ((PEModule(residual=False), "none"), (PEModule(residual=True), "augmented"),
                           (PEModule(inputs="relative", context=5), "augmented"),
                           (PEModule(inputs="relative", context=5), "none")):
        module._inputs_settings = lambda remedy=remedy: {"remedy": remedy}
        names.append(module.method)
    assert names == ["vipr_paper", "vipr_project", "pe_votes", "pe_votes_no_remedy"]
    assert PEModule(method="mine").method == "mine"
    assert PEModule(inputs="relative", context=31).lookahead_frames == 17 and PEModule().lookahead_frames == 2


def test_a_data_error_before_training_leaves_no_run_folder(tmp_path, capsys):
    from pathlib import Path

    from vipr.orchestration.cli import main

    configs = Path(__file__).parents[2] / "configs"
    run = tmp_path / "runs" / "apr"
    assert main(["fit", "--config", str(configs / "apr_quickstart.yaml"), "--dataset.root", str(tmp_path / "missing"),
                 "--trainer.default_root_dir", str(run)]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert not run.exists()
    # A folder that was there before (an earlier run, a resume) is left alone.
    run.mkdir(parents=True)
    (run / "notes.txt").write_text("mine")
    assert main(["fit", "--config", str(configs / "apr_quickstart.yaml"), "--dataset.root", str(tmp_path / "missing"),
                 "--trainer.default_root_dir", str(run)]) == 2
    assert (run / "notes.txt").read_text() == "mine"
