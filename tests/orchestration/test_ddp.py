"""DDP on the CPU (gloo, two processes): the same results as one process; the flow cache and the
PE's inputs computed once.

The comparison keeps the *global* batch the same: one process trains on the whole training set
in one batch, each of two ranks on its half (DistributedSampler), so DDP's averaged gradient is
the single process's mean gradient up to float32 summation order (about 1e-7 relative). With no
augmentation and no dropout nothing else differs. A whole-set batch is needed because a single
process's RandomSampler and DistributedSampler shuffle differently, so smaller batches would
hold different windows. Measured: after two Adam steps (lr 1e-3) the weights differ by 3e-7
(the PE's by 1e-7) and the validation medians agree to all printed digits. Tolerances: 1e-5
absolute on the weights, 1e-5 relative on the medians, far below one step's change (about
lr = 1e-3). Not the APR: its GoogLeNet has batch norm, whose statistics each rank takes from its
own half batch (SyncBatchNorm, which would share them, needs GPUs).
"""

import csv
import os
from pathlib import Path

import launcher
import pytest
import torch

from vipr.orchestration.cli import main
from vipr.flow.settings import FlowSettings

from datasets import pose_datamodule

CONFIGS = Path(__file__).parents[2] / "configs"
PROBE = Path(__file__).with_name("ddp_probe.py")
DDP = ["--trainer.strategy", "ddp", "--trainer.devices", "2"]


def rpr_args(root: Path, cache: Path, run: Path) -> list[str]:
    return ["--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(root), "--dataset.cache_dir", str(cache), "--trainer.default_root_dir", str(run),
            "--trainer.limit_train_batches", "null", "--trainer.limit_val_batches", "null",
            "--trainer.limit_test_batches", "null", "--trainer.max_epochs", "2", "--trainer.log_every_n_steps", "1",
            "--data.init_args.augment", "false",
            # Validation on the test split: 37 windows, so DistributedSampler pads the second
            # rank's share with a repeated window, which the medians must not count twice.
            "--dataset.validation", "test"]


def run_ddp(command: str, args: list[str], probe_dir: Path) -> None:
    """Both ranks started as ``torchrun --nproc_per_node 2`` starts them, each forked from the tests'
    server (:func:`launcher.start_ranks`) instead of importing torch afresh. Lightning's own
    launcher, where rank 0 starts rank 1, is what tests/reliability/test_ddp_resume.py runs."""
    env = {**os.environ, "PROBE_DIR": str(probe_dir), "WANDB_MODE": "disabled"}
    ranks = launcher.start_ranks([command, *args, *DDP], 2, env, cwd=probe_dir, script=PROBE)
    outputs = []
    try:
        for process in ranks:
            outputs.append(process.communicate(timeout=300)[1])
            if process.returncode != 0:
                break  # the other rank would wait for it in a collective
    finally:
        launcher.end_all(ranks)
    for rank, stderr in enumerate(outputs):
        # A rank's traceback ends in its error line; the last of them name what failed.
        errors = [line for line in stderr.splitlines() if "Error" in line or "error:" in line]
        assert ranks[rank].returncode == 0, f"rank {rank}: " + ("\n".join(errors[-6:]) or stderr[-3000:])


def validation_medians(run: Path) -> list[float]:
    """Per validation epoch: every ``val/*_median_*`` metric (position or displacement, rotation), flat."""
    with open(run / "logs" / "fit" / "version_0" / "metrics.csv") as file:
        rows = list(csv.DictReader(file))
    keys = sorted(key for key in rows[0] if key.startswith("val/") and "_median_" in key)
    assert len(keys) == 2, keys
    return [float(row[key]) for row in rows if row[keys[0]] for key in keys]


def written_keys(probe_dir: Path) -> list[str]:
    return [key for path in probe_dir.glob("puts-*.txt") for key in path.read_text().split()]


@pytest.fixture(scope="module")
def rpr_runs(synthetic_root, tmp_path_factory) -> dict:
    """The RPR trained in one process and in two (DDP), from separate flow caches."""
    data = pose_datamodule(str(synthetic_root), image_frames=[], short_side=None, crop=64, validation="test",
                          flow=FlowSettings(backend="dis"))
    data.setup("fit")
    windows = len(data.windows("train"))
    assert windows % 2 == 0  # else DistributedSampler pads a rank's half with a repeated window
    assert len(data.windows("validation")) % 2 == 1
    tmp_path = tmp_path_factory.mktemp("rpr-ddp")
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    ddp.mkdir()
    assert main(["fit", *rpr_args(synthetic_root, tmp_path / "cache-single", single),
                 "--data.batch_size", str(windows)]) == 0
    run_ddp("fit", [*rpr_args(synthetic_root, tmp_path / "cache-ddp", ddp), "--data.batch_size", str(windows // 2)],
            ddp)
    return {"single": single, "ddp": ddp, "fit_pairs": len(data.flow_pairs(["train", "validation"]))}


def assert_same_training(single: Path, ddp: Path, medians: int) -> None:
    expected, got = validation_medians(single), validation_medians(ddp)
    assert len(expected) == len(got) == medians
    assert got == pytest.approx(expected, rel=1e-5)
    weights = torch.load(single / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    ddp_weights = torch.load(ddp / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert max((weights[name].float() - ddp_weights[name].float()).abs().max().item() for name in weights) < 1e-5


@pytest.mark.slow
def test_rpr_ddp_matches_one_process_and_computes_each_pair_once(rpr_runs):
    # The flow cache: every pair of the training and validation sequences written exactly once.
    keys = written_keys(rpr_runs["ddp"])
    assert len(keys) == len(set(keys)) == rpr_runs["fit_pairs"]
    assert_same_training(rpr_runs["single"], rpr_runs["ddp"], medians=2 * 2)


@pytest.mark.slow  # about 40 s: an APR fit, then the PE in one process and in two
def test_pe_ddp_matches_one_process_and_computes_its_inputs_once(synthetic_root, rpr_runs, tmp_path):
    """The PE's APR/RPR predictions are computed once (rank 0), then read by both ranks."""
    apr = tmp_path / "apr"
    assert main(["fit", "--config", str(CONFIGS / "apr_quickstart.yaml"), "--config",
                 str(CONFIGS / "overlays" / "debug.yaml"), "--dataset.root", str(synthetic_root), "--dataset.cache_dir",
                 str(tmp_path / "cache"), "--trainer.default_root_dir", str(apr), "--trainer.limit_train_batches", "1",
                 "--trainer.limit_val_batches", "0"]) == 0
    data = pose_datamodule(str(synthetic_root), image_frames=[])
    data.setup("fit")
    windows = len(data.windows("train"))
    assert windows % 2 == 0

    def pe_args(name: str) -> list[str]:
        return ["--config", str(CONFIGS / "pe_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
                "--dataset.root", str(synthetic_root), "--dataset.cache_dir", str(tmp_path / f"cache-{name}"),
                "--trainer.default_root_dir", str(tmp_path / name), "--trainer.limit_train_batches", "null",
                "--trainer.limit_val_batches", "null", "--trainer.max_epochs", "2", "--trainer.log_every_n_steps", "1",
                "--data.init_args.apr_checkpoint", str(apr / "checkpoints" / "last.ckpt"),
                "--data.init_args.rpr_checkpoint", str(rpr_runs["single"] / "checkpoints" / "last.ckpt"),
                # Random input noise would differ between one process and two.
                "--data.init_args.remedy", "none"]

    assert main(["fit", *pe_args("single"), "--data.batch_size", str(windows)]) == 0
    (tmp_path / "ddp").mkdir()
    run_ddp("fit", [*pe_args("ddp"), "--data.batch_size", str(windows // 2)], tmp_path / "ddp")
    computed = [line for path in (tmp_path / "ddp").glob("pe-inputs-*.txt") for line in path.read_text().splitlines()]
    assert sorted(computed) == ["PE inputs train", "PE inputs validation"]
    assert_same_training(tmp_path / "single", tmp_path / "ddp", medians=2 * 2)
