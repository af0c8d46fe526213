"""``vipr fit|validate|test|predict``: the LightningCLI of every stage.

OmegaConf parser mode: several ``--config`` files compose left to right, ``${...}`` interpolation
works. The models and data modules are chosen in YAML by ``class_path``, so that one CLI serves
the APR, RPR, PE and E2E stages; ``defaults.yaml`` is applied before every ``--config``. Besides
Lightning's own sections it has ``dataset`` (the dataset section, linked into the data module),
``checkpoint`` (:class:`vipr.callbacks.ResumeCheckpoint`) and ``nonfinite``
(:class:`vipr.callbacks.NonFiniteGuard`).

``trainer.default_root_dir`` is the run folder ``runs/<name>/`` (docs/design.md, "Run folders"):
``config.yaml`` (of the fit), ``checkpoints/last.ckpt``, ``metrics.json`` and ``predictions/`` sit
directly in it. Unless a logger is configured, a CSVLogger writes
``logs/<command>/version_N/metrics.csv`` there, a new version per run, so that a resumed or test
run never overwrites the metrics of an earlier one, and a WandbLogger writes an offline run under
``wandb/`` (:mod:`vipr.orchestration.loggers`; ``WANDB_MODE=disabled`` leaves it out).

This module imports Lightning; :mod:`vipr.orchestration.cli` imports it only for these commands.
"""

from __future__ import annotations

import shutil
import signal
import sys
from pathlib import Path

import lightning.pytorch
import yaml
from jsonargparse import set_parsing_settings
from lightning.fabric.plugins.io.checkpoint_io import CheckpointIO
from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback
from lightning.pytorch.utilities.exceptions import MisconfigurationException, SIGTERMException

from vipr.callbacks import NonFiniteGuard, ResumeCheckpoint
from vipr.core.errors import ConfigError, TrainingInterrupted, ViprError
from vipr.core.files import atomic_write_text
from vipr.data.settings import DatasetSettings
from vipr.orchestration.checkpoint_io import AtomicCheckpointIO, check_checkpoint_stage, resolve_ckpt_path
from vipr.orchestration.loggers import RunImages, default_loggers
from vipr.orchestration.parsing import OneLineErrors, expand_recipes
from vipr.orchestration.ranges import check_options

# Applied before any --config: what every stage shares.
DEFAULTS = Path(__file__).with_name("defaults.yaml")
COMMANDS = ("fit", "validate", "test", "predict")
LIGHTNING = Path(lightning.pytorch.__file__).parents[1]


class RunFolderSaveConfig(SaveConfigCallback):
    """Saves the resolved config of a fit as ``<run folder>/config.yaml`` (other commands:
    in their log folder), overwriting, so that a requeued job reruns into its folder."""

    def setup(self, trainer, pl_module, stage: str) -> None:
        if self.already_saved:
            return
        folder = Path(trainer.default_root_dir if stage == "fit" else trainer.log_dir)
        config = self.config.clone()
        if "recipe" in config:
            # The saved config holds what the recipes set; their paths (relative to configs/) would
            # not resolve from the run folder.
            config.recipe = None
        if trainer.is_global_zero:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / self.config_filename
            if self.multifile:
                self.parser.save(config, str(path), skip_none=False, overwrite=True, multifile=True)
            else:
                # Atomic: a full disk leaves the previous config.yaml, and names the file (DiskFull).
                # Validated when parsed (see ViprCLI._dump_config).
                atomic_write_text(path, self.parser.dump(config, skip_none=False, skip_validation=True))
        self.already_saved = True


class ViprArgumentParser(OneLineErrors, LightningArgumentParser):
    """Parse errors as one :class:`ConfigError` line naming the key (no usage block, no traceback)."""


class ViprCLI(LightningCLI):
    def __init__(self, *args, only: str | None = None, test_after_fit: Path | None = None, **kwargs) -> None:
        # The one subcommand the arguments name: only its parser is built. Each subcommand's
        # parser introspects the trainer, the stages and the callbacks anew, a large part of a
        # command's start-up, and a command only ever parses its own.
        self.only = only
        self.test_after_fit = test_after_fit
        super().__init__(*args, **kwargs)

    def subcommands(self) -> dict[str, set[str]]:  # a staticmethod in Lightning, called as self.subcommands()
        every = LightningCLI.subcommands()
        return {self.only: every[self.only]} if self.only in every else every

    def add_arguments_to_parser(self, parser) -> None:
        # The dataset section every stage of a dataset shares (configs/datasets/), handed to
        # the data module's `dataset` argument (a data module without one ignores it).
        parser.add_argument("--dataset", type=DatasetSettings, default=DatasetSettings(),
                            help="the dataset: root, format, scenes, image sizes, flow, validation split "
                                 "(a file of configs/datasets/, or --dataset.root DIR …)")
        parser.link_arguments("dataset", "data.init_args.dataset")
        # Read before parsing (vipr.orchestration.parsing.expand_recipes); accepted here so that
        # a config may hold it.
        parser.add_argument("--recipe", type=str | list[str] | None, default=None,
                            help="in a config file: the recipes it builds on (configs/recipes/, relative to "
                                 "the file), applied before it")
        # Always present, so every stage writes checkpoints/last.ckpt at every epoch end, on
        # a time interval and when stopped (vipr.callbacks.ResumeCheckpoint).
        parser.add_lightning_class_args(ResumeCheckpoint, "checkpoint")
        # Always present too: a NaN/Inf loss or gradient stops (or skips) its step, named.
        parser.add_lightning_class_args(NonFiniteGuard, "nonfinite")

    def parse_arguments(self, parser, args) -> None:
        super().parse_arguments(parser, args)
        # Every value in its range before anything is seeded or built (vipr.orchestration.ranges).
        subcommand = self.config.get("subcommand")
        check_options(self.config[subcommand] if subcommand else self.config)

    def _dump_config(self) -> None:
        # Lightning's, which the model's and data module's hyperparameters are read from, without
        # validating the config again: it was validated when parsed, and validating it anew for
        # each dump was a fifth of a short command's start-up.
        if hasattr(self, "config_dump"):
            return
        dumped = self.parser.dump(self.config, skip_link_targets=False, skip_none=False, format="yaml",
                                  skip_validation=True)
        self.config_dump = yaml.safe_load(dumped)
        if "subcommand" in self.config:
            self.config_dump = self.config_dump[self.config.subcommand]

    def before_instantiate_classes(self) -> None:
        link_zones(self.config[self.subcommand] if self.subcommand else self.config)

    def instantiate_trainer(self, **kwargs):
        trainer_config = self._get(self.config_init, "trainer", default={})
        root = Path(trainer_config.get("default_root_dir") or "runs/default")
        # Whether this command makes the run folder (see _run_subcommand).
        self.run_folder, self.run_folder_is_new = root, not root.exists()
        callbacks = [self._get(self.config_init, key) for key in self._parser(self.subcommand).callback_keys]
        if trainer_config.get("logger") in (None, True):
            # CSV and wandb offline (vipr/loggers.py); the images callback logs the run's plots.
            trainer_config["logger"] = default_loggers(root, self.subcommand or "run")
            callbacks.append(RunImages())
        for callback in callbacks:
            if isinstance(callback, ModelCheckpoint) and callback.dirpath is None:
                callback.dirpath = str(root / "checkpoints")
        if trainer_config.get("enable_checkpointing") is False:
            callbacks = [callback for callback in callbacks if not isinstance(callback, ModelCheckpoint)]
        # Atomic, fsynced checkpoint writes in the run folder, weights-only loads
        # (vipr.orchestration.checkpoint_io), unless the config brings its own CheckpointIO plugin.
        plugins = trainer_config.get("plugins") or []
        plugins = list(plugins) if isinstance(plugins, (list, tuple)) else [plugins]
        if not any(isinstance(plugin, CheckpointIO) for plugin in plugins):
            trainer_config["plugins"] = [*plugins, AtomicCheckpointIO()]
        # Lightning's own instantiate_trainer, with the callback list decided above.
        try:
            return self._instantiate_trainer({**trainer_config, **kwargs}, callbacks)
        except MisconfigurationException as error:
            raise ConfigError(f"trainer: {error}") from None

    def instantiate_classes(self) -> None:
        # jsonargparse wraps an error raised in a model's or data module's __init__ (a
        # ConfigError naming the bad value) into a ValueError about union subtypes; show ours.
        try:
            super().instantiate_classes()
        except (ValueError, TypeError) as error:
            cause = error.__cause__
            while cause is not None and not isinstance(cause, ViprError):
                cause = cause.__cause__
            if cause is None:
                raise
            raise cause from None

    def _parse_ckpt_path(self) -> None:
        # Lightning reads an explicit ckpt_path here (weights-only) and replaces the configured
        # model class and arguments by the checkpoint's own (for test, validate and predict): a
        # fit of the APR given an RPR checkpoint would silently train an RPR. Refuse another
        # stage's checkpoint first, and a missing, pickled or unreadable file with a one-line error.
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        checkpoint = None
        if ckpt_path is not None and ckpt_path not in ("last", "best", "hpc"):
            checkpoint = check_checkpoint_stage(ckpt_path, self.config[subcommand].get("model"))
        if subcommand == "fit" or checkpoint is None:
            # A resume builds the model from the config, as `--ckpt_path last` does, so that a changed
            # argument is refused by name when the checkpoint loads (vipr.stages.checkpoints.check_resume)
            # rather than silently replaced by the checkpoint's.
            return
        # Lightning's own step (LightningCLI._parse_ckpt_path) on the checkpoint read once above,
        # its tensors mapped rather than read: only the hyperparameters are wanted here.
        hparams = dict(checkpoint.get("hyper_parameters", {}))
        hparams.pop("_instantiator", None)
        if not hparams:
            return
        if "_class_path" in hparams:
            hparams = {"class_path": hparams.pop("_class_path"), "dict_kwargs": hparams}
        self.config = self.parser.parse_object({subcommand: {"model": hparams}}, self.config)

    def _run_subcommand(self, subcommand: str) -> None:
        try:
            try:
                super()._run_subcommand(subcommand)
                if subcommand == "fit" and self.test_after_fit is not None:
                    self._test_after_fit()
            except (MisconfigurationException, ValueError) as error:
                # A combination Lightning refuses once the loops start (ranges.py checks each value):
                # its MisconfigurationException, or a ValueError raised in Lightning's own code.
                if not isinstance(error, MisconfigurationException) and not raised_in_lightning(error):
                    raise
                raise ConfigError(f"trainer: {' '.join(str(error).split())}") from None
        except ViprError:
            # A configuration or data error before anything was trained: the run folder this
            # command made holds only its logs and an empty wandb run, so it goes.
            self._remove_new_run_folder()
            raise

    def _test_after_fit(self) -> None:
        """``vipr test … --ckpt_path <test_after_fit>`` with this fit's trainer, model and data module.

        The pipeline's stages (vipr.orchestration.pipeline.fit_here): a second LightningCLI would
        parse, check and build the same config again, most of a short stage's time. The model is
        a fresh instance of the same class and saved hyperparameters, as ``vipr test`` builds it
        from the checkpoint, so that nothing the fit left on the module but not in the checkpoint
        reaches the test; a module that saves none (a method of one's own may not) is tested
        as it is, with the checkpoint's weights loaded. The data module keeps what its fit
        already read. Test metrics go to the fit's loggers: one CSV log and one wandb run.
        """
        # LightningCLI's own entries (_class_path, _instantiator) are not arguments.
        arguments = {key: value for key, value in self.model.hparams.items() if not key.startswith("_")}
        model = type(self.model)(**arguments) if arguments else self.model
        self.trainer.test(model, datamodule=self.datamodule, ckpt_path=str(self.test_after_fit))

    def _remove_new_run_folder(self) -> None:
        folder = getattr(self, "run_folder", None)
        if folder is None or not self.run_folder_is_new or not folder.is_dir():
            return
        if any((folder / "checkpoints").glob("*.ckpt")):
            return
        wandb = sys.modules.get("wandb")
        if wandb is not None and getattr(wandb, "run", None) is not None:
            try:
                wandb.finish()  # its files close before the folder goes
            except Exception:  # noqa: BLE001 - cleaning up after the error the user sees
                pass
        shutil.rmtree(folder, ignore_errors=True)

    def _prepare_subcommand_kwargs(self, subcommand: str) -> dict:
        kwargs = super()._prepare_subcommand_kwargs(subcommand)
        if "ckpt_path" in kwargs:
            # `last` also considers SLURM hpc checkpoints; see vipr.orchestration.checkpoint_io.
            kwargs["ckpt_path"] = resolve_ckpt_path(self.trainer, subcommand, kwargs["ckpt_path"])
        return kwargs


def link_zones(config) -> None:
    """The flow's zone count has one owner, ``dataset.flow.zones`` (vipr.flow.settings): a stage
    whose network reads zone features (``model.zones``, None by default) is built for it. A
    ``model.zones`` given otherwise (or restored from a checkpoint) must agree."""
    model = config.get("model")
    arguments = model.get("init_args") if model is not None and hasattr(model, "get") else None
    if arguments is None or "zones" not in arguments:
        return
    zones = config.get("dataset.flow.zones")
    if zones is None:
        return
    if arguments.zones is None:
        arguments.zones = zones
    elif arguments.zones != zones:
        raise ConfigError(f"model.zones is {arguments.zones} but dataset.flow.zones is {zones}; the network must "
                          "read the zone count the data module serves (set dataset.flow.zones only)")


def raised_in_lightning(error: BaseException) -> bool:
    """Whether ``error`` was raised by Lightning's own code (the innermost frame is in its package)."""
    frame = error.__traceback__
    while frame is not None and frame.tb_next is not None:
        frame = frame.tb_next
    return frame is not None and Path(frame.tb_frame.f_code.co_filename).is_relative_to(LIGHTNING)


def run_lightning_cli(args: list[str] | None, run: bool = True, test_after_fit: Path | None = None):
    """Run LightningCLI on ``args`` (``fit --config …``), or on ``sys.argv`` when None.

    With ``test_after_fit`` (a checkpoint the fit writes, ``<run>/checkpoints/last.ckpt``) a fit
    goes on to test that checkpoint in the same command (see ``ViprCLI._test_after_fit``).

    LightningCLI warns when it is given ``args`` while ``sys.argv`` also holds arguments, so
    the console script passes None. With ``run=False`` there is no subcommand in ``args``:
    model, data and trainer are only instantiated (the config tests do that).
    """
    # "omegaconf+" resolves ${...} once all --config files are merged, so an overlay can refer
    # to a key that another file sets; written as ${trainer.max_epochs}, without the subcommand.
    set_parsing_settings(omegaconf_absolute_to_relative_paths=True)
    words = sys.argv[1:] if args is None else args
    expanded = expand_recipes(words)
    if expanded != words:
        if args is None:
            # Lightning's DDP launcher starts the other ranks with sys.argv: they get the recipes too.
            sys.argv[1:] = expanded
        else:
            args = expanded
        words = expanded
    only = words[0] if run and words and words[0] in COMMANDS else None
    try:
        return ViprCLI(
            LightningModule,
            LightningDataModule,
            save_config_callback=RunFolderSaveConfig,
            parser_class=ViprArgumentParser,
            subclass_mode_model=True,
            subclass_mode_data=True,
            args=args,
            parser_kwargs={
                "parser_mode": "omegaconf+",
                "prog": "vipr",
                **({command: {"default_config_files": [str(DEFAULTS)]} for command in ((only,) if only else COMMANDS)}
                   if run else {"default_config_files": [str(DEFAULTS)]}),
            },
            run=run,
            # The optimiser and scheduler are the stages' own arguments (model.optimizer,
            # model.lr_scheduler): their parameter groups learn at different rates.
            auto_configure_optimizers=False,
            only=only,
            test_after_fit=test_after_fit,
        )
    except SIGTERMException:
        # Raised by Lightning's loops between batches, where a fit wrote last.ckpt first
        # (vipr.callbacks.ResumeCheckpoint.on_exception).
        raise TrainingInterrupted("stopped by SIGTERM; a fit wrote checkpoints/last.ckpt in its run folder first; "
                                  "the same command with --ckpt_path last resumes there", signal.SIGTERM) from None
