"""The ``vipr`` command line.

``vipr fit|validate|test|predict`` are a LightningCLI (OmegaConf parser mode: several
``--config`` files compose left to right, ``${...}`` interpolation works). The models and data
modules are chosen in YAML by ``class_path``, so that one CLI serves the APR, RPR and PE stages.

The other commands (``vipr synth``, …) are plain typed functions dispatched *before*
LightningCLI: LightningCLI subcommands must be Trainer methods and would build a model, data
and trainer first, and they cannot have hyphenated names (see ../shared/NOTES.md).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vipr.core.errors import ConfigError, TrainingInterrupted, ViprError

# Applied before any --config: what every stage shares.
DEFAULTS = Path(__file__).with_name("defaults.yaml")

LIGHTNING_COMMANDS = {
    "fit": "train a stage (APR, RPR, PE or E2E) from a config",
    "validate": "run one evaluation epoch on the validation split",
    "test": "evaluate on the test split",
    "predict": "write predictions (--config: a dataset split; --images DIR|--video FILE: streaming ViPR)",
}


@dataclass(frozen=True)
class Command:
    """An extra subcommand: ``module:function`` resolved lazily, so ``vipr --help`` stays fast."""

    target: str
    summary: str
    # The function takes the raw argument list (it parses a LightningCLI config itself)
    # instead of typed keyword-only parameters.
    raw_arguments: bool = False

    def function(self) -> Callable:
        module, name = self.target.split(":")
        return getattr(importlib.import_module(module), name)


EXTRA_COMMANDS = {
    "synth": Command("vipr.synth:synth", "generate a synthetic warehouse dataset (7-Scenes layout)"),
    "cache-flow": Command("vipr.orchestration.cache_flow:cache_flow", "fill the flow cache of a config ahead of training",
                          raw_arguments=True),
    "pipeline": Command("vipr.orchestration.pipeline:command", "the main job: data, APR, RPR, PE and baselines, then the report",
                        raw_arguments=True),
    "report": Command("vipr.runs.report:command", "rebuild the paper's Table 1 from tested run folders",
                      raw_arguments=True),
    "fuse": Command("vipr.baselines.fusion:command", "classical baseline: EKF + RTS smoother fusing tested APR and RPR runs",
                    raw_arguments=True),
    "export": Command("vipr.inference.export:export_command", "export the APR, RPR and PE networks (torch.export)",
                      raw_arguments=True),
    "sweep": Command("vipr.orchestration.sweep:sweep", "grid search over config values (local runs or one SLURM job array)",
                     raw_arguments=True),
}


def top_level_help() -> str:
    lines = ["usage: vipr COMMAND [options]   (vipr COMMAND --help for the options of one)", "",
             "ViPR: visual-odometry-aided pose regression (Ott et al., 2020).", "", "training (LightningCLI):"]
    lines += [f"  {name:<12}{summary}" for name, summary in LIGHTNING_COMMANDS.items()]
    lines += ["", "tools:"]
    lines += [f"  {name:<12}{command.summary}" for name, command in EXTRA_COMMANDS.items()]
    return "\n".join(lines)


def run_extra_command(name: str, args: list[str]):
    """Parse ``args`` into the keyword-only parameters of the command's function and call it."""
    from jsonargparse import auto_cli

    command = EXTRA_COMMANDS[name]
    if command.raw_arguments:
        return command.function()(args)
    return auto_cli(command.function(), args=args, prog=f"vipr {name}", parser_mode="omegaconf")


def streaming_predict(args: list[str]) -> bool:
    """Run ``vipr predict --images|--video …`` (streaming ViPR) and return True; False leaves
    ``vipr predict --config …`` to LightningCLI."""
    from vipr.inference.command import is_streaming, predict

    if not is_streaming(args):
        return False
    predict(args)
    return True


def lightning_cli_class():
    """The LightningCLI subclass with vipr's run-folder layout (DESIGN.md §5).

    ``trainer.default_root_dir`` is the run folder ``runs/<name>/``: ``config.yaml`` (of the
    fit), ``checkpoints/last.ckpt``, ``metrics.json`` and ``predictions/`` sit directly in it.
    Unless a logger is configured, a CSVLogger writes ``logs/<command>/version_N/metrics.csv``
    there, a new version per run, so that a resumed or test run never overwrites the metrics
    of an earlier one, and a WandbLogger writes an offline run under ``wandb/`` (see
    :mod:`vipr.orchestration.loggers`; ``WANDB_MODE=disabled`` leaves it out).
    """
    from lightning.fabric.plugins.io.checkpoint_io import CheckpointIO
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback

    from vipr.orchestration.checkpoint_io import AtomicCheckpointIO, check_checkpoint_stage, resolve_ckpt_path
    from vipr.orchestration.loggers import RunImages, default_loggers

    class RunFolderSaveConfig(SaveConfigCallback):
        """Saves the resolved config of a fit as ``<run folder>/config.yaml`` (other commands:
        in their log folder), overwriting, so that a requeued job reruns into its folder."""

        def setup(self, trainer, pl_module, stage: str) -> None:
            if self.already_saved:
                return
            folder = Path(trainer.default_root_dir if stage == "fit" else trainer.log_dir)
            if trainer.is_global_zero:
                folder.mkdir(parents=True, exist_ok=True)
                self.parser.save(self.config, str(folder / self.config_filename), skip_none=False,
                                 overwrite=True, multifile=self.multifile)
            self.already_saved = True

    class ViprArgumentParser(LightningArgumentParser):
        """Parse errors as one :class:`ConfigError` line naming the key (no usage block, no traceback)."""

        def error(self, message: str, ex: Exception | None = None):
            if not self.exit_on_error:
                return super().error(message, ex)
            raise ConfigError(f"{condensed_parse_error(message)} (`{self.prog.replace(' [options]', '')} --help` "
                              "lists the options)")

    class ViprCLI(LightningCLI):
        def add_arguments_to_parser(self, parser) -> None:
            from vipr.callbacks import NonFiniteGuard, ResumeCheckpoint

            # Always present, so every stage writes checkpoints/last.ckpt at every epoch end, on
            # a time interval and when stopped (vipr.callbacks.ResumeCheckpoint).
            parser.add_lightning_class_args(ResumeCheckpoint, "checkpoint")
            # Always present too: a NaN/Inf loss or gradient stops (or skips) its step, named.
            parser.add_lightning_class_args(NonFiniteGuard, "nonfinite")

        def instantiate_trainer(self, **kwargs):
            trainer_config = self._get(self.config_init, "trainer", default={})
            root = Path(trainer_config.get("default_root_dir") or "runs/default")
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
            return self._instantiate_trainer({**trainer_config, **kwargs}, callbacks)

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
            # model class and arguments by the checkpoint's own: a fit of the APR given an RPR
            # checkpoint would silently train an RPR. Refuse another stage's checkpoint first,
            # and a missing, pickled or unreadable file with a one-line error.
            subcommand = self.config.get("subcommand")
            ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
            if ckpt_path is not None and ckpt_path not in ("last", "best", "hpc"):
                check_checkpoint_stage(ckpt_path, self.config[subcommand].get("model"))
            super()._parse_ckpt_path()

        def _prepare_subcommand_kwargs(self, subcommand: str) -> dict:
            kwargs = super()._prepare_subcommand_kwargs(subcommand)
            if "ckpt_path" in kwargs:
                # `last` also considers SLURM hpc checkpoints; see vipr.orchestration.checkpoint_io.
                kwargs["ckpt_path"] = resolve_ckpt_path(self.trainer, subcommand, kwargs["ckpt_path"])
            return kwargs

    ViprCLI.parser_class_default = ViprArgumentParser
    return ViprCLI, RunFolderSaveConfig


def check_config_files(args: list[str]) -> None:
    """ConfigError naming the file, line and problem for a ``--config`` file that is not safe YAML.

    jsonargparse's own message names neither the file nor, for python tags, that they are refused
    on purpose. yaml.safe_load constructs no Python objects, so reading a file here runs nothing.
    """
    import yaml

    for index, arg in enumerate(args):
        if arg in ("-c", "--config") and index + 1 < len(args):
            path = Path(args[index + 1])
        elif arg.startswith("--config="):
            path = Path(arg.split("=", 1)[1])
        else:
            continue
        if not path.is_file():
            continue  # jsonargparse names a missing file (or parses an inline config) itself
        try:
            yaml.safe_load(path.read_text())
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
            problem = getattr(error, "problem", None) or str(error).splitlines()[0]
            if "python/" in str(error):
                problem = f"{problem} (python tags are refused: configs hold plain values only)"
            raise ConfigError(f"--config {where}: not a plain YAML config: {problem}") from None
        except (OSError, UnicodeDecodeError) as error:
            raise ConfigError(f"--config {path}: cannot read it ({error})") from None


def condensed_parse_error(message: str) -> str:
    """jsonargparse's multi-line type errors as one line: the key, what was expected, the value given."""
    noise = ("Does not validate against any of the", "Subtypes:", "Errors:", "Expected a <class 'NoneType'>",
             "Given value type:", "Given value: Namespace(")
    lines = [line.strip().lstrip("- ").strip() for line in message.splitlines()]
    return "; ".join(line for line in lines if line and not line.startswith(noise)).replace(":;", ":")


def run_lightning_cli(args: list[str] | None, run: bool = True):
    """Run LightningCLI on ``args`` (``fit --config …``), or on ``sys.argv`` when None.

    LightningCLI warns when it is given ``args`` while ``sys.argv`` also holds arguments, so
    the console script passes None. With ``run=False`` there is no subcommand in ``args``:
    model, data and trainer are only instantiated (the config tests do that).
    """
    from jsonargparse import set_parsing_settings
    from lightning.pytorch import LightningDataModule, LightningModule
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    # "omegaconf+" resolves ${...} once all --config files are merged, so an overlay can refer
    # to a key that another file sets; written as ${trainer.max_epochs}, without the subcommand.
    set_parsing_settings(omegaconf_absolute_to_relative_paths=True)
    cli_class, save_config_class = lightning_cli_class()
    try:
        return cli_class(
            LightningModule,
            LightningDataModule,
            save_config_callback=save_config_class,
            parser_class=cli_class.parser_class_default,
            subclass_mode_model=True,
            subclass_mode_data=True,
            args=args,
            parser_kwargs={
                "parser_mode": "omegaconf+",
                "prog": "vipr",
                **({command: {"default_config_files": [str(DEFAULTS)]} for command in LIGHTNING_COMMANDS}
                   if run else {"default_config_files": [str(DEFAULTS)]}),
            },
            run=run,
            auto_configure_optimizers=False,
        )
    except SIGTERMException:
        # Raised by Lightning's loops between batches, where a fit wrote last.ckpt first
        # (vipr.callbacks.ResumeCheckpoint.on_exception).
        raise TrainingInterrupted("stopped by SIGTERM; a fit wrote checkpoints/last.ckpt in its run folder first; "
                                  "the same command with --ckpt_path last resumes there", signal.SIGTERM) from None


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``vipr`` console script. Returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    # Lightning 2.6 still calls jsonargparse APIs deprecated in 4.49; the warnings are not
    # the user's to act on.
    os.environ.setdefault("JSONARGPARSE_DEPRECATION_WARNINGS", "off")
    try:
        if not args or args[0] in ("-h", "--help"):
            print(top_level_help())
            return 0 if args else 2
        if args[0] in EXTRA_COMMANDS:
            run_extra_command(args[0], args[1:])
        elif args[0] == "predict" and streaming_predict(args[1:]):
            pass
        elif args[0] in LIGHTNING_COMMANDS:
            check_config_files(args[1:])
            run_lightning_cli(None if argv is None else args)
        else:
            print(f"vipr: error: unknown command {args[0]!r}; expected one of "
                  f"{', '.join([*LIGHTNING_COMMANDS, *EXTRA_COMMANDS])}", file=sys.stderr)
            return 2
    except TrainingInterrupted as error:
        print(f"vipr: {error}", file=sys.stderr)
        return 128 + error.signal_number
    except ViprError as error:
        print(f"vipr: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vipr: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
