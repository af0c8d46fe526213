"""PE and E2E stages, `vipr pipeline` and `vipr report` on the tiny synthetic data."""

import json
from pathlib import Path

import pytest
import torch
import yaml

from vipr.core.geometry import quaternion_normalize
from vipr.stages import pe_inputs
from vipr.data.input_noise import InputNoise, calibrate
from vipr.nets.apr import AbsolutePoseNet
from vipr.nets.e2e import EndToEndPoseNet
from vipr.nets.rpr import RelativePoseNet
from vipr.orchestration.cli import main
from vipr.stages.pe import PEModule

from pipelines import CONFIGS, DEBUG, FUSION, STAGES, TAGS, write_pipeline


def test_pipeline_writes_the_report_and_every_stage(pipeline_run):
    config, out = pipeline_run
    for stage in STAGES:
        assert (out / stage / "done.json").is_file()
        checkpoint = torch.load(out / stage / "checkpoints" / "last.ckpt", weights_only=True)
        assert checkpoint["vipr_stage"] == TAGS.get(stage, stage)
    report = json.loads((out / "report.json").read_text())
    assert set(report["methods"]) == {"apr", "vipr_paper", "pe_online", "pe_votes", "e2e", *FUSION}
    for name in FUSION:
        assert (out / name / "done.json").is_file()
    for method in report["methods"].values():
        assert method["overall"]["position_median_m"] >= 0 and method["sequences"]
    apr, vipr = (report["methods"][name]["overall"]["position_median_m"] for name in ("apr", "vipr_paper"))
    assert report["improvement_percent"] == pytest.approx(100 * (apr - vipr) / apr)
    markdown = (out / "report.md").read_text()
    assert "APR-only" in markdown and "ViPR (paper)" in markdown and "improvement" in markdown
    for plot in ("trajectories.png", "rpr_displacements.png", "error_cdf.png", "error_over_time.png"):
        assert (out / plot).read_bytes()[:4] == b"\x89PNG"


def test_tum_files_are_xyzw_and_match_the_ground_truth(pipeline_run, synthetic_root):
    _, out = pipeline_run
    gt = (out / "trajectories" / "warehouse_seq-03_gt.tum").read_text().split("\n")[0].split()
    assert len(gt) == 8
    frame = int(float(gt[0]))
    matrix = [[float(v) for v in line.split()]
              for line in (synthetic_root / "warehouse" / "seq-03" / f"frame-{frame:06d}.pose.txt").read_text().splitlines()]
    from vipr.core.geometry import matrix_to_quaternion

    q = matrix_to_quaternion(torch.tensor(matrix, dtype=torch.float64)[:3, :3])
    assert [float(v) for v in gt[1:4]] == pytest.approx([row[3] for row in matrix[:3]], abs=1e-5)
    # TUM is x y z w: the real part last.
    xyzw = torch.tensor([float(v) for v in gt[4:]], dtype=torch.float64)
    assert abs(float(torch.dot(xyzw, torch.cat([q[1:], q[:1]])))) == pytest.approx(1.0, abs=1e-5)
    methods = {path.name.split("_", 2)[-1] for path in (out / "trajectories").glob("*.tum")}
    assert {"apr.tum", "vipr_paper.tum", "pe_online.tum", "gt.tum"} <= methods


def test_rerun_skips_finished_stages_and_resumes_an_interrupted_one(pipeline_run, capsys, monkeypatch):
    config, out = pipeline_run
    (out / "pe" / "done.json").unlink()
    fitted = []
    real = pe_inputs.compute_window_predictions
    monkeypatch.setattr(pe_inputs, "compute_window_predictions",
                        lambda *args, **kwargs: fitted.append(1) or real(*args, **kwargs))
    assert main(["pipeline", "--config", str(config)]) == 0
    printed = capsys.readouterr().out
    assert "apr: finished earlier, skipped" in printed and "rpr: finished earlier, skipped" in printed
    assert "pe: resumed and tested" in printed
    # The stage predictions came from the PE-input cache; no APR or RPR ran again.
    assert not fitted
    assert (out / "pe" / "done.json").is_file()


def test_report_command_rebuilds_the_table(pipeline_run, tmp_path, capsys):
    _, out = pipeline_run
    assert main(["report", str(out / "apr"), str(out / "pe"), str(out / "rpr"), "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert set(report["methods"]) == {"apr", "vipr_paper"} and "rpr" in report["relative"]
    assert "APR-only" in capsys.readouterr().out


def test_report_on_a_folder_without_runs_is_a_clear_error(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no metrics.json" in capsys.readouterr().err


def test_pe_fit_without_stage_runs_names_the_missing_checkpoint_and_the_command(synthetic_root, tmp_path, capsys):
    status = main(["fit", "--config", str(CONFIGS / "pe_quickstart.yaml"), "--config", str(DEBUG),
                   "--dataset.root", str(synthetic_root), "--trainer.default_root_dir", str(tmp_path),
                   "--data.init_args.apr_checkpoint", str(tmp_path / "nowhere" / "apr" / "checkpoints" / "last.ckpt")])
    error = capsys.readouterr().err
    assert status == 2
    assert "data.apr_checkpoint" in error and "no such file" in error
    assert "vipr fit --config configs/apr_nowhere.yaml" in error


def test_a_runs_config_refits_its_weights_whether_the_caches_are_filled_or_not(pipeline_run, tmp_path):
    """`vipr fit --config <run>/config.yaml` gives the run's weights again, on an empty cache folder
    and on the one its first fit filled: filling a cache draws nothing from the random state the
    training uses. The APR fills the frame cache; the vote PE computes its augmented APR views."""
    _, out = pipeline_run

    def refit(stage, *extra):
        folder = tmp_path / f"{stage}-{len(list(tmp_path.glob(f'{stage}-*')))}"
        assert main(["fit", "--config", str(out / stage / "config.yaml"), "--trainer.default_root_dir", str(folder),
                     *extra]) == 0
        return weights(folder)

    def weights(folder):
        return torch.load(folder / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]

    cold = tmp_path / "cache"
    # The first refit fills the empty cache folder, the second reads it.
    for stage, extra in (("apr", ["--dataset.cache_dir", str(cold)]), ("apr", ["--dataset.cache_dir", str(cold)]),
                         ("pe_votes", [])):
        refitted, trained = refit(stage, *extra), weights(out / stage)
        assert refitted.keys() == trained.keys()
        assert all(torch.equal(refitted[key], trained[key]) for key in trained), stage


def test_pe_refuses_another_stages_checkpoint(pipeline_run, synthetic_root, tmp_path, capsys):
    _, out = pipeline_run
    rpr = out / "rpr" / "checkpoints" / "last.ckpt"
    status = main(["fit", "--config", str(CONFIGS / "pe_quickstart.yaml"), "--config", str(DEBUG),
                   "--dataset.root", str(synthetic_root), "--trainer.default_root_dir", str(tmp_path),
                   "--data.init_args.apr_checkpoint", str(rpr), "--data.init_args.rpr_checkpoint", str(rpr)])
    assert status == 2
    assert "a checkpoint of the rpr stage, expected one of the apr stage" in capsys.readouterr().err


def test_pe_inputs_cache_holds_no_pickle_and_detects_damage(pipeline_run, synthetic_root):
    files = sorted((synthetic_root / ".vipr-cache" / "pe-inputs").glob("*.npz"))
    assert files
    predictions = pe_inputs.WindowPredictions.load(files[0])
    assert predictions.p.shape[1:] == (3, 3) and predictions.dq.shape[1:] == (3, 4)
    damaged = files[0].parent / "damaged.npz"
    damaged.write_bytes(files[0].read_bytes()[:100])
    recomputed = pe_inputs.load_or_compute(damaged, lambda: predictions)
    assert len(recomputed) == len(predictions)
    assert len(pe_inputs.WindowPredictions.load(damaged)) == len(predictions)


def test_residual_pe_starts_as_the_apr():
    module = PEModule()
    p, q = torch.randn(5, 3, 3), quaternion_normalize(torch.randn(5, 3, 4))
    dp, dq = torch.randn(5, 3, 3) * 0.1, quaternion_normalize(torch.randn(5, 3, 4))
    p_t, q_t = module.estimate(p, q, dp, dq)
    torch.testing.assert_close(p_t, p[:, 1])
    torch.testing.assert_close(q_t, q[:, 1])
    assert sum(parameter.numel() for parameter in module.network.parameters()) == 55_207


def test_noise_calibration_makes_up_the_missing_variance():
    generator = torch.Generator().manual_seed(0)
    truth_p = torch.randn(4000, 3, 3, generator=generator)
    truth_q = torch.tensor([1.0, 0, 0, 0]).expand(4000, 3, 4)
    train = (truth_p + 0.5 * torch.randn(4000, 3, 3, generator=generator), truth_q, truth_p, truth_q)
    common = torch.randn(4000, 1, 3, generator=generator)
    unseen = 0.8 ** 0.5 * common + 0.2 ** 0.5 * torch.randn(4000, 3, 3, generator=generator)
    validation = (truth_p + 1.3 * unseen, truth_q, truth_p, truth_q)
    noise = calibrate(train, validation)
    # var 1.3² − 0.5² = 1.44 → std 1.2 per axis; correlation 0.8 between frames.
    torch.testing.assert_close(noise.position_std, torch.full((3,), 1.2), atol=0.05, rtol=0)
    assert noise.correlation == pytest.approx(0.8, abs=0.05)
    assert noise.rotation_std == 0.0
    noisy, _ = noise.apply(train[0], train[1], torch.Generator().manual_seed(1))
    assert (noisy - truth_p).reshape(-1, 3).std(dim=0).tolist() == pytest.approx([1.3] * 3, abs=0.06)
    none, _ = InputNoise.none().apply(train[0], train[1])
    torch.testing.assert_close(none, train[0])


def test_e2e_starts_as_the_apr():
    torch.manual_seed(0)
    apr, rpr = AbsolutePoseNet(frames=3, head_width=32), RelativePoseNet()
    e2e = EndToEndPoseNet(head_width=32)
    e2e.initialise_from(apr, rpr)
    apr.eval(), e2e.eval()
    images, zones = torch.rand(2, 3, 3, 64, 64), torch.randn(2, 3, 512)
    with torch.no_grad():
        for expected, actual in zip(apr(images), e2e(images, zones)):
            torch.testing.assert_close(actual, expected)


def test_pipeline_config_errors_name_the_key(tmp_path, capsys):
    config = tmp_path / "bad.yaml"
    config.write_text(yaml.safe_dump({"out": "x", "stages": {"apr": {"configs": [str(CONFIGS / "apr_quickstart.yaml")]}}}))
    assert main(["pipeline", "--config", str(config)]) == 2
    assert "dataset.root is not set" in capsys.readouterr().err
    config.write_text(yaml.safe_dump({"dataset": {"root": "x"}, "stages": {"pe": {"configs": ["nowhere.yaml"]}}}))
    assert main(["pipeline", "--config", str(config)]) == 2
    assert "nowhere.yaml" in capsys.readouterr().err
    config.write_text(yaml.safe_dump({"dataset": {"root": "x"}, "speed": "fast"}))
    assert main(["pipeline", "--config", str(config)]) == 2
    assert "'speed' is not accepted" in capsys.readouterr().err
    config.write_text(yaml.safe_dump({"dataset": {"root": "x"}, "stages": {"pe": {"configs": [str(CONFIGS / "pe_quickstart.yaml")]}}}))
    assert main(["pipeline", "--config", str(config)]) == 2
    assert "stage pe needs the stages apr and rpr" in capsys.readouterr().err


@pytest.mark.slow
def test_pipeline_over_seeds_reports_mean_and_sd(synthetic_root, tmp_path):
    """--seeds runs the plan once per training seed on the same data, each seed its own weights."""
    out = tmp_path / "runs"
    config = write_pipeline(tmp_path, synthetic_root, out, stages=("apr", "rpr", "pe"), fusion=("fusion_ekf",))
    assert main(["pipeline", "--config", str(config), "--seeds", "[3, 4]"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["seeds"] == [3, 4]
    assert set(report["methods"]) == {"apr", "vipr_paper", "fusion_ekf"}
    per_seed = [json.loads((out / f"seed-{seed}" / "report.json").read_text()) for seed in (3, 4)]
    values = [run["methods"]["apr"]["overall"]["position_median_m"] for run in per_seed]
    assert report["methods"]["apr"]["position_median_m"]["values"] == pytest.approx(values)
    assert report["improvement_percent"]["values"] == pytest.approx([run["improvement_percent"] for run in per_seed])
    for seed in (3, 4):
        assert yaml.safe_load((out / f"seed-{seed}" / "apr" / "config.yaml").read_text())["seed_everything"] == seed
    weights = [torch.load(out / f"seed-{seed}" / "apr" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
               for seed in (3, 4)]
    assert any(not torch.equal(weights[0][key], weights[1][key]) for key in weights[0])
    assert "mean ± sd over 2 training seeds" in (out / "report.md").read_text()


def test_predict_and_the_report_stamp_a_frame_alike(pipeline_run, synthetic_root, tmp_path):
    """evo pairs poses by timestamp: vipr predict's TUM lines carry the report's time for each frame."""
    _, out = pipeline_run
    folder = synthetic_root / "warehouse" / "seq-03"
    poses = tmp_path / "poses.tum"
    assert main(["predict", "--pe_checkpoint", str(out / "pe" / "checkpoints" / "last.ckpt"),
                 "--images", str(folder), "--out", str(poses)]) == 0

    def stamps(path):
        return [float(line.split()[0]) for line in path.read_text().splitlines() if not line.startswith("#")]

    predicted, truth = stamps(poses), stamps(out / "trajectories" / "warehouse_seq-03_gt.tum")
    # Both stamp frame n with n seconds (the dataset has no timestamps): the report's first test
    # frame is frame 1 (the centre of the first window), the stream's first pose is frame 1 plus
    # the PE context's extra latency (K // 2 frames).
    context = torch.load(out / "pe" / "checkpoints" / "last.ckpt", weights_only=True)["hyper_parameters"]["context"]
    assert truth[0] == 1.0 and predicted[0] == 1.0 + (context // 2 if context > 3 else 0)
    assert predicted == [float(frame) for frame in range(int(predicted[0]), int(predicted[0]) + len(predicted))]
    assert truth == [float(frame) for frame in range(1, 1 + len(truth))]


def test_the_pe_refuses_a_validation_split_other_than_the_aprs(pipeline_run, synthetic_root):
    """The remedy and the EKF's noise need frames the APR never trained on: the same spread segments."""
    from vipr.core.errors import ConfigError
    from vipr.data.settings import DatasetSettings

    _, out = pipeline_run
    dataset = DatasetSettings(root=str(synthetic_root), holdout_fraction=0.2, holdout_segments=1, num_workers=0)
    inputs = pe_inputs.StageInputsDataModule(dataset, str(out / "apr" / "checkpoints" / "last.ckpt"),
                                             str(out / "rpr" / "checkpoints" / "last.ckpt"))
    with pytest.raises(ConfigError, match="holdout_segments are holdout/0.2/1 .* trained with holdout/0.2/3"):
        inputs.frames()


def test_e2e_on_3x3_zones_is_its_own_row(pipeline_run, synthetic_root, tmp_path, capsys):
    """Paper §6's E2E variant on 3 × 3 flow zones: the shipped overlay on the RPR and on the E2E
    stage started from it; it reports as `e2e_zones3`, beside the 16 × 16 E2E in one report."""
    _, out = pipeline_run
    common = ["--config", str(DEBUG), "--config", str(CONFIGS / "overlays" / "zones3.yaml"),
              "--dataset.root", str(synthetic_root), "--dataset.holdout_fraction", "0.2",
              "--dataset.cache_dir", str(tmp_path / "cache"), "--trainer.logger", "false"]
    rpr = tmp_path / "rpr_zones3"
    assert main(["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"), *common,
                 "--trainer.default_root_dir", str(rpr)]) == 0
    e2e = tmp_path / "e2e_zones3"
    stage = ["--config", str(CONFIGS / "e2e_quickstart.yaml"), *common, "--trainer.default_root_dir", str(e2e),
             "--model.apr_checkpoint", str(out / "apr" / "checkpoints" / "last.ckpt"),
             "--model.rpr_checkpoint", str(rpr / "checkpoints" / "last.ckpt")]
    assert main(["fit", *stage]) == 0
    assert main(["test", *stage, "--ckpt_path", str(e2e / "checkpoints" / "last.ckpt")]) == 0
    assert json.loads((e2e / "metrics.json").read_text())["method"] == "e2e_zones3"
    # The 16 × 16 RPR under a 3 × 3 E2E is refused, naming the setting and the RPR.
    capsys.readouterr()
    code = main(["fit", *stage, "--trainer.default_root_dir", str(tmp_path / "mixed"),
                 "--model.rpr_checkpoint", str(out / "rpr" / "checkpoints" / "last.ckpt")])
    last_line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "dataset.flow is" in last_line and "'zones': 16" in last_line, last_line
    assert main(["report", str(out / "apr"), str(out / "e2e"), str(e2e), "--out", str(tmp_path / "report")]) == 0
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert {"e2e", "e2e_zones3"} <= set(report["methods"])
    assert "ViPR E2E, 3×3 zones (paper §6)" in (tmp_path / "report" / "report.md").read_text()
