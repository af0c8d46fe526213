"""The classical fusion baseline (vipr.baselines.fusion): EKF + RTS smoother over APR and RPR poses."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from vipr.baselines import ekf, fusion
from vipr.core import noise as noise_model
from vipr.baselines.fusion import fuse_runs
from vipr.core.noise import NoiseModel
from vipr.core import geometry
from vipr.core.geometry import orientation_error_deg
from vipr.orchestration import cli
from vipr.runs.artifacts import find_runs
from vipr.runs.report import build_report


# The filter and the noise model are torch (float64); these tests build their trajectories in numpy.
def so3_exp(v):
    return geometry.so3_exp(torch.as_tensor(v, dtype=torch.float64)).numpy()


def so3_log(R):
    return geometry.so3_log(torch.as_tensor(R, dtype=torch.float64)).numpy()


def matrices_to_quaternions(R):
    return geometry.matrix_to_quaternion(torch.as_tensor(R, dtype=torch.float64)).numpy()


def fuse_sequence(*args, **kwargs):
    return tuple(value.numpy() for value in ekf.fuse_sequence(*args, **kwargs))


def noise_from_residuals(absolute, relative):
    tensors = lambda runs: [tuple(torch.as_tensor(v, dtype=torch.float64) for v in run) for run in runs]  # noqa: E731
    return noise_model.noise_from_residuals(tensors(absolute), tensors(relative))


def fuse_predictions(apr, rpr, noise):
    tensors = lambda rows: {s: {f: torch.as_tensor(v, dtype=torch.float64) for f, v in r.items()} for s, r in rows.items()}  # noqa: E731
    return {name: (frames, p.numpy(), q.numpy())
            for name, (frames, p, q, _) in fusion.fuse_predictions(tensors(apr), tensors(rpr), noise).items()}


from datasets import pose_matrix, rotation, write_seven_scenes


def trajectory(count: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """A smooth drive: a circle of radius 5 m with the heading turning, pitch and roll wobbling."""
    angles = np.linspace(0.0, 1.5 * np.pi, count)
    positions = np.stack([5 * np.cos(angles), 5 * np.sin(angles), 1.5 + 0.1 * np.sin(3 * angles)], 1)
    rotations = np.stack([rotation("z", np.degrees(a) + 90) @ rotation("x", -90 + 5 * np.sin(4 * a))
                          @ rotation("y", 3 * np.cos(2 * a)) for a in angles])
    return positions, rotations


def exact_relative(positions: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dp = np.einsum("nji,nj->ni", rotations[:-1], positions[1:] - positions[:-1])  # R_nᵀ(p_{n+1} − p_n)
    dR = np.einsum("nji,njk->nik", rotations[:-1], rotations[1:])  # R_nᵀ R_{n+1}
    return dp, dR


def noisy_absolute(positions, rotations, position_std, rotation_std_deg, seed=0):
    generator = np.random.default_rng(seed)
    p = positions + generator.normal(0, position_std, positions.shape)
    R = np.stack([so3_exp(generator.normal(0, np.radians(rotation_std_deg), 3)) @ r for r in rotations])
    return p, R


def angle_errors_deg(R_hat, R):
    return np.degrees([np.linalg.norm(so3_log(a @ b.T)) for a, b in zip(R_hat, R)])


NOISE = NoiseModel(absolute_position_std=[0.5] * 3, absolute_rotation_std=float(np.radians(5.0)),
                   relative_position_std=[1e-3] * 3, relative_rotation_std=1e-4)


@pytest.mark.parametrize("lag", [0, 1, None])
def test_exact_relative_poses_make_the_fused_error_well_below_the_absolute_error(lag):
    positions, rotations = trajectory()
    p_abs, R_abs = noisy_absolute(positions, rotations, 0.5, 5.0)
    dp, dR = exact_relative(positions, rotations)
    p, R, _ = fuse_sequence(p_abs, R_abs, dp, dR, NOISE, lag=lag)
    absolute_error = np.median(np.linalg.norm(p_abs - positions, axis=1))
    fused_error = np.median(np.linalg.norm(p - positions, axis=1))
    assert absolute_error > 0.6
    assert fused_error < 0.35 * absolute_error
    assert np.median(angle_errors_deg(R, rotations)) < 0.35 * np.median(angle_errors_deg(R_abs, rotations))
    if lag is None:
        # The whole-sequence smoother averages all N absolute fixes through exact odometry.
        assert fused_error < 0.15 * absolute_error


def test_the_smoother_beats_the_causal_filter_and_bad_odometry_is_not_trusted():
    positions, rotations = trajectory()
    dp, dR = exact_relative(positions, rotations)
    error = lambda p: np.sqrt(np.mean(np.sum((p - positions) ** 2, axis=1)))  # noqa: E731
    causal, smoothed = [], []
    for seed in range(5):
        p_abs, R_abs = noisy_absolute(positions, rotations, 0.5, 5.0, seed=seed)
        causal.append(error(fuse_sequence(p_abs, R_abs, dp, dR, NOISE, lag=0)[0]))
        smoothed.append(error(fuse_sequence(p_abs, R_abs, dp, dR, NOISE, lag=None)[0]))
    # On average over noise draws: the smoother uses every fix, the causal filter only the past ones.
    assert np.mean(smoothed) < 0.7 * np.mean(causal)
    p_abs, R_abs = noisy_absolute(positions, rotations, 0.5, 5.0, seed=1)
    # Odometry far worse than the APR, and said to be so: the fusion stays near the APR's error.
    generator = np.random.default_rng(2)
    bad_dp = dp + generator.normal(0, 2.0, dp.shape)
    bad = NoiseModel(absolute_position_std=[0.5] * 3, absolute_rotation_std=float(np.radians(5.0)),
                     relative_position_std=[2.0] * 3, relative_rotation_std=1e-4)
    fused = error(fuse_sequence(p_abs, R_abs, bad_dp, dR, bad, lag=1)[0])
    assert fused < 1.1 * error(p_abs)


def test_a_validation_bias_of_the_odometry_is_removed():
    positions, rotations = trajectory()
    p_abs, R_abs = noisy_absolute(positions, rotations, 0.5, 5.0, seed=12)
    dp, dR = exact_relative(positions, rotations)
    # Every relative pose 2 cm too long forward and turned 0.2° about the optical axis.
    bias_p, bias_r = np.array([0.0, 0.0, 0.02]), np.array([0.0, 0.0, np.radians(0.2)])
    biased_dp, biased_dR = dp + bias_p, dR @ so3_exp(bias_r)
    noise = noise_from_residuals([(p_abs, R_abs, positions, rotations)], [(biased_dp, biased_dR, dp, dR)])
    np.testing.assert_allclose(noise.relative_position_bias, bias_p, atol=1e-9)
    np.testing.assert_allclose(noise.relative_rotation_bias, bias_r, atol=1e-6)
    corrected = NoiseModel(**{**NOISE.as_dict(), "relative_position_bias": list(bias_p),
                              "relative_rotation_bias": list(bias_r)})
    error = lambda noise: np.median(np.linalg.norm(  # noqa: E731
        fuse_sequence(p_abs, R_abs, biased_dp, biased_dR, noise, lag=None)[0] - positions, axis=1))
    assert error(corrected) < 0.5 * error(NOISE)


def test_an_odometry_bias_that_changes_from_piece_to_piece_is_not_removed():
    """Held-out pieces in different places: a mean the pieces share is the RPR's and is removed;
    means that differ from piece to piece (a place's, not the RPR's) are not, although their
    average is many standard errors of the pooled pairs from zero."""
    generator = torch.Generator().manual_seed(4)
    shared = torch.tensor([0.02, 0.0, -0.01])
    consistent = [shared + 0.005 * torch.randn(20, 3, generator=generator, dtype=torch.float64) for _ in range(6)]
    np.testing.assert_allclose(noise_model.transferable_mean(consistent).numpy(), shared.numpy(), atol=3e-3)
    places = torch.tensor([[0.03], [-0.02], [0.05], [-0.01], [0.04], [-0.03]], dtype=torch.float64)
    varying = [place + 0.001 * torch.randn(20, 3, generator=generator, dtype=torch.float64) for place in places]
    pooled = torch.cat(varying)
    assert float(pooled.mean(0)[0]) / (float(pooled.std(0)[0]) / len(pooled) ** 0.5) > 2.5
    assert noise_model.transferable_mean(varying).tolist() == [0.0, 0.0, 0.0]
    # The noise model removes only what transfers, and its spread is about what it removed.
    positions, rotations = trajectory()
    dp, dR = exact_relative(positions, rotations)
    p_abs, R_abs = noisy_absolute(positions, rotations, 0.5, 5.0, seed=5)
    pieces = [(dp[i * 20:(i + 1) * 20] + varying[i].numpy(), dR[i * 20:(i + 1) * 20], dp[i * 20:(i + 1) * 20],
               dR[i * 20:(i + 1) * 20]) for i in range(6)]
    noise = noise_from_residuals([(p_abs, R_abs, positions, rotations)], pieces)
    assert noise.relative_position_bias == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(noise.relative_position_std, np.sqrt((pooled ** 2).mean(0).numpy()), rtol=1e-6)
    # What did not transfer is kept as a spread: the places' means, not their sampling noise.
    np.testing.assert_allclose(noise.relative_position_bias_spread, [float(places.std())] * 3, rtol=0.02)


def test_the_spread_of_piece_means_is_what_their_sampling_does_not_explain():
    generator = torch.Generator().manual_seed(6)
    # 400 pieces of 10 pairs with per-pair spread 0.01: means whose own spread is 0.02 between pieces.
    means = 0.02 * torch.randn(400, 1, 3, generator=generator, dtype=torch.float64)
    pieces = list(means + 0.01 * torch.randn(400, 10, 3, generator=generator, dtype=torch.float64))
    np.testing.assert_allclose(noise_model.piece_bias_spread(pieces).numpy(), [0.02] * 3, rtol=0.1)
    # One mean shared by all: nothing between pieces; one piece: nothing known.
    shared = list(0.01 * torch.randn(400, 10, 3, generator=generator, dtype=torch.float64) + 0.05)
    assert float(noise_model.piece_bias_spread(shared).max()) < 0.002
    assert noise_model.piece_bias_spread(pieces[:1]).tolist() == [0.0, 0.0, 0.0]


def test_the_t_quantiles_are_students():
    # Two-sided 95 % quantiles (tables of Student's t) on both sides of the tabulated range.
    for degrees, quantile in ((1, 12.706), (5, 2.571), (10, 2.228), (11, 2.201), (20, 2.086), (60, 2.000)):
        assert noise_model.t_quantile_975(degrees) == pytest.approx(quantile, abs=2.5e-3)
    with pytest.raises(ValueError):
        noise_model.t_quantile_975(0)


def test_a_gap_restarts_from_the_absolute_pose():
    positions, rotations = trajectory(40)
    p_abs, R_abs = noisy_absolute(positions, rotations, 0.5, 5.0, seed=3)
    dp, dR = exact_relative(positions, rotations)
    dp[19] += 100.0  # a wrong link, but marked as no link: it must not be used
    connected = np.ones(39, bool)
    connected[19] = False
    p, _, _ = fuse_sequence(p_abs, R_abs, dp, dR, NOISE, lag=0, connected=connected)
    # Causal, first frame after the gap: only its own APR fix is known.
    np.testing.assert_allclose(p[20], p_abs[20], atol=1e-3)
    assert np.linalg.norm(p - positions, axis=1).max() < 3.0


def test_quaternion_sign_and_hemisphere_do_not_change_the_fusion():
    positions, rotations = trajectory(30)
    p_abs, R_abs = noisy_absolute(positions, rotations, 0.3, 3.0, seed=4)
    dp, dR = exact_relative(positions, rotations)
    q_abs, dq = matrices_to_quaternions(R_abs), matrices_to_quaternions(dR)
    generator = np.random.default_rng(5)
    sign_abs = np.where(generator.random(len(q_abs)) < 0.5, -1.0, 1.0)[:, None]
    sign_rel = np.where(generator.random(len(dq)) < 0.5, -1.0, 1.0)[:, None]
    # Unnormalised too, as the APR outputs them.
    apr = {"s": {f: np.concatenate([p_abs[f], q_abs[f]]) for f in range(30)}}
    flipped = {"s": {f: np.concatenate([p_abs[f], -2.0 * q_abs[f] if sign_abs[f] < 0 else q_abs[f]]) for f in range(30)}}
    rpr = {"s": {f: np.concatenate([dp[f], dq[f]]) for f in range(29)}}
    rpr_flipped = {"s": {f: np.concatenate([dp[f], sign_rel[f] * dq[f]]) for f in range(29)}}
    _, p1, q1 = fuse_predictions(apr, rpr, NOISE)["s"]
    _, p2, q2 = fuse_predictions(flipped, rpr_flipped, NOISE)["s"]
    np.testing.assert_allclose(p1, p2, atol=1e-9)
    np.testing.assert_allclose(q1, q2, atol=1e-9)
    assert (q1[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q1, axis=1), 1.0, atol=1e-9)
    # An x, y, z, w misread of the relative quaternions would be caught: the poses move.
    misread = {"s": {f: np.concatenate([dp[f], dq[f][[1, 2, 3, 0]]]) for f in range(29)}}
    _, _, q3 = fuse_predictions(apr, misread, NOISE)["s"]
    assert np.median(orientation_error_deg(torch.from_numpy(q3), torch.from_numpy(q1)).numpy()) > 1.0


def test_so3_log_inverts_exp_including_near_pi():
    generator = np.random.default_rng(6)
    for v in [*generator.normal(0, 1.0, (20, 3)), np.array([0.0, 0.0, np.pi - 1e-6]), np.array([1e-9, 0, 0])]:
        R = so3_exp(v)
        np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=1e-6)


def test_noise_is_estimated_from_residuals_white_and_correlated():
    positions, rotations = trajectory(400)
    generator = np.random.default_rng(7)
    # White APR errors of 0.4 m and 2°, RPR errors of 1 cm: recovered, and no correlation claimed.
    p_hat, R_hat = noisy_absolute(positions, rotations, 0.4, 2.0, seed=8)
    dp, dR = exact_relative(positions, rotations)
    dp_hat = dp + generator.normal(0, 0.01, dp.shape)
    noise = noise_from_residuals([(p_hat, R_hat, positions, rotations)], [(dp_hat, dR, dp, dR)])
    np.testing.assert_allclose(noise.absolute_position_std, 0.4, rtol=0.15)
    assert abs(np.degrees(noise.absolute_rotation_std) - 2.0) < 0.3
    np.testing.assert_allclose(noise.relative_position_std, 0.01, rtol=0.15)
    assert noise.position_correlated_fraction == 0.0
    # AR(1) errors with φ = 0.9 (as APR errors of neighbouring frames are): φ and a ≈ 1 recovered.
    errors = np.zeros((400, 3))
    for n in range(1, 400):
        errors[n] = 0.9 * errors[n - 1] + generator.normal(0, 0.4 * np.sqrt(1 - 0.81), 3)
    noise = noise_from_residuals([(positions + errors, rotations, positions, rotations)], [(dp_hat, dR, dp, dR)])
    assert 0.75 < noise.position_correlation < 0.98
    assert noise.position_correlated_fraction > 0.8


def test_apr_position_noise_has_its_own_height_figure_where_the_cameras_keep_their_height():
    """A drive on a floor (height within ±0.1 m): the APR's height error keeps its own, far smaller
    figure, and the floor's two axes share one, whatever the split of the errors between them."""
    positions, rotations = trajectory(400)
    generator = np.random.default_rng(11)
    errors = generator.normal(0, 1.0, (400, 3)) * np.array([1.2, 0.6, 0.02])
    dp, dR = exact_relative(positions, rotations)
    dp_hat = dp + generator.normal(0, 0.01, dp.shape)
    noise = noise_from_residuals([(positions + errors, rotations, positions, rotations)], [(dp_hat, dR, dp, dR)])
    floor = np.sqrt((1.2 ** 2 + 0.6 ** 2) / 2)
    np.testing.assert_allclose(noise.absolute_position_std, [floor, floor, 0.02], rtol=0.15)


def test_apr_position_noise_is_one_figure_where_the_cameras_move_in_three_dimensions():
    """A hand-held camera (height over metres): no axis is special, the three share one figure."""
    positions, rotations = trajectory(400)
    positions = positions + np.stack([np.zeros(400), np.zeros(400), np.linspace(0.0, 4.0, 400)], 1)
    generator = np.random.default_rng(12)
    errors = generator.normal(0, 1.0, (400, 3)) * np.array([1.2, 0.6, 0.02])
    dp, dR = exact_relative(positions, rotations)
    noise = noise_from_residuals([(positions + errors, rotations, positions, rotations)], [(dp, dR, dp, dR)])
    assert len(set(noise.absolute_position_std)) == 1
    np.testing.assert_allclose(noise.absolute_position_std[0], np.sqrt((1.2 ** 2 + 0.6 ** 2 + 0.02 ** 2) / 3),
                               rtol=0.15)


def test_correlated_errors_are_not_averaged_away_with_false_confidence():
    """With AR(1) APR errors, the AR(1)-aware model beats the filter that assumes white errors."""
    positions, rotations = trajectory(300)
    generator = np.random.default_rng(9)
    errors = np.zeros((300, 3))
    errors[0] = generator.normal(0, 0.5, 3)
    for n in range(1, 300):
        errors[n] = 0.95 * errors[n - 1] + generator.normal(0, 0.5 * np.sqrt(1 - 0.95**2), 3)
    _, R_abs = noisy_absolute(positions, rotations, 0.0, 1.0, seed=10)
    dp, dR = exact_relative(positions, rotations)
    dp_noisy = dp + generator.normal(0, 0.02, dp.shape)
    white = NoiseModel(absolute_position_std=[0.5] * 3, absolute_rotation_std=float(np.radians(1.0)),
                       relative_position_std=[0.02] * 3, relative_rotation_std=1e-4)
    coloured = NoiseModel(**{**white.as_dict(), "position_correlation": 0.95, "position_correlated_fraction": 1.0})
    error = lambda noise: np.median(np.linalg.norm(  # noqa: E731
        fuse_sequence(positions + errors, R_abs, dp_noisy, dR, noise, lag=1)[0] - positions, axis=1))
    assert error(coloured) < error(white)


def write_runs(tmp_path, count=24):
    """A 7-Scenes-layout test sequence, and APR/RPR run folders whose predictions are noisy/exact."""
    positions, rotations = trajectory(count)
    matrices = [pose_matrix(R, tuple(p)) for p, R in zip(positions, rotations)]
    write_seven_scenes(tmp_path / "data", {"seq-01": matrices, "seq-02": matrices}, train=["seq-01"], test=["seq-02"])
    p_abs, R_abs = noisy_absolute(positions, rotations, 0.5, 5.0, seed=11)
    q_abs = matrices_to_quaternions(R_abs)
    dp, dR = exact_relative(positions, rotations)
    dq = matrices_to_quaternions(dR)
    frames = range(1, count - 2)  # the windows' frames t, as vipr test writes them
    for run, columns, rows in (
        ("apr", "x,y,z,qw,qx,qy,qz", [[*p_abs[f], *q_abs[f]] for f in frames]),
        ("rpr", "dx,dy,dz,dqw,dqx,dqy,dqz", [[*dp[f], *dq[f]] for f in frames]),
    ):
        folder = tmp_path / run
        (folder / "predictions").mkdir(parents=True)
        with open(folder / "predictions" / "test.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["sequence", "frame", *columns.split(",")])
            writer.writerows(["scene/seq-02", f, *(f"{v:.6f}" for v in row)] for f, row in zip(frames, rows))
        errors = np.linalg.norm(p_abs[1:count - 2] - positions[1:count - 2], axis=1)
        (folder / "metrics.json").write_text(json.dumps({
            "method": run, "split": "test", "position_median_m": float(np.median(errors)),
            "orientation_median_deg": 1.0, "sequences": {}, "displacement_median_m": 0.0, "rotation_median_deg": 0.0,
            "dataset": {"root": str(tmp_path / "data"), "format": "7scenes", "scenes": None}}))
    return positions


def test_fuse_runs_writes_artifacts_that_the_report_reads(tmp_path):
    positions = write_runs(tmp_path)
    metrics = fuse_runs(tmp_path / "apr", tmp_path / "rpr", tmp_path / "fusion_ekf", noise=NOISE)
    assert metrics["method"] == "fusion_ekf" and metrics["frames"] == 21
    assert metrics["noise"]["absolute_position_std"] == [0.5] * 3
    apr_median = json.loads((tmp_path / "apr" / "metrics.json").read_text())["position_median_m"]
    assert metrics["position_median_m"] < 0.6 * apr_median
    (run,) = find_runs([tmp_path / "fusion_ekf"])
    assert run.method == "fusion_ekf"
    assert sorted(run.predictions["scene/seq-02"]) == list(range(1, 22))
    report = build_report([tmp_path / "apr", tmp_path / "rpr", tmp_path / "fusion_ekf"], tmp_path / "report",
                          name="tiny")
    assert report["methods"]["fusion_ekf"]["overall"]["position_median_m"] == pytest.approx(metrics["position_median_m"])
    report_text = (tmp_path / "report" / "report.md").read_text()
    assert "EKF, lag 1" in report_text and "inside 95 %" in report_text
    assert "position_coverage_95" in metrics and (tmp_path / "fusion_ekf" / "predictions" / "test_covariance.csv").is_file()
    # The noise model round-trips through the metrics file (--noise).
    assert NoiseModel.read(tmp_path / "fusion_ekf" / "metrics.json") == NOISE
    # The fused poses in the CSV are the truth within the filter's error.
    rows = run.predictions["scene/seq-02"]
    fused = np.array([rows[f][:3].numpy() for f in range(1, 22)])
    assert np.median(np.linalg.norm(fused - positions[1:22], axis=1)) == pytest.approx(metrics["position_median_m"], abs=1e-4)


def test_fuse_command_errors_name_the_file_and_exit_2(tmp_path, capsys):
    write_runs(tmp_path)
    (tmp_path / "empty").mkdir()
    assert cli.main(["fuse", "--apr", str(tmp_path / "empty"), "--rpr", str(tmp_path / "rpr"),
                     "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("vipr: error: ") and "empty/predictions/test.csv: no such file" in error
    (tmp_path / "noise.json").write_text(json.dumps(NOISE.as_dict()))
    assert cli.main(["fuse", "--apr", str(tmp_path / "apr"), "--rpr", str(tmp_path / "rpr"), "--out",
                     str(tmp_path / "out"), "--lag", "soon", "--noise", str(tmp_path / "noise.json")]) == 2
    assert "--lag 'soon'" in capsys.readouterr().err
    # Without --noise the noise is estimated on the validation windows: that needs the checkpoints.
    assert cli.main(["fuse", "--apr", str(tmp_path / "apr"), "--rpr", str(tmp_path / "rpr"),
                     "--out", str(tmp_path / "out"), "--dataset.root", str(tmp_path / "data")]) == 2
    assert "no checkpoints/last.ckpt" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    # With --noise it runs end to end.
    assert cli.main(["fuse", "--apr", str(tmp_path / "apr"), "--rpr", str(tmp_path / "rpr"), "--out",
                     str(tmp_path / "out"), "--noise", str(tmp_path / "noise.json"), "--dataset.root", str(tmp_path / "data"),
                     "--lag", "all"]) == 0
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["method"] == "fusion_ekf_rts"


def test_bad_prediction_files_are_named(tmp_path, capsys):
    write_runs(tmp_path)
    path = tmp_path / "rpr" / "predictions" / "test.csv"
    path.write_text(path.read_text().replace("dqw", "qw", 1))
    assert cli.main(["fuse", "--apr", str(tmp_path / "apr"), "--rpr", str(tmp_path / "rpr"), "--out",
                     str(tmp_path / "out"), "--noise", str(tmp_path / "apr" / "metrics.json")]) == 2
    # metrics.json of the APR is no noise model: named as such.
    assert "not a noise model" in capsys.readouterr().err
    (tmp_path / "noise.json").write_text(json.dumps(NOISE.as_dict()))
    assert cli.main(["fuse", "--apr", str(tmp_path / "apr"), "--rpr", str(tmp_path / "rpr"), "--out",
                     str(tmp_path / "out"), "--noise", str(tmp_path / "noise.json")]) == 2
    error = capsys.readouterr().err
    assert "rpr/predictions/test.csv: columns" in error and "expected sequence,frame,dx,dy,dz,dqw" in error
