"""The online PE: the untrained network is the Kalman filter of its error model, its data, its
streaming and its exported step, and the covariance checks of the report."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from vipr.baselines.ekf import fuse_sequence
from vipr.core.consistency import (
    CHI2_3,
    COVARIANCE_COLUMNS,
    from_upper_triangle,
    position_consistency,
    upper_triangle,
)
from vipr.core.errors import ConfigError
from vipr.core.geometry import (
    quaternion_conjugate,
    quaternion_exp,
    quaternion_log,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_rotate,
    quaternion_to_matrix,
)
from vipr.core.noise import NoiseModel
from vipr.stages.pe_inputs import WindowPredictions
from vipr.stages.pe_tracks import StretchDataset, make_tracks, synthetic_apr_errors, synthetic_rpr_bias
from vipr.nets.online_pe import OnlineFusionNet, solve_positive_definite
from vipr.stages.online_pe import OnlinePEModule, negative_log_likelihood, pose_covariance
from vipr.methods import label, lookahead, lookahead_text
from vipr.methods import row as method

GATHER_RANK = Path(__file__).with_name("gather_rank.py")

NOISE = NoiseModel(absolute_position_std=[0.8] * 3, absolute_rotation_std=0.1, relative_position_std=[0.02] * 3,
                   relative_rotation_std=0.005, position_correlation=0.9, rotation_correlation=0.7,
                   position_correlated_fraction=0.6, rotation_correlated_fraction=0.5)


def straight_stream(steps: int = 60, seed: int = 0):
    """Camera axes aligned with the world, moving along x, exact rotations; noisy APR positions."""
    generator = torch.Generator().manual_seed(seed)
    truth = torch.zeros(1, steps, 3)
    truth[0, :, 0] = torch.arange(steps) * 0.1
    z_p = truth + 0.5 * torch.randn(1, steps, 3, generator=generator)
    identity = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(1, steps, 4).clone()
    dp = torch.zeros(1, steps, 3)
    dp[0, 1:, 0] = 0.1 + 0.01 * torch.randn(steps - 1, generator=generator)
    return z_p, identity, dp, identity.clone()


def turning_stream(steps: int = 80, seed: int = 0):
    """A camera that turns as it moves, noisy APR poses and noisy RPR steps: ``(truth p, truth q,
    z_p, z_q, dp, dq)``, each ``(T, 3)`` or ``(T, 4)``."""
    generator = torch.Generator().manual_seed(seed)
    turns = 0.05 * torch.randn(steps, 3, generator=generator)
    moves = torch.tensor([0.1, 0.0, 0.0]) + 0.02 * torch.randn(steps, 3, generator=generator)
    p, q = [torch.zeros(3)], [torch.tensor([1.0, 0.0, 0.0, 0.0])]
    for n in range(1, steps):
        p.append(p[-1] + quaternion_rotate(q[-1], moves[n]))
        q.append(quaternion_normalize(quaternion_multiply(q[-1], quaternion_exp(turns[n]))))
    p, q = torch.stack(p), torch.stack(q)
    z_p = p + 0.5 * torch.randn(steps, 3, generator=generator)
    z_q = quaternion_normalize(quaternion_multiply(quaternion_exp(0.08 * torch.randn(steps, 3, generator=generator)), q))
    dp = moves + 0.02 * torch.randn(steps, 3, generator=generator)
    dq = quaternion_normalize(quaternion_multiply(quaternion_exp(turns),
                                                  quaternion_exp(0.01 * torch.randn(steps, 3, generator=generator))))
    return p, q, z_p, z_q, dp, dq


@pytest.mark.parametrize("lookahead", [0, 1])
def test_the_untrained_network_is_the_classical_filter(lookahead):
    """Poses and variances of the untrained network against vipr.baselines.ekf at the same lag,
    on a turning camera (where the heading error moves the position) with an RPR bias removed."""
    noise = NoiseModel(absolute_position_std=[0.8, 0.6, 0.7], absolute_rotation_std=0.1,
                       relative_position_std=[0.02, 0.01, 0.03], relative_rotation_std=0.01,
                       position_correlation=0.9, rotation_correlation=0.7, position_correlated_fraction=0.6,
                       rotation_correlated_fraction=0.5, relative_position_bias=[0.01, 0.0, -0.005],
                       relative_rotation_bias=[0.001, -0.002, 0.0005])
    net = OnlineFusionNet(lookahead=lookahead)
    net.initialise(noise)
    _, _, z_p, z_q, dp, dq = turning_stream()
    with torch.no_grad():
        p, q, log_variance, _ = net(z_p[None], z_q[None], dp[None], dq[None])
    positions, rotations, covariance = fuse_sequence(z_p, quaternion_to_matrix(z_q), dp[1:], quaternion_to_matrix(dq[1:]),
                                                     noise, lag=lookahead)
    length = len(z_p) - lookahead
    assert p.shape == (1, length, 3) and log_variance.shape == (1, length, 6)
    np.testing.assert_allclose(p[0].double().numpy(), positions[:length].numpy(), atol=1e-5)
    np.testing.assert_allclose(quaternion_to_matrix(q[0]).double().numpy(), rotations[:length].numpy(), atol=1e-5)
    expected = torch.cat([torch.diagonal(covariance[:length, 0], dim1=-2, dim2=-1),
                          torch.diagonal(covariance[:length, 1], dim1=-2, dim2=-1)], dim=-1)
    np.testing.assert_allclose(log_variance[0].exp().double().numpy(), expected.numpy(), rtol=1e-4)
    # The pose's variance settles below the APR's alone: the filter averages along the RPR's path.
    assert float(log_variance.exp()[0, -1, 0]) < 0.64


def test_the_written_out_solve_is_the_linear_solve():
    generator = torch.Generator().manual_seed(0)
    factor = torch.randn(4, 6, 6, generator=generator, dtype=torch.float64)
    matrix = factor @ factor.transpose(-1, -2) + 0.1 * torch.eye(6, dtype=torch.float64)
    right = torch.randn(4, 6, 5, generator=generator, dtype=torch.float64)
    torch.testing.assert_close(solve_positive_definite(matrix, right), torch.linalg.solve(matrix, right))


def test_the_state_carries_along_the_stream_and_step_equals_forward():
    torch.manual_seed(0)
    net = OnlineFusionNet(lookahead=1, hidden=8)
    net.initialise(NOISE)
    torch.nn.init.normal_(net.head[-1].weight, std=0.1)
    z_p, z_q, dp, dq = straight_stream(20)
    with torch.no_grad():
        p, _, _, _ = net(z_p, z_q, dp, dq)
        state = net.start(z_p[:, 0], z_q[:, 0])
        stepped = []
        for n in range(1, 20):
            state, p_n, _, _ = net.step(state, z_p[:, n], z_q[:, n], dp[:, n], dq[:, n])
            stepped.append(p_n)
        # A different past gives a different present: the memory is carried.
        other = net(z_p[:, :1] + 5.0, z_q[:, :1], dp[:, :1], dq[:, :1])
    torch.testing.assert_close(torch.stack(stepped, 1), p)
    assert other[0].shape[1] == 0


def test_the_gains_stay_gains_and_training_can_move_them():
    net = OnlineFusionNet(lookahead=0)
    net.initialise(NOISE)
    z_p, z_q, dp, dq = straight_stream(30)
    p, _, _, _ = net(z_p, z_q, dp, dq, truncate=8)
    p.sum().backward()
    assert net.head[-1].weight.grad.abs().sum() > 0


def test_the_likelihood_is_the_gaussian_of_the_covariance_handed_out():
    generator = torch.Generator().manual_seed(0)
    errors, apr_error = torch.randn(5, 6, generator=generator), torch.randn(5, 6, generator=generator)
    log_variance = 0.3 * torch.randn(5, 6, generator=generator)
    weight = torch.tensor([0.3, 0.7])
    covariance = pose_covariance(log_variance, apr_error, weight)
    assert covariance.shape == (5, 2, 3, 3)
    gaussian = torch.distributions.MultivariateNormal(torch.zeros(3), covariance)
    expected = (-gaussian.log_prob(errors.view(5, 2, 3)) - 1.5 * math.log(2 * math.pi)).sum(-1).mean() / 6
    torch.testing.assert_close(negative_log_likelihood(errors, log_variance, apr_error, weight), expected)
    # Without the second hypothesis: the diagonal Gaussian of the network's variances alone.
    diagonal = 0.5 * (errors.square() * torch.exp(-log_variance) + log_variance).mean()
    torch.testing.assert_close(negative_log_likelihood(errors, log_variance, apr_error, torch.zeros(2)), diagonal)
    torch.testing.assert_close(pose_covariance(log_variance, apr_error, torch.zeros(2)),
                               torch.diag_embed(log_variance.exp().view(5, 2, 3)))


def test_the_hypothesis_weights_learn_at_their_own_rate_and_old_checkpoints_have_none():
    module = OnlinePEModule(hidden=8, fc_hidden=4, hypothesis_learning_rate=0.02)
    torch.testing.assert_close(module.apr_hypothesis, torch.full((2,), 0.5))
    network, hypothesis = module.parameter_groups()
    assert hypothesis == {"params": [module.apr_hypothesis_logit], "lr": 0.02}
    assert len(network["params"]) + 1 == len(list(module.parameters())) and network["lr"] == 3e-4
    state = module.state_dict()
    del state["apr_hypothesis_logit"]
    older = OnlinePEModule(hidden=8, fc_hidden=4)
    assert older.load_state_dict(state, strict=True) is not None
    assert float(older.apr_hypothesis.detach().max()) < 1e-9


def test_a_checkpoint_of_the_decoupled_filter_is_refused_by_name():
    state = OnlinePEModule(hidden=8, fc_hidden=4).state_dict()
    state["network.phi"] = torch.zeros(2)  # the earlier filter's one figure per block
    with pytest.raises(ConfigError, match="earlier, decoupled filter"):
        OnlinePEModule(hidden=8, fc_hidden=4).load_state_dict(state)


def test_tracks_pair_each_frame_with_the_step_into_it():
    windows_of = {}

    class Window:
        def __init__(self, start):
            self.positions = torch.arange(4 * 3, dtype=torch.float64).view(4, 3) + start
            self.quaternions = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64).repeat(4, 1)

    starts = [0, 1, 2, 5, 6]
    predictions = WindowPredictions(
        sequences=["s"] * len(starts), starts=torch.tensor(starts),
        p=torch.stack([torch.full((3, 3), float(s)) for s in starts]),
        q=quaternion_normalize(torch.ones(len(starts), 3, 4)),
        dp=torch.stack([torch.full((3, 3), 10.0 + s) for s in starts]),
        dq=quaternion_normalize(torch.ones(len(starts), 3, 4)))
    windows = [windows_of.setdefault(s, Window(s)) for s in starts]
    tracks = make_tracks(predictions, windows)
    # Two runs of consecutive windows (a held-out piece cut the stream): frames 1-3 and 6-7.
    assert [track.frames.tolist() for track in tracks] == [[1, 2, 3], [6, 7]]
    first = tracks[0]
    assert first.z_p[:, 0].tolist() == [0.0, 1.0, 2.0]
    # The step into frame 2 is the pair (1, 2): the centre pair of the window starting at 0.
    assert first.dp[:, 0].tolist() == [0.0, 10.0, 11.0]
    assert first.positions[0].tolist() == windows[0].positions[1].tolist()


def test_synthetic_apr_errors_follow_the_measured_model():
    positions = torch.zeros(4000, 3)
    quaternions = torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(4000, 1)
    sizes = []
    for seed in range(20):
        z_p, z_q = synthetic_apr_errors(positions, quaternions, torch.Generator().manual_seed(seed), NOISE)
        sizes.append(float(z_p.norm(dim=-1).pow(2).mean().sqrt()))
        assert torch.allclose(z_q.norm(dim=-1), torch.ones(4000))
    again, _ = synthetic_apr_errors(positions, quaternions, torch.Generator().manual_seed(0), NOISE)
    first, _ = synthetic_apr_errors(positions, quaternions, torch.Generator().manual_seed(0), NOISE)
    torch.testing.assert_close(again, first)
    # Each stretch's size is the measured one times a factor in [1/2, 2].
    assert 0.35 < min(sizes) and max(sizes) < 3.5 and 0.5 < np.median(sizes) / (0.8 * 3 ** 0.5) < 2.0


def test_synthetic_apr_errors_keep_the_measured_axes():
    """Per world axis as measured: a height error a hundredth of the floor's stays that small."""
    noise = NoiseModel(**{**NOISE.as_dict(), "absolute_position_std": [1.0, 0.5, 0.01]})
    positions = torch.zeros(4000, 3)
    quaternions = torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(4000, 1)
    ratios = []
    for seed in range(10):
        z_p, _ = synthetic_apr_errors(positions, quaternions, torch.Generator().manual_seed(seed), noise)
        rms = z_p.pow(2).mean(dim=0).sqrt()
        ratios.append((rms / rms[0]).tolist())
    np.testing.assert_allclose(np.median(ratios, axis=0), [1.0, 0.5, 0.01], rtol=0.25)


def test_each_synthetic_stretch_has_an_rpr_bias_of_the_pieces_spread():
    spread = dict(relative_position_bias_spread=[0.01, 0.0, 0.02], relative_rotation_bias_spread=[0.0, 0.003, 0.0])
    noise = NoiseModel(**{**NOISE.as_dict(), **spread})
    _, _, _, _, dp, dq = turning_stream(20)
    biases = []
    for seed in range(400):
        biased_p, biased_q = synthetic_rpr_bias(dp, dq, torch.Generator().manual_seed(seed), noise)
        offset = biased_p - dp
        # One bias a stretch, the same at every step; the rotation on the right of each step.
        torch.testing.assert_close(offset, offset[:1].expand_as(offset))
        turn = quaternion_log(quaternion_multiply(quaternion_conjugate(dq), biased_q))
        torch.testing.assert_close(turn, turn[:1].expand_as(turn), atol=1e-6, rtol=0)
        biases.append(torch.cat([offset[0], turn[0]]))
    np.testing.assert_allclose(torch.stack(biases).std(0).numpy(), [0.01, 0.0, 0.02, 0.0, 0.003, 0.0], atol=1.5e-3)


def test_stretches_are_a_function_of_seed_epoch_and_index():
    z_p, z_q, dp, dq = straight_stream(50)
    from vipr.stages.pe_tracks import Track

    track = Track("s", torch.arange(50), z_p[0], z_q[0], dp[0], dq[0], z_p[0].clone(), z_q[0].clone())
    epoch = [0]
    dataset = StretchDataset([[track]], size=4, length=80, synthetic_fraction=1.0, seed=3, epoch_of=lambda: epoch[0],
                             noise=NOISE)
    first = dataset[1]
    assert first["z_p"].shape == (50, 3)  # cut to the longest track
    torch.testing.assert_close(dataset[1]["z_p"], first["z_p"])
    epoch[0] = 1
    assert not torch.equal(dataset[1]["z_p"], first["z_p"])


def test_coverage_and_nees_of_consistent_gaussian_errors():
    generator = torch.Generator().manual_seed(0)
    covariance = torch.diag(torch.tensor([0.5, 2.0, 1.0])).expand(20000, 3, 3)
    error = torch.randn(20000, 3, generator=generator) @ torch.linalg.cholesky(covariance[0]).T
    values = position_consistency(error, covariance)
    assert values["position_coverage_68"] == pytest.approx(0.68, abs=0.01)
    assert values["position_coverage_95"] == pytest.approx(0.95, abs=0.005)
    assert values["nees_mean"] == pytest.approx(3.0, abs=0.05)
    # Covariances four times too small: NEES four times too large, and far fewer frames inside.
    small = position_consistency(error, covariance / 4)
    assert small["nees_mean"] == pytest.approx(12.0, rel=0.03) and small["position_coverage_95"] < 0.5
    assert CHI2_3[95] == pytest.approx(7.8147, abs=1e-4)
    matrix = torch.tensor([[1.0, 0.2, 0.3], [0.2, 2.0, 0.4], [0.3, 0.4, 3.0]])
    torch.testing.assert_close(from_upper_triangle(upper_triangle(matrix)), matrix)
    assert len(COVARIANCE_COLUMNS) == 12 and COVARIANCE_COLUMNS[1] == "cov_p_xy"


def test_every_method_has_a_label_and_a_lookahead():
    assert label("vipr_paper") == "ViPR (paper)" and method("vipr_paper").paper
    assert lookahead("pe_online") == 1 and lookahead("fusion_ekf_causal") == 0 and lookahead("fusion_ekf_rts") is None
    assert lookahead("pe_votes", {"lookahead_frames": 17}) == 17
    assert method("fusion_ekf_lag5").lookahead_frames == 5 and not method("fusion_ekf_lag5").learned
    assert lookahead_text(1, 3.5) == "look-ahead 1 frame (0.29 s)" and lookahead_text(None, 3.5) == "whole sequence"
    assert label("mine") == "mine"


# -- on the tiny pipeline's trained online PE ------------------------------------------------------------
@pytest.fixture(scope="module")
def online_run(pipeline_run):
    _, out = pipeline_run
    return out


def test_the_online_pe_records_its_lookahead_coverage_and_covariances(online_run):
    metrics = json.loads((online_run / "pe_online" / "metrics.json").read_text())
    assert metrics["method"] == "pe_online" and metrics["lookahead_frames"] == 1 and metrics["learned"] is True
    for key in ("position_coverage_68", "position_coverage_95", "nees_mean"):
        assert key in metrics
    # The error model it started from is the EKF's, measured on the same held-out windows.
    ekf = json.loads((online_run / "fusion_ekf" / "metrics.json").read_text())["noise"]
    for key in ("absolute_position_std", "absolute_rotation_std", "position_correlation"):
        np.testing.assert_allclose(metrics["error_model"][key], ekf[key], rtol=1e-5)
    with open(online_run / "pe_online" / "predictions" / "test_covariance.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows and list(rows[0]) == ["sequence", "frame", *COVARIANCE_COLUMNS]
    assert all(float(row["cov_p_xx"]) > 0 for row in rows)
    report = json.loads((online_run / "report.json").read_text())
    online = report["methods"]["pe_online"]
    assert online["lookahead_frames"] == 1 and online["learned"] is True
    assert report["methods"]["fusion_ekf_causal"]["lookahead_frames"] == 0
    assert report["methods"]["fusion_ekf"]["learned"] is False
    assert report["methods"]["fusion_ekf_rts"]["lookahead_frames"] is None
    assert report["methods"]["pe_votes"]["lookahead_frames"] == 17
    assert "position_coverage_95" in online["overall"] and "position_coverage_95" in report["methods"]["fusion_ekf"]["overall"]
    text = (online_run / "report.md").read_text()
    assert "online PE (ours) [+1 frame" in text and "inside 95 %" in text


@pytest.mark.parametrize("overlap", [False, True], ids=["one-thread", "prediction-beside-the-encoder"])
def test_streaming_gives_the_offline_poses(online_run, synthetic_root, tmp_path, overlap):
    from vipr.inference.frames import folder_frames
    from vipr.inference.online import StreamingOnlinePE, open_stream
    from vipr.inference.predict import stream_poses

    checkpoint = online_run / "pe_online" / "checkpoints" / "last.ckpt"
    # With overlap the flow, the RPR and the PE's prediction run in a second thread beside the encoder.
    stream = open_stream(checkpoint, overlap=overlap)
    assert isinstance(stream, StreamingOnlinePE) and stream.latency == 1
    folder = synthetic_root / "warehouse" / "seq-03"
    results = stream_poses(stream, folder_frames(folder, None, None, "stop"))
    stream.close()
    with open(online_run / "pe_online" / "predictions" / "test.csv", newline="") as handle:
        offline = {int(row["frame"]): [float(row[key]) for key in ("x", "y", "z", "qw", "qx", "qy", "qz")]
                   for row in csv.DictReader(handle)}
    streamed = {frame.index: [*pose.position.tolist(), *pose.quaternion.tolist()] for frame, pose in results}
    common = sorted(set(offline) & set(streamed))
    assert len(common) == len(offline) and common[0] == 1
    for frame in common:
        sign = 1.0 if np.dot(offline[frame][3:], streamed[frame][3:]) >= 0 else -1.0
        np.testing.assert_allclose(streamed[frame][:3], offline[frame][:3], atol=1e-5)
        np.testing.assert_allclose(sign * np.array(streamed[frame][3:]), offline[frame][3:], atol=1e-5)
    # The covariances too: they read the state's APR error, so a state carried wrong shows here.
    with open(online_run / "pe_online" / "predictions" / "test_covariance.csv", newline="") as handle:
        offline_covariance = {int(row["frame"]): [float(row[key]) for key in COVARIANCE_COLUMNS]
                              for row in csv.DictReader(handle)}
    streamed_covariance = {frame.index: torch.cat([upper_triangle(pose.covariance[0]), upper_triangle(pose.covariance[1])])
                           for frame, pose in results}
    assert sorted(offline_covariance) == common
    for frame in common:
        np.testing.assert_allclose(streamed_covariance[frame].double().numpy(), offline_covariance[frame],
                                   rtol=1e-4, atol=1e-9)


def test_predict_writes_the_covariance_beside_the_poses(online_run, synthetic_root, tmp_path):
    from vipr.orchestration.cli import main

    poses = tmp_path / "poses.tum"
    assert main(["predict", "--pe_checkpoint", str(online_run / "pe_online" / "checkpoints" / "last.ckpt"),
                 "--images", str(synthetic_root / "warehouse" / "seq-03"), "--out", str(poses)]) == 0
    covariance = tmp_path / "poses_covariance.csv"
    lines = covariance.read_text().splitlines()
    assert lines[0] == ",".join(("sequence", "frame", *COVARIANCE_COLUMNS))
    tum = [line for line in poses.read_text().splitlines() if not line.startswith("#")]
    assert len(lines) - 1 == len(tum) and float(tum[0].split()[0]) == 1.0


@pytest.mark.slow
def test_the_exported_step_runs_the_stream_as_the_runtime(online_run, tmp_path):
    import onnxruntime

    from vipr.inference.export import (
        example_inputs,
        export,
        load_programs,
        stage_modules,
    )
    from vipr.inference.online import open_stream

    stream = open_stream(online_run / "pe_online" / "checkpoints" / "last.ckpt", overlap=False)
    export(stream, tmp_path / "torch")
    manifest = json.loads((tmp_path / "torch" / "vipr_export.json").read_text())
    assert set(manifest["programs"]) == {"apr_encoder", "apr_head", "rpr", "pe_step"}
    assert manifest["lookahead_frames"] == 1 and len(manifest["start_covariance"]) == 12
    programs = load_programs(tmp_path / "torch")
    modules, inputs = stage_modules(stream), example_inputs(stream)
    with torch.no_grad():
        for name, module in modules.items():
            eager = module(*inputs[name])
            eager = eager if isinstance(eager, tuple) else (eager,)
            exported = programs[name](*inputs[name])
            exported = exported if isinstance(exported, (tuple, list)) else (exported,)
            for a, b in zip(eager, exported):
                torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
        # The exported step, converted to ONNX as it was written (its batch dimension dynamic), in
        # ONNX Runtime: converting the program, not the module, spares a second trace.
        path = tmp_path / "pe_step.onnx"
        program = torch.export.load(tmp_path / "torch" / manifest["programs"]["pe_step"])
        torch.onnx.export(program, inputs["pe_step"], str(path), dynamo=True, verbose=False)
        session = onnxruntime.InferenceSession(str(path))
        feeds = {entry.name: tensor.numpy() for entry, tensor in zip(session.get_inputs(), inputs["pe_step"])}
        for a, b in zip(modules["pe_step"](*inputs["pe_step"]), session.run(None, feeds)):
            np.testing.assert_allclose(b, a.numpy(), atol=1e-5)


def test_covariances_gather_across_ranks_with_their_frames(tmp_path):
    import launcher
    from helpers import free_port

    from vipr.stages.metrics import CovarianceEvaluation

    port = free_port()
    # Two processes forked from the tests' server (tests/launcher.py), one per rank.
    ranks = [launcher.start([str(rank), "2", str(port), str(tmp_path)], script=GATHER_RANK) for rank in (0, 1)]
    for rank in ranks:
        _, stderr = rank.communicate(timeout=120)
        assert rank.returncode == 0, stderr[-3000:]
        rank.close()
    single = CovarianceEvaluation()
    frames = torch.arange(6)
    single.update(["s"] * 6, frames, frames.double()[:, None].expand(-1, 3), torch.tensor([1.0, 0, 0, 0]).expand(6, 4),
                  torch.zeros(6, 3), torch.tensor([1.0, 0, 0, 0]).expand(6, 4),
                  torch.diag_embed((1.0 + frames.double())[:, None, None].expand(-1, 2, 3)))
    expected = single.consistency()["overall"]
    for rank in (0, 1):
        saved = torch.load(tmp_path / f"rank{rank}.pt", weights_only=True)
        assert sorted(saved["frames"].tolist()) == list(range(6))
        # Each frame's covariance travelled with it (frame f has variance 1 + f).
        for frame, covariance in zip(saved["frames"].tolist(), saved["covariance"]):
            assert float(covariance[0, 0, 0]) == 1.0 + frame
        assert saved["result"] == pytest.approx(expected)
