"""Table 1 as the paper computes it: the ∅ total row and the total improvement are means over rows."""

from __future__ import annotations

from pathlib import Path

import pytest

from vipr.core.errors import ConfigError
from vipr.runs.report import grouped_rows, improvement, markdown, pooled_improvement

# The paper's Table 1, 7-Scenes: APR-only and ViPR median position errors (m) and each row's
# improvement (%) as printed; the printed improvements come from unrounded medians.
SCENES = {"chess": (0.23, 0.22, 1.74), "fire": (0.39, 0.38, 2.56), "heads": (0.22, 0.21, 3.64),
          "office": (0.36, 0.35, 4.01), "pumpkin": (0.39, 0.37, 5.12), "red kitchen": (0.42, 0.40, 4.76),
          "stairs": (0.31, 0.31, 0.46)}


def methods_from(rows: dict[str, tuple[float, float]]) -> dict:
    def method(index: int) -> dict:
        sequences = {name: {"position_median_m": values[index], "orientation_median_deg": 10.0}
                     for name, values in rows.items()}
        mean = {key: sum(row[key] for row in sequences.values()) / len(sequences)
                for key in ("position_median_m", "orientation_median_deg")}
        # A pooled median need not be any mean of the rows'.
        return {"sequences": sequences, "mean_of_rows": mean,
                "overall": {"position_median_m": 0.5 + index, "orientation_median_deg": 9.0}}

    return {"apr": method(0), "vipr_paper": method(1)}


def test_the_total_improvement_is_the_mean_of_the_rows_improvements():
    # ViPR at APR-only × (1 − the printed improvement) reproduces the paper's rows exactly.
    rows = {name: (1.0, 1.0 - gain / 100.0) for name, (_, _, gain) in SCENES.items()}
    methods = methods_from(rows)
    assert improvement(methods) == pytest.approx(22.29 / 7) == pytest.approx(3.18, abs=0.005)
    assert pooled_improvement(methods) == pytest.approx(100 * (0.5 - 1.5) / 0.5)


def test_the_mean_row_is_the_mean_of_the_rows_medians_as_the_paper_prints_it():
    methods = methods_from({name: (apr, vipr) for name, (apr, vipr, _) in SCENES.items()})
    assert round(methods["apr"]["mean_of_rows"]["position_median_m"], 2) == 0.33  # paper: ∅ APR-only 0.33
    assert round(methods["vipr_paper"]["mean_of_rows"]["position_median_m"], 2) == 0.32  # paper: ∅ ViPR 0.32
    report = {"dataset": "7-Scenes", "methods": methods, "improvement_percent": improvement(methods)}
    table = markdown(report)
    total = next(line for line in table.splitlines() if line.startswith("| **∅ total**"))
    assert "0.33 / 10.0" in total and "0.32 / 10.0" in total
    assert total.endswith(f"{improvement(methods):+.1f} % |")
    pooled = next(line for line in table.splitlines() if line.startswith("| pooled"))
    assert "0.50 / 9.0" in pooled and "1.50 / 9.0" in pooled


def test_trajectories_are_drawn_in_the_plane_they_spread_in():
    import torch

    from vipr.runs.plots import trajectory_plane

    floor = torch.tensor([[0.0, 0.0, 1.7], [5.0, 1.0, 1.7], [9.0, 4.0, 1.71]])
    assert trajectory_plane(floor) == (0, 1)
    wall = torch.tensor([[0.1, 0.0, 0.0], [0.12, 2.0, 1.0], [0.09, 3.0, -1.0]])  # a 7-Scenes-like frame
    assert trajectory_plane(wall) == (1, 2)
    assert trajectory_plane(wall, "xz") == (0, 2) and trajectory_plane(floor, "yz") == (1, 2)
    with pytest.raises(ConfigError, match="plot plane 'xw'"):
        trajectory_plane(floor, "xw")


def test_a_report_of_many_sequences_draws_the_first_eight_in_rows_of_four(tmp_path):
    # A rig's report has dozens of test sequences (industry1: 64); one panel each made figures
    # tens of thousands of pixels long that took half a minute to write.
    import cv2
    import torch

    from vipr.runs.artifacts import MethodRun
    from vipr.runs.plots import MOST_PANELS, plot

    frames = torch.arange(5, dtype=torch.float64)
    positions = torch.stack([frames, 0.5 * frames, torch.full_like(frames, 1.7)], dim=1)
    quaternions = torch.tensor([[1.0, 0.0, 0.0, 0.0]] * 5, dtype=torch.float64)
    names = [f"run-{index:02d}" for index in range(20)]
    truth = {name: (positions, quaternions, None) for name in names}
    rows = {name: {frame: torch.cat([positions[frame] + 0.1, quaternions[frame]]) for frame in range(5)}
            for name in names}
    written = plot([MethodRun("apr", tmp_path, {}, rows)], truth, tmp_path)
    sizes = {path.name: cv2.imread(str(path)).shape[:2] for path in written}
    (tmp_path / "few").mkdir()
    few = plot([MethodRun("apr", tmp_path / "few", {}, {name: rows[name] for name in names[:4]})],
               {name: truth[name] for name in names[:4]}, tmp_path / "few")
    one_row = {path.name: cv2.imread(str(path)).shape[:2] for path in few}
    assert MOST_PANELS == 8
    # Eight panels four to a row: as wide as four and twice as high; eight error rows, not twenty.
    assert abs(sizes["trajectories.png"][1] - one_row["trajectories.png"][1]) < 60
    assert 1.7 < sizes["trajectories.png"][0] / one_row["trajectories.png"][0] < 2.3
    assert 1.6 < sizes["error_over_time.png"][0] / one_row["error_over_time.png"][0] < 2.3


def test_recall_thresholds_are_checked_and_computed_from_the_frame_errors():
    import torch

    from vipr.runs.artifacts import MethodRun
    from vipr.runs.report import thresholds_of, with_recall

    assert thresholds_of([[0.1, 10]]) == ((0.1, 10.0),)
    for bad in ([], [[0.1]], [[0.1, -1]]):
        with pytest.raises(ConfigError, match="--recall"):
            thresholds_of(bad)
    truth_positions = torch.zeros(4, 3, dtype=torch.float64)
    quaternions = torch.tensor([[1.0, 0.0, 0.0, 0.0]] * 4, dtype=torch.float64)
    # Position errors 0, 0.1, 0.2, 0.3 m; orientation exact.
    rows = {frame: torch.tensor([0.1 * frame, 0, 0, 1, 0, 0, 0], dtype=torch.float64) for frame in range(4)}
    run = MethodRun("apr", Path("apr"), {}, {"seq": rows})
    summary = {"overall": {"position_median_m": 0.15}, "sequences": {"seq": {"position_median_m": 0.15}}}
    result = with_recall(summary, run, {"seq": (truth_positions, quaternions, torch.arange(4.0))},
                         thresholds_of([[0.15, 1], [1, 1]]))
    assert result["overall"]["recall"] == {"0.15m_1deg": 0.5, "1m_1deg": 1.0}
    assert result["sequences"]["seq"]["recall"] == {"0.15m_1deg": 0.5, "1m_1deg": 1.0}


def test_a_rigs_test_streams_are_rows_per_camera():
    # The paper's Industry rows are cameras (cam #0, #1, #2): one test stream per camera.
    methods = methods_from({"hall/seq-04": (0.22, 0.16), "hall/seq-05": (0.23, 0.12)})
    table = markdown({"dataset": "industry2", "methods": methods, "improvement_percent": improvement(methods),
                      "cameras": {"hall/seq-04": "cam0", "hall/seq-05": "cam1"}})
    assert "| hall/seq-04 (cam0) | 0.22 / 10.0 | 0.16 / 10.0 | +27.3 % |" in table
    assert "| hall/seq-05 (cam1) |" in table


def test_several_test_runs_are_a_row_each_and_the_cameras_a_row_each():
    # industry1 (paper §4.1, Scenario #1): one test run per challenge, eight cameras on each.
    methods = methods_from({"h/seq-01": (0.2, 0.1), "h/seq-02": (0.4, 0.3), "h/seq-03": (1.0, 0.5),
                            "h/seq-04": (2.0, 1.5)})
    runs = {"h/seq-01": "test-cross", "h/seq-02": "test-cross", "h/seq-03": "test-volatility",
            "h/seq-04": "test-volatility"}
    cameras = {"h/seq-01": "cam0", "h/seq-02": "cam1", "h/seq-03": "cam0", "h/seq-04": "cam1"}
    for method in methods.values():
        method["runs"] = grouped_rows(method["sequences"], runs)
        method["camera_rows"] = grouped_rows(method["sequences"], cameras)
    table = markdown({"dataset": "industry1", "methods": methods, "improvement_percent": improvement(methods),
                      "cameras": cameras, "sequence_runs": runs})
    assert "| test-cross | 0.30 / 10.0 | 0.20 / 10.0 | +33.3 % |" in table
    assert "| test-volatility | 1.50 / 10.0 | 1.00 / 10.0 | +33.3 % |" in table
    assert "| cam0 (all runs) | 0.60 / 10.0 | 0.30 / 10.0 | +50.0 % |" in table
    assert "seq-01" not in table
    # ∅ total: the mean of the sequences' medians, which with the same cameras on every run is the mean of the run rows.
    assert "| **∅ total** | 0.90 / 10.0 | 0.60 / 10.0 |" in table
