"""Callbacks and configs the reliability tests put into real `vipr fit` runs (in-process or subprocesses)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch
import yaml
from lightning.pytorch import Callback

CONFIGS = Path(__file__).parents[2] / "configs"
TESTS = Path(__file__).parents[1]
HERE = Path(__file__).parent


class StepRecorder(Callback):
    """Appends ``{"step": global step after the update, "loss": float, "epoch": int}`` per training batch to
    ``path`` (JSON lines)."""

    def __init__(self, path: str):
        self.path = path

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        with open(self.path, "a") as handle:
            record = {"step": trainer.global_step, "loss": float(loss), "epoch": trainer.current_epoch}
            handle.write(json.dumps(record) + "\n")
            handle.flush()


class SaveAt(Callback):
    """Saves ``path`` at the end of the batch that makes global step ``step`` (where Lightning's SIGUSR1 handler would)."""

    def __init__(self, step: int, path: str):
        self.step, self.path = step, path

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            trainer.save_checkpoint(self.path)


class SignalGate(Callback):
    """At global step ``step``: touch ``ready``, then wait (≤ 60 s) until an hpc checkpoint exists in the run folder.

    The test sends SIGUSR1 when ``ready`` appears; Lightning's handler runs in the main thread
    during the wait, so the hpc checkpoint is taken at exactly this step.
    """

    def __init__(self, step: int, ready: str):
        self.step, self.ready = step, ready

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step != self.step:
            return
        Path(self.ready).touch()
        deadline = time.monotonic() + 60
        while not list(Path(trainer.default_root_dir).glob("hpc_ckpt_*.ckpt")) and time.monotonic() < deadline:
            time.sleep(0.02)


class PauseAt(Callback):
    """At the end of batch ``batch`` of epoch ``epoch`` (of training, or with ``during: validation`` of that
    epoch's validation): touch ``ready``, then wait (≤ 60 s) until ``go`` exists. Once only: a run that finds
    ``ready`` already there (a rerun) does not pause.

    The test signals the process (or kills it) when ``ready`` appears, then touches ``go``: the
    signal lands at exactly this point, and the run goes on from it as it would have.
    """

    def __init__(self, epoch: int, batch: int, ready: str, go: str, during: str = "train"):
        self.epoch, self.batch, self.ready, self.go, self.during = epoch, batch, ready, go, during

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self.during == "train":
            self._pause(trainer, batch_idx)

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if self.during == "validation" and not trainer.sanity_checking:
            self._pause(trainer, batch_idx)

    def _pause(self, trainer, batch_idx: int) -> None:
        if (trainer.current_epoch, batch_idx) != (self.epoch, self.batch) or Path(self.ready).exists():
            return
        Path(self.ready).touch()
        deadline = time.monotonic() + 60
        while not Path(self.go).exists() and time.monotonic() < deadline:
            time.sleep(0.02)


class SlowSteps(Callback):
    """Sleeps ``seconds`` after every batch (gives a killer time to land anywhere) and notes progress in ``marker``."""

    def __init__(self, seconds: float, marker: str):
        self.seconds, self.marker = seconds, marker

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        Path(self.marker).write_text(str(trainer.global_step))
        time.sleep(self.seconds)


def read_steps(path: Path) -> dict[int, float]:
    """``{global step: loss}`` from a StepRecorder file (a later record of a step wins)."""
    steps = {}
    for line in Path(path).read_text().splitlines():
        record = json.loads(line)
        steps[record["step"]] = record["loss"]
    return steps


def callbacks_overlay(path: Path, *callbacks: tuple[str, dict]) -> Path:
    """Write a config overlay that sets ``trainer.callbacks`` to these (class name in this module, init args)."""
    entries = [{"class_path": f"reliability_helpers.{name}", "init_args": args} for name, args in callbacks]
    path.write_text(yaml.safe_dump({"trainer": {"callbacks": entries}}))
    return path


def apr_args(root: Path, run: Path, *extra: str) -> list[str]:
    """`vipr fit` arguments for a tiny APR on the synthetic data (5 steps an epoch, 2 epochs)."""
    return ["--config", str(CONFIGS / "apr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(root), "--dataset.short_side", "48", "--dataset.crop", "32", "--data.batch_size", "4",
            "--dataset.cache_dir", str(run.parent / "cache"), "--model.head_width", "16", "--model.batchnorm_batches", "1",
            "--trainer.limit_train_batches", "5", "--trainer.limit_val_batches", "1", "--trainer.max_epochs", "2",
            "--trainer.logger", "false", "--trainer.default_root_dir", str(run), *extra]


def rpr_args(root: Path, run: Path, *extra: str) -> list[str]:
    """`vipr fit` arguments for the RPR (DIS flow) on the synthetic data (6 steps an epoch, 2 epochs)."""
    return ["--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(root), "--data.batch_size", "8", "--dataset.cache_dir", str(run.parent / "cache"),
            "--model.dropout", "0.1", "--trainer.limit_train_batches", "6", "--trainer.limit_val_batches", "1",
            "--trainer.max_epochs", "2", "--trainer.logger", "false", "--trainer.default_root_dir", str(run), *extra]


def weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def subprocess_env(**extra: str) -> dict[str, str]:
    """The environment for a `python -m vipr` child: these test helpers importable, 1 thread, no SLURM unless given."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("SLURM_")}
    env.update({"PYTHONPATH": os.pathsep.join([str(HERE), str(TESTS)]), "OMP_NUM_THREADS": "1",
                "JSONARGPARSE_DEPRECATION_WARNINGS": "off", **extra})
    return env


class TinyStage:
    """Placeholder replaced below (keeps the import of vipr.stages.base lazy for `vipr --help` speed)."""


def _tiny_stage():
    from vipr.stages.base import StageModule

    class TinyStageModule(StageModule):
        """A vipr stage (``stage = "tiny"``) of three dense layers: fast steps, multi-megabyte checkpoints.

        ``nan_at_step``/``inf_grad_at_step``: make the loss NaN, or one gradient infinite, at that global step.
        """

        stage = "tiny"

        def __init__(self, width: int = 512, learning_rate: float = 1e-3, nan_at_step: int = -1,
                     inf_grad_at_step: int = -1):
            super().__init__()
            self.save_hyperparameters()
            self.net = torch.nn.Sequential(torch.nn.Linear(3, width), torch.nn.Tanh(), torch.nn.Linear(width, width),
                                           torch.nn.Tanh(), torch.nn.Linear(width, 1))

        def training_step(self, batch, batch_index):
            (x,) = batch
            loss = self.net(x).pow(2).mean()
            if self.global_step == self.hparams.nan_at_step:
                loss = loss * float("nan")
            if self.global_step == self.hparams.inf_grad_at_step:
                self.net[0].bias.register_hook(lambda grad: grad * float("inf"))
            return loss

        def configure_optimizers(self):
            return torch.optim.Adam(self.parameters(), lr=self.hparams.learning_rate)

    TinyStageModule.__name__ = TinyStageModule.__qualname__ = "TinyStage"
    TinyStageModule.__module__ = __name__
    return TinyStageModule


TinyStage = _tiny_stage()  # noqa: F811


def tiny_config(path: Path, run: Path, **model: object) -> Path:
    """A `vipr fit` config of TinyStage on tests/tiny_lightning.TinyData (8 steps an epoch), with the shipped checkpoint defaults."""
    config = {
        "trainer": {"accelerator": "cpu", "max_epochs": 1000, "max_steps": 40, "logger": False,
                    "enable_progress_bar": False, "enable_model_summary": False, "default_root_dir": str(run)},
        "model": {"class_path": "reliability_helpers.TinyStage", "init_args": dict(model)},
        "data": {"class_path": "tiny_lightning.TinyData", "init_args": {"size": 32}},
    }
    path.write_text(yaml.safe_dump(config))
    return path


class PoisonWeights(Callback):
    """Writes a NaN into the first weight after global step ``step`` (an overflow the gradients did not show)."""

    def __init__(self, step: int):
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            with torch.no_grad():
                next(pl_module.parameters()).view(-1)[0] = float("nan")


def pe_args(root: Path, run: Path, apr: Path, rpr: Path, *extra: str) -> list[str]:
    """`vipr fit` arguments for the PE on the tiny APR and RPR checkpoints (4 steps an epoch, 2 epochs)."""
    return ["--config", str(CONFIGS / "pe_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(root), "--data.batch_size", "8", "--dataset.cache_dir", str(run.parent / "cache"),
            "--data.init_args.apr_checkpoint", str(apr), "--data.init_args.rpr_checkpoint", str(rpr),
            "--trainer.limit_train_batches", "4", "--trainer.limit_val_batches", "1", "--trainer.max_epochs", "2",
            "--trainer.logger", "false", "--trainer.default_root_dir", str(run), *extra]
