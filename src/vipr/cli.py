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
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vipr.errors import ViprError

# Applied before any --config: what every stage shares.
DEFAULTS = Path(__file__).with_name("defaults.yaml")

LIGHTNING_COMMANDS = {
    "fit": "train a stage (APR, RPR, PE or E2E) from a config",
    "validate": "run one evaluation epoch on the validation split",
    "test": "evaluate on the test split",
    "predict": "write predictions",
}


@dataclass(frozen=True)
class Command:
    """An extra subcommand: ``module:function`` resolved lazily, so ``vipr --help`` stays fast."""

    target: str
    summary: str

    def function(self) -> Callable:
        module, name = self.target.split(":")
        return getattr(importlib.import_module(module), name)


EXTRA_COMMANDS = {
    "synth": Command("vipr.synth:synth", "generate a synthetic warehouse dataset (7-Scenes layout)"),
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

    return auto_cli(EXTRA_COMMANDS[name].function(), args=args, prog=f"vipr {name}",
                    parser_mode="omegaconf")


def lightning_cli_class():
    """The LightningCLI subclass with vipr's run-folder layout (DESIGN.md §5).

    ``trainer.default_root_dir`` is the run folder: unless a logger is configured, a CSVLogger
    logs straight into it (no ``lightning_logs/version_N``), so that ``config.yaml``,
    ``metrics.json`` and ``checkpoints/last.ckpt`` sit at ``runs/<name>/``.
    """
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.cli import LightningCLI
    from lightning.pytorch.loggers import CSVLogger

    class ViprCLI(LightningCLI):
        def add_arguments_to_parser(self, parser) -> None:
            # Always present, so every stage writes checkpoints/last.ckpt (see defaults.yaml).
            parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")

        def instantiate_trainer(self, **kwargs):
            trainer_config = self._get(self.config_init, "trainer", default={})
            if trainer_config.get("logger") in (None, True):
                root = trainer_config.get("default_root_dir") or "runs/default"
                trainer_config["logger"] = CSVLogger(save_dir=root, name="", version="")
            return super().instantiate_trainer(**kwargs)

    return ViprCLI


def run_lightning_cli(args: list[str] | None, run: bool = True):
    """Run LightningCLI on ``args`` (``fit --config …``), or on ``sys.argv`` when None.

    LightningCLI warns when it is given ``args`` while ``sys.argv`` also holds arguments, so
    the console script passes None. With ``run=False`` there is no subcommand in ``args``:
    model, data and trainer are only instantiated (the config tests do that).
    """
    from jsonargparse import set_parsing_settings
    from lightning.pytorch import LightningDataModule, LightningModule

    # "omegaconf+" resolves ${...} once all --config files are merged, so an overlay can refer
    # to a key that another file sets; written as ${trainer.max_epochs}, without the subcommand.
    set_parsing_settings(omegaconf_absolute_to_relative_paths=True)
    return lightning_cli_class()(
        LightningModule,
        LightningDataModule,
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
        # A requeued cluster job reruns into the same folder; refusing to overwrite the saved
        # config there would fail every resume (NOTES.md, LightningCLI).
        save_config_kwargs={"overwrite": True},
        auto_configure_optimizers=False,
    )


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
        elif args[0] in LIGHTNING_COMMANDS:
            run_lightning_cli(None if argv is None else args)
        else:
            print(f"vipr: error: unknown command {args[0]!r}; expected one of "
                  f"{', '.join([*LIGHTNING_COMMANDS, *EXTRA_COMMANDS])}", file=sys.stderr)
            return 2
    except ViprError as error:
        print(f"vipr: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vipr: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
