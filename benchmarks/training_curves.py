"""Training curves of a shipped stage config: training-frame, held-out and test error per epoch, and where the time goes.

    python benchmarks/training_curves.py --config configs/apr_quickstart.yaml [--label resnet18]
        [--data data/quickstart] [--seed 0] [-- --model.init_args.backbone googlenet ...]

Trains the config through vipr's CLI (options after ``--`` are passed on, as to ``vipr fit``) with
a callback that, after every training epoch, evaluates the module in eval mode on 256 fixed
training windows (no augmentation), on the validation split and on the test split, and records
the epoch's optimiser steps, its seconds, and the share of them spent waiting for batches (the
loader) rather than in the step. APR-family configs give the pose median (frame t, metres and
degrees); the RPR gives the displacement median. The evaluation re-estimates the encoder's
batch-norm statistics first, as the stage's validation does, which draws from the random state:
the run is not bit-identical to a plain ``vipr fit``.

Prints one row per epoch and writes benchmarks/results/training_curves-<label>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import torch
from lightning.pytorch import Callback
from torch.utils.data import DataLoader, Subset

from vipr.core.geometry import orientation_error_deg, position_error, quaternion_normalize
from vipr.orchestration.lightning_cli import run_lightning_cli

RESULTS = Path(__file__).parent / "results"
TRAINING_WINDOWS = 256


class Curves(Callback):
    """Per-epoch errors on training, validation and test windows, and the epoch's timing."""

    def __init__(self):
        self.rows: list[dict] = []
        self._loaders: dict[str, DataLoader] = {}
        self._epoch_start = self._batch_end = 0.0
        self._waiting = 0.0
        self._steps = 0

    def on_fit_start(self, trainer, pl_module) -> None:
        datamodule = trainer.datamodule
        datamodule.setup("test")
        training = datamodule.train_dataloader().dataset
        chosen = torch.randperm(len(training), generator=torch.Generator().manual_seed(0))[:TRAINING_WINDOWS]
        self._loaders = {"train": DataLoader(Subset(training, chosen.tolist()), batch_size=64),
                         "test": DataLoader(datamodule.test_dataloader().dataset, batch_size=64)}
        if datamodule.sequences.get("validation"):
            self._loaders["validation"] = DataLoader(datamodule.val_dataloader().dataset, batch_size=64)

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._epoch_start = self._batch_end = time.perf_counter()
        self._waiting, self._steps = 0.0, 0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._waiting += time.perf_counter() - self._batch_end

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._batch_end = time.perf_counter()
        self._steps += 1

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        seconds = time.perf_counter() - self._epoch_start
        if hasattr(pl_module, "recalibrate_batchnorm"):
            pl_module.recalibrate_batchnorm()
        row = {"epoch": trainer.current_epoch, "steps": self._steps, "seconds": round(seconds, 2),
               "steps_per_s": round(self._steps / seconds, 2), "waiting_share": round(self._waiting / seconds, 3)}
        for split, loader in self._loaders.items():
            row[split] = evaluate(pl_module, trainer.datamodule, loader)
        self.rows.append(row)
        print(format_row(row), flush=True)


@torch.no_grad()
def evaluate(module, datamodule, loader: DataLoader) -> dict:
    """Median errors of ``module`` (eval mode) over ``loader``'s windows."""
    was_training = module.training
    module.eval()
    positions, angles = [], []
    for batch in loader:
        batch = {key: value.to(module.device) if torch.is_tensor(value) else value for key, value in batch.items()}
        if "images" in batch:
            batch["images"] = datamodule.augmentation(batch["images"], train=False)
        _, p_hat, q_hat, p, q = module._step(batch)
        if hasattr(module, "head_poses"):  # the APR family: frame t, the middle head
            t = p_hat.shape[1] // 2
            p_hat, q_hat, p, q = p_hat[:, t], q_hat[:, t], p[:, t], q[:, t]
        positions.append(position_error(p_hat, p).flatten())
        angles.append(orientation_error_deg(quaternion_normalize(q_hat), q).flatten())
    module.train(was_training)
    return {"position_median_m": round(float(torch.cat(positions).median()), 4),
            "orientation_median_deg": round(float(torch.cat(angles).median()), 3)}


def format_row(row: dict) -> str:
    errors = "  ".join(f"{split} {row[split]['position_median_m']:.3f} m {row[split]['orientation_median_deg']:.2f}°"
                       for split in ("train", "validation", "test") if split in row)
    return (f"epoch {row['epoch']:3d}  {row['steps']:4d} steps  {row['seconds']:6.1f} s  {row['steps_per_s']:5.2f} steps/s  "
            f"waiting {100 * row['waiting_share']:4.1f} %  {errors}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="a stage config, e.g. configs/apr_quickstart.yaml")
    parser.add_argument("--label", default=None, help="names the results file (default: the config's name)")
    parser.add_argument("--data", default=None, help="dataset root (default: the config's)")
    parser.add_argument("--seed", type=int, default=0)
    args, passed_on = parser.parse_known_args()
    passed_on = [value for value in passed_on if value != "--"]
    label = args.label or Path(args.config).stem
    curves = Curves()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="vipr-curves-") as run:
        arguments = ["--config", args.config, "--trainer.default_root_dir", run, "--seed_everything", str(args.seed),
                     "--trainer.enable_progress_bar", "false", "--trainer.logger", "false", *passed_on]
        if args.data:
            arguments += ["--dataset.root", args.data]
        cli = run_lightning_cli(arguments, run=False)
        cli.trainer.callbacks.insert(0, curves)
        cli.trainer.fit(cli.model, cli.datamodule)
    total = time.perf_counter() - start
    result = {"when": datetime.now(timezone.utc).isoformat(timespec="seconds"), "load_average": os.getloadavg(),
              "config": args.config, "arguments": passed_on, "seed": args.seed, "seconds": round(total, 1),
              "threads": torch.get_num_threads(), "epochs": curves.rows}
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"training_curves-{label}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{total:.0f} s in all, load average {os.getloadavg()[0]:.2f}; wrote {path}")


if __name__ == "__main__":
    main()
