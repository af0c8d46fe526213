"""The ``vipr`` command line: LightningCLI's ``fit|validate|test|predict`` and the tool commands.

``vipr fit|validate|test|predict --config …`` run the stages' LightningCLI
(:mod:`vipr.orchestration.lightning_cli`); ``vipr synth``, ``fetch``, ``pipeline``, ``report``,
``fuse``, ``export``, ``sweep``, ``cache-flow`` and the streaming ``vipr predict --images|--video|--bag``
are the tool commands (:mod:`vipr.orchestration.commands`). They are dispatched here, before
LightningCLI, because LightningCLI subcommands must be Trainer methods and would build a model,
data and trainer first. Every error meant for the user ends as one ``vipr: error: …`` line and exit
status 2; a run stopped by a signal exits 128 + its number.
"""

from __future__ import annotations

import os
import sys

from vipr.orchestration.commands import TOOLS, is_streaming_predict, run_tool
from vipr.orchestration.exit_status import exit_status
from vipr.orchestration.parsing import check_config_files

LIGHTNING_COMMANDS = {
    "fit": "train a stage (APR, RPR, PE or E2E) from a config",
    "validate": "run one evaluation epoch on the validation split",
    "test": "evaluate on the test split",
    "predict": "write predictions (--config: a dataset split; --images DIR|--video FILE|--bag BAG: streaming ViPR)",
}


def top_level_help() -> str:
    lines = ["usage: vipr COMMAND [options]   (vipr COMMAND --help for the options of one)", "",
             "ViPR: visual-odometry-aided pose regression (Ott et al., 2020).", "", "training (LightningCLI):"]
    lines += [f"  {name:<12}{summary}" for name, summary in LIGHTNING_COMMANDS.items()]
    lines += ["", "tools:"]
    lines += [f"  {name:<12}{tool.summary}" for name, tool in TOOLS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``vipr`` console script. Returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    # Lightning 2.6 still calls jsonargparse APIs deprecated in 4.49; the warnings are not
    # the user's to act on.
    os.environ.setdefault("JSONARGPARSE_DEPRECATION_WARNINGS", "off")
    if not args or args[0] in ("-h", "--help"):
        print(top_level_help())
        return 0 if args else 2
    return exit_status(lambda: dispatch(args, argv is None))


def dispatch(args: list[str], from_sys_argv: bool) -> int:
    command, rest = args[0], args[1:]
    if command in TOOLS or (command == "predict" and is_streaming_predict(rest)):
        check_config_files(rest)
        run_tool(command, rest)
    elif command in LIGHTNING_COMMANDS:
        from vipr.orchestration.lightning_cli import run_lightning_cli

        check_config_files(rest)
        run_lightning_cli(None if from_sys_argv else args)
    else:
        print(f"vipr: error: unknown command {command!r}; expected one of "
              f"{', '.join([*LIGHTNING_COMMANDS, *TOOLS])}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
