"""What the resumable checkpoints cost: seconds and megabytes per ``last.ckpt`` write, against an epoch.

    python benchmarks/checkpoint_cost.py [--data data/quickstart] [--epochs 2]

Trains the shipped quickstart APR and RPR configs for ``--epochs`` epochs through vipr's CLI
(``ResumeCheckpoint`` and ``AtomicCheckpointIO`` as every stage has them) and times every
checkpoint write (``CheckpointIO.save_checkpoint``: serialise, fsync, keep the previous copy,
publish) and every training epoch (validation included). It also times one write of the
paper-size APR (224² crops; the write does not depend on the crop) with its Adam state, whose
epochs on a GPU are minutes long. Prints the figures and writes
benchmarks/results/checkpoint_cost.json.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import torch
from lightning.pytorch import Callback

from vipr.orchestration.lightning_cli import run_lightning_cli

CONFIGS = Path(__file__).parents[1] / "configs"
RESULTS = Path(__file__).parent / "results"


class Timings(Callback):
    """Wraps the trainer's CheckpointIO to time each write; times each training epoch."""

    def __init__(self):
        self.writes: list[tuple[float, int]] = []  # (seconds, bytes)
        self.epochs: list[float] = []
        self._epoch_start = 0.0

    def setup(self, trainer, pl_module, stage: str) -> None:
        io = trainer.strategy.checkpoint_io
        save = io.save_checkpoint

        def timed(checkpoint, path, storage_options=None):
            start = time.perf_counter()
            save(checkpoint, path, storage_options)
            self.writes.append((time.perf_counter() - start, os.path.getsize(path)))

        io.save_checkpoint = timed

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._epoch_start = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        # Before the checkpoint callback's own on_train_epoch_end (Lightning runs it last).
        self.epochs.append(time.perf_counter() - self._epoch_start)


def fit(config: str, data: str, run: Path, epochs: int, *extra: str) -> Timings:
    cli = run_lightning_cli(["--config", str(CONFIGS / config), "--dataset.root", data,
                             "--trainer.default_root_dir", str(run), "--trainer.max_epochs", str(epochs),
                             "--trainer.logger", "false", "--trainer.enable_progress_bar", "false", *extra], run=False)
    timings = Timings()
    cli.trainer.callbacks.insert(0, timings)
    cli.trainer.fit(cli.model, cli.datamodule)
    return timings


def summary(name: str, timings: Timings) -> dict:
    seconds = [s for s, _ in timings.writes]
    write = sorted(seconds)[len(seconds) // 2]
    epoch = sorted(timings.epochs)[len(timings.epochs) // 2]
    row = {"stage": name, "writes": len(seconds), "write_s": write, "checkpoint_mb": timings.writes[-1][1] / 1e6,
           "epoch_s": epoch, "overhead_percent": 100 * write / epoch}
    print(f"{name:<22} {row['checkpoint_mb']:8.1f} MB  write {write:6.3f} s (median of {len(seconds)})  "
          f"epoch {epoch:7.2f} s  one write per epoch: +{row['overhead_percent']:.2f} %", flush=True)
    return row


def paper_apr_write() -> dict:
    """One write of the paper-size APR checkpoint (weights, Adam moments) through AtomicCheckpointIO."""
    from vipr.orchestration.checkpoint_io import AtomicCheckpointIO
    from vipr.stages.apr import APRModule

    model = APRModule()
    optimizer = torch.optim.Adam(model.parameters())
    sum(parameter.sum() for parameter in model.parameters()).backward()
    optimizer.step()
    checkpoint = {"state_dict": model.state_dict(), "optimizer_states": [optimizer.state_dict()]}
    io = AtomicCheckpointIO()
    with tempfile.TemporaryDirectory(dir=RESULTS) as folder:
        path = Path(folder) / "last.ckpt"
        times = []
        for _ in range(3):
            start = time.perf_counter()
            io.save_checkpoint(checkpoint, path)
            times.append(time.perf_counter() - start)
        size = path.stat().st_size
    write = sorted(times)[1]
    print(f"{'apr (paper size)':<22} {size / 1e6:8.1f} MB  write {write:6.3f} s (median of 3)", flush=True)
    return {"stage": "apr_paper", "write_s": write, "checkpoint_mb": size / 1e6}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="data/quickstart")
    parser.add_argument("--epochs", type=int, default=2)
    options = parser.parse_args()
    if not Path(options.data).is_dir():
        raise SystemExit(f"{options.data}: no such folder; vipr synth --preset quickstart --out {options.data}")
    os.environ.setdefault("WANDB_MODE", "disabled")
    RESULTS.mkdir(exist_ok=True)
    load = os.getloadavg()[0]
    print(f"load average {load:.2f}, torch {torch.__version__}, {torch.get_num_threads()} threads", flush=True)
    rows = []
    with tempfile.TemporaryDirectory(dir=RESULTS) as folder:
        for name, config in (("apr (quickstart)", "apr_quickstart.yaml"), ("rpr (quickstart)", "rpr_quickstart.yaml")):
            rows.append(summary(name, fit(config, options.data, Path(folder) / name.split()[0], options.epochs)))
    rows.append(paper_apr_write())
    result = {"load_average": load, "date": time.strftime("%Y-%m-%d %H:%M"), "stages": rows}
    (RESULTS / "checkpoint_cost.json").write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
