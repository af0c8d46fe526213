"""DDP on the CPU (gloo, two processes): the same results as one process, flow computed once.

The comparison keeps the *global* batch the same: one process trains on the whole training set
in one batch, each of two ranks on its half (DistributedSampler), so DDP's averaged gradient is
the single process's mean gradient up to float32 summation order (about 1e-7 relative). With no
augmentation and no dropout nothing else differs. A whole-set batch is needed because a single
process's RandomSampler and DistributedSampler shuffle differently, so smaller batches would
hold different windows. Measured: after two Adam steps (lr 1e-3) the weights differ by 3e-7 and
the validation medians agree to all printed digits. Tolerances: 1e-5 absolute on the
weights, 1e-5 relative on the medians, far below one step's change (about lr = 1e-3).
"""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from vipr.cli import main
from vipr.data.datamodule import PoseDataModule
from vipr.flow.settings import FlowSettings

CONFIGS = Path(__file__).parents[1] / "configs"
PROBE = Path(__file__).with_name("ddp_probe.py")
DDP = ["--trainer.strategy", "ddp", "--trainer.devices", "2"]


def rpr_args(root: Path, cache: Path, run: Path) -> list[str]:
    return ["--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--data.root", str(root), "--data.cache_dir", str(cache), "--trainer.default_root_dir", str(run),
            "--trainer.limit_train_batches", "null", "--trainer.limit_val_batches", "null",
            "--trainer.limit_test_batches", "null", "--trainer.max_epochs", "2", "--trainer.log_every_n_steps", "1",
            "--data.init_args.augment", "false",
            # Validation on the test split: 37 windows, so DistributedSampler pads the second
            # rank's share with a repeated window, which the medians must not count twice.
            "--data.init_args.validation", "test"]


def run_ddp(command: str, args: list[str], probe_dir: Path) -> None:
    env = {**os.environ, "PROBE_DIR": str(probe_dir), "WANDB_MODE": "disabled"}
    done = subprocess.run([sys.executable, str(PROBE), command, *args, *DDP], cwd=probe_dir, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]


def validation_medians(run: Path) -> list[float]:
    """Per validation epoch: the displacement and rotation medians, flat."""
    with open(run / "logs" / "fit" / "version_0" / "metrics.csv") as file:
        rows = [row for row in csv.DictReader(file) if row["val/displacement_median_m"]]
    return [float(row[key]) for row in rows for key in ("val/displacement_median_m", "val/rotation_median_deg")]


def written_keys(probe_dir: Path) -> list[str]:
    return [key for path in probe_dir.glob("puts-*.txt") for key in path.read_text().split()]


def test_rpr_ddp_matches_one_process_and_computes_each_pair_once(synthetic_root, tmp_path):
    data = PoseDataModule(root=str(synthetic_root), image_frames=[], short_side=None, crop=64, validation="test",
                          flow=FlowSettings(backend="dis"))
    data.setup("fit")
    windows = len(data.windows("train"))
    fit_pairs = len(data.flow_pairs(["train", "validation"]))
    assert windows % 2 == 0  # else DistributedSampler pads a rank's half with a repeated window
    assert len(data.windows("validation")) % 2 == 1

    single, ddp = tmp_path / "single", tmp_path / "ddp"
    ddp.mkdir()
    single_args = rpr_args(synthetic_root, tmp_path / "cache-single", single)
    ddp_args = rpr_args(synthetic_root, tmp_path / "cache-ddp", ddp)
    assert main(["fit", *single_args, "--data.batch_size", str(windows)]) == 0
    run_ddp("fit", [*ddp_args, "--data.batch_size", str(windows // 2)], ddp)

    # The flow cache: every pair of the training and validation sequences written exactly once.
    keys = written_keys(ddp)
    assert len(keys) == len(set(keys)) == fit_pairs

    expected, got = validation_medians(single), validation_medians(ddp)
    assert len(expected) == len(got) == 2 * 2
    assert got == pytest.approx(expected, rel=1e-5)
    weights = torch.load(single / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    ddp_weights = torch.load(ddp / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert max((weights[name] - ddp_weights[name]).abs().max().item() for name in weights) < 1e-5
