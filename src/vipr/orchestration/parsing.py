"""The one command-line layer's parsing rules, shared by LightningCLI and the tool commands.

* Every command parses with jsonargparse: one flag style (``--pe_checkpoint``, ``--dry_run``,
  dotted keys for sections such as ``--dataset.root``), ``--help`` listing every option, and
  ``--config FILE`` holding any of them.
* A parse error is one :class:`~vipr.core.errors.ConfigError` line naming the key (no usage
  block, no traceback; the CLI prints ``vipr: error: …`` and exits 2).
* Commands that run stages (``vipr pipeline``, ``vipr sweep``) pass the dotted options they do
  not know themselves (``--trainer.max_epochs 3``, ``--data.init_args.batch_size 8``) on to
  every stage they run (:func:`split_overrides`).
* A ``--config`` file must be plain YAML: :func:`check_config_files` names the file, line and
  problem (python tags are refused: configs hold plain values only).
* A stage config may build on recipes (``recipe: recipes/cpu/apr.yaml``, relative to it):
  :func:`expand_recipes` gives each as a ``--config`` before the file that names it, so an
  experiment is a recipe (configs/recipes/, no dataset) plus a dataset file and run folders.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml
from jsonargparse import ActionConfigFile, ArgumentParser

from vipr.core.errors import ConfigError

NOISE = ("Does not validate against any of the", "Subtypes:", "Errors:", "Expected a <class 'NoneType'>",
         "Given value type:", "Given value: Namespace(")


# What jsonargparse adds about the other types a value could have had (a callable's class path, a
# tensor subclass, an import path): nothing the user asked about.
ALTERNATIVES = (
    r"Type typing\.Callable\[.*?\] expects a function or a callable class: ",
    r"Expected a path but [^;]* either not accessible or invalid; ",
    r"; Expected a dot import path string: [^;]*",
    r"; Not a valid subclass of \w+",
    r"; Subclass types expect one of: .*?(?=; Given value)",
    r"\. Got value: Namespace\(.*?\)\)(?=;)",
)
LONGEST = 400
# Class paths that moved (docs/design.md §8): a config written for the old one is told the new one.
MOVED = {
    "vipr.data.stage_inputs.": "vipr.stages.pe_inputs.",
    "vipr.data.tracks.": "vipr.stages.pe_tracks.",
}


def condensed_parse_error(message: str) -> str:
    """jsonargparse's multi-line type errors as one line: the key, what was expected, the value given."""
    lines = [line.strip().lstrip("- ").strip() for line in message.splitlines()]
    line = "; ".join(line for line in lines if line and not line.startswith(NOISE)).replace(":;", ":")
    for pattern in ALTERNATIVES:
        line = re.sub(pattern, "", line)
    line = line if len(line) <= LONGEST else line[:LONGEST - 1] + "…"
    moved = [f"{old}… is now {new}…" for old, new in MOVED.items() if old in message]
    return "; ".join([line, *moved])


class OneLineErrors:
    """Mixin for jsonargparse parsers: a parse error raises one ConfigError line naming the key."""

    def error(self, message: str, ex: Exception | None = None):
        if not self.exit_on_error:
            return super().error(message, ex)
        raise ConfigError(f"{condensed_parse_error(message)} (`{self.prog.replace(' [options]', '')} --help` "
                          "lists the options)")


class ToolParser(OneLineErrors, ArgumentParser):
    """The parser of a tool command: one-line errors (jsonargparse builds nested parsers of this class too)."""


def tool_parser(prog: str, description: str) -> ToolParser:
    """A tool command's parser, with ``--config FILE`` holding any of its options."""
    parser = ToolParser(prog=prog, description=description, parser_mode="omegaconf")
    parser.add_argument("--config", action=ActionConfigFile, help="a YAML file holding any of these options")
    return parser


def split_overrides(parser: ArgumentParser, args: list[str]) -> tuple[list[str], list[str]]:
    """``(own, overrides)``: the arguments ``parser`` knows, and the dotted options it does not
    (each with its value), which a command hands to every stage it runs."""
    known = set(parser._option_string_actions)
    own: list[str] = []
    overrides: list[str] = []
    index = 0
    while index < len(args):
        argument = args[index]
        key = argument.split("=", 1)[0]
        if argument.startswith("--") and "." in key and key not in known:
            takes_next = "=" not in argument and index + 1 < len(args) and not args[index + 1].startswith("--")
            overrides += args[index:index + 1 + takes_next]
            index += 1 + takes_next
            continue
        own.append(argument)
        index += 1
    return own, overrides


def config_paths(args: list[str]) -> list[Path]:
    """The files given with ``--config FILE``, ``--config=FILE`` or ``-c FILE``."""
    paths = []
    for index, argument in enumerate(args):
        if argument in ("-c", "--config") and index + 1 < len(args):
            paths.append(Path(args[index + 1]))
        elif argument.startswith("--config="):
            paths.append(Path(argument.split("=", 1)[1]))
    return paths


def read_yaml(path: str | Path, what: str = "--config"):
    """``yaml.safe_load`` of a file (constructs no Python objects); ConfigError naming the file, line and problem."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        if "python/" in str(error):
            problem = f"{problem} (python tags are refused: configs hold plain values only)"
        raise ConfigError(f"{what} {where}: not a plain YAML config: {problem}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{what} {path}: cannot read it ({error})") from None


def check_config_files(args: list[str]) -> None:
    """Read every ``--config`` file of ``args`` safely first (jsonargparse names neither the file
    nor, for python tags, that they are refused on purpose); a missing file is jsonargparse's to name."""
    for path in config_paths(args):
        if path.is_file():
            read_yaml(path)


def recipes_of(path: Path, chain: tuple[Path, ...] = ()) -> list[Path]:
    """The configs a ``--config`` file's ``recipe:`` key names (relative to it; a recipe may name
    its own), in the order they apply: each recipe's recipes before it, all before ``path``."""
    if not path.is_file():
        return []  # jsonargparse names a missing --config file
    values = read_yaml(path)
    named = values.get("recipe") if isinstance(values, dict) else None
    if named is None:
        return []
    if isinstance(named, str):
        named = [named]
    if not isinstance(named, list) or not all(isinstance(name, str) for name in named):
        raise ConfigError(f"--config {path}: recipe must be a file or a list of files, got {named!r}")
    chain, found = (*chain, path.resolve()), []
    for name in named:
        recipe = (path.parent / name).resolve()
        if not recipe.is_file():
            raise ConfigError(f"--config {path}: recipe {name} does not exist (looked for {recipe})")
        if recipe in chain:
            raise ConfigError(f"--config {path}: recipe {name} names itself through its own recipes")
        found += [*recipes_of(recipe, chain), recipe]
    return found


def expand_recipes(args: list[str]) -> list[str]:
    """``args`` with each ``--config FILE`` preceded by ``--config RECIPE`` for the recipes FILE
    names (an experiment is a recipe plus a dataset). The later file wins where
    both set a key, as for any ``--config`` given twice."""
    expanded, index = [], 0
    while index < len(args):
        argument = args[index]
        if argument in ("-c", "--config") and index + 1 < len(args):
            path, taken = args[index + 1], 2
        elif argument.startswith("--config="):
            path, taken = argument.split("=", 1)[1], 1
        else:
            expanded.append(argument)
            index += 1
            continue
        for recipe in recipes_of(Path(path)):
            expanded += ["--config", str(recipe)]
        expanded += args[index:index + taken]
        index += taken
    return expanded
