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

from vipr.errors import ViprError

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


def run_lightning_cli(args: list[str] | None):
    """Run LightningCLI on ``args`` (``fit --config …``), or on ``sys.argv`` when None.

    LightningCLI warns when it is given ``args`` while ``sys.argv`` also holds arguments, so
    the console script passes None.
    """
    from jsonargparse import set_parsing_settings
    from lightning.pytorch import LightningDataModule, LightningModule
    from lightning.pytorch.cli import LightningCLI

    # "omegaconf+" resolves ${...} once all --config files are merged, so an overlay can refer
    # to a key that another file sets; written as ${trainer.max_epochs}, without the subcommand.
    set_parsing_settings(omegaconf_absolute_to_relative_paths=True)

    return LightningCLI(
        LightningModule,
        LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        args=args,
        parser_kwargs={"parser_mode": "omegaconf+", "prog": "vipr"},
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
