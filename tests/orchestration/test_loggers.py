"""Default loggers: CSV always, wandb offline unless WANDB_MODE=disabled; a config's logger wins."""

import json
import os
from pathlib import Path

import cv2
import launcher
import pytest
import numpy as np
from lightning.pytorch.loggers import CSVLogger, WandbLogger

from vipr.orchestration.lightning_cli import run_lightning_cli
from vipr.orchestration.loggers import default_loggers

CONFIGS = Path(__file__).parents[2] / "configs"


def test_wandb_offline_run_with_group_and_the_run_folder_images(synthetic_root, tmp_path):
    # A process of its own, as users run it: wandb writes the offline run out when it exits.
    run = tmp_path / "run"
    run.mkdir()
    cv2.imwrite(str(run / "trajectory.png"), np.full((16, 24, 3), 200, np.uint8))
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_RUN_GROUP": "sweep-group-1"}
    done = launcher.run(["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"),
                         "--config", str(CONFIGS / "overlays" / "debug.yaml"), "--dataset.root", str(synthetic_root),
                         "--dataset.cache_dir", str(tmp_path / "cache"), "--trainer.default_root_dir", str(run)],
                        env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    (offline,) = (run / "wandb").glob("offline-run-*")
    assert b"sweep-group-1" in next(offline.glob("run-*.wandb")).read_bytes()
    assert list((offline / "files" / "media" / "images").rglob("trajectory_*.png"))
    assert (run / "logs" / "fit" / "version_0" / "metrics.csv").is_file()


def test_wandb_disabled_leaves_csv_only(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "disabled")
    (logger,) = default_loggers(tmp_path, "fit")
    assert isinstance(logger, CSVLogger) and Path(logger.log_dir).parent == tmp_path / "logs" / "fit"


def test_a_configured_logger_replaces_the_defaults(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    cli = run_lightning_cli(["--config", str(CONFIGS / "rpr_quickstart.yaml"), "--trainer.default_root_dir",
                             str(tmp_path), "--trainer.logger", "lightning.pytorch.loggers.CSVLogger",
                             "--trainer.logger.save_dir", str(tmp_path / "csv")], run=False)
    assert [type(logger) for logger in cli.trainer.loggers] == [CSVLogger]
    defaults = run_lightning_cli(["--config", str(CONFIGS / "rpr_quickstart.yaml"), "--trainer.default_root_dir",
                                  str(tmp_path)], run=False)
    assert [type(logger) for logger in defaults.trainer.loggers] == [CSVLogger, WandbLogger]


def test_the_pipelines_report_is_logged_to_an_offline_wandb_run(tmp_path):
    # As vipr pipeline calls it at the end, in a process of its own (wandb writes the run when it exits).
    out = tmp_path / "runs"
    out.mkdir()
    for name in ("trajectories", "error_cdf"):
        cv2.imwrite(str(out / f"{name}.png"), np.full((16, 24, 3), 100, np.uint8))
    report = {"dataset": "tiny", "improvement_percent": 12.5,
              "methods": {"apr": {"overall": {"position_median_m": 1.25, "orientation_median_deg": 9.0}},
                          "vipr_paper": {"overall": {"position_median_m": 1.0937, "orientation_median_deg": 8.0}}}}
    script = tmp_path / "log_report.py"
    script.write_text("import json, sys; from pathlib import Path; from vipr.orchestration.loggers import log_report_run; "
                      "print(log_report_run(Path(sys.argv[1]), json.loads(sys.argv[2]), 'tiny'))\n")
    done = launcher.run([str(out), json.dumps(report)], env={**os.environ, "WANDB_MODE": "offline"}, script=script)
    assert done.returncode == 0, done.stderr[-3000:]
    (offline,) = (out / "wandb").glob("offline-run-*")
    assert Path(done.stdout.strip().splitlines()[-1]) == offline
    images = sorted(path.name.split("_")[0] for path in (offline / "files" / "media" / "images" / "report").glob("*.png"))
    assert images == ["error", "trajectories"]
    data = next(offline.glob("run-*.wandb")).read_bytes()
    assert b"report" in data and b"1.0937" in data and b"improvement_percent" in data


@pytest.mark.slow
def test_every_pipeline_stage_logs_to_a_wandb_run_of_its_own(synthetic_root, tmp_path):
    # The stages run in the pipeline's one process: each stage's run must end before the next
    # starts, or Lightning's WandbLogger logs the next stage into it.
    from pipelines import write_pipeline

    config = write_pipeline(tmp_path, synthetic_root, tmp_path / "runs", stages=("apr", "rpr"))
    done = launcher.run(["pipeline", "--config", str(config)], env={**os.environ, "WANDB_MODE": "offline"},
                        timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    runs = tmp_path / "runs"
    # One run per stage (its fit, then its test, in one command), and the report's.
    for stage in ("apr", "rpr"):
        (offline,) = (runs / stage / "wandb").glob("offline-run-*")
        data = next(offline.glob("run-*.wandb")).read_bytes()
        assert b"val/" in data and b"test/" in data, stage
    assert len(list((runs / "wandb").glob("offline-run-*"))) == 1
