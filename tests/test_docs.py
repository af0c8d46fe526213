"""Every `vipr` command the documentation shows still parses, and every link in it resolves.

README.md, docs/*.md and benchmarks/README.md show `vipr …` command lines in fenced code blocks
(```bash, ```sh, unlabelled, and the `$ ` lines of ```text blocks) and in inline code. A renamed
command or flag would leave them stale without anyone noticing, so each line is a case named by
its file and line number:

* The cheap ones run as they stand, in-process through ``vipr.orchestration.cli.main``: `--help`
  (and `--model.help CLASS`), `--print_config`, `vipr sweep … --dry_run`, and the error examples
  whose output a ```text block shows (`$ vipr fit … --data.batch_size -1` then `vipr: error: …`),
  which must exit 2 with that line.
* Every other fenced line (fit, pipeline, synth, fetch, …) is checked without running it: each
  `--flag` it uses must be one that `vipr <command> --help` lists (a dotted key below a subclass
  section such as `--model.optimizer.weight_decay` is accepted under that section; `vipr pipeline`
  and `vipr sweep` hand the dotted keys they do not know to their stages, so those are checked
  against `vipr fit`'s). Then, where every config file it names is in the repository, it is
  parsed with `--print_config` appended, which reads every flag and config and trains nothing.
* Inline code (`vipr fit --config … --ckpt_path last` in a sentence) is only flag-checked.

Commands run with the working directory at a temporary copy of configs/ (the docs' paths are
relative to the repository root), so nothing a command writes can land in the repository, and
each run must leave that directory as it found it: a `--help` or a `--print_config` that writes
is a bug. Identical commands run once; each command's `--help` is read once.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import io
import os
import re
import shlex
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from vipr.orchestration.cli import LIGHTNING_COMMANDS, main
from vipr.orchestration.commands import TOOLS, is_streaming_predict

REPOSITORY = Path(__file__).resolve().parent.parent
DOCUMENTS = [REPOSITORY / "README.md", *sorted((REPOSITORY / "docs").glob("*.md")),
             REPOSITORY / "benchmarks" / "README.md"]
COMMANDS = [*LIGHTNING_COMMANDS, *TOOLS]
# Fenced blocks whose lines are shell commands; in ```text blocks only the `$ ` lines are.
SHELL_LABELS = {"bash", "sh", "shell", "console", ""}
# Words that may stand before `vipr` on a command line (a job step, a container run).
WRAPPERS = {"srun", "docker", "apptainer", "singularity", "time", "exec", "sudo"}
# `vipr` itself, or the image built from the Dockerfile (its entry point is `vipr`).
ENTRY_POINTS = {"vipr", "vipr.sif"}
COMMAND_WORD = re.compile(r"^(?:[a-z][a-z-]*(?:\|[a-z][a-z-]*)*|[A-Z][A-Z_]*|-h|--help)$")
FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
HEREDOC = re.compile(r"<<-?\s*['\"]?(\w+)['\"]?")
SEPARATORS = {"&&", "||", ";", "|"}
FLAG = re.compile(r"^--?[A-Za-z]")
LIGHTNING_HELP_CONFIG = "configs/apr_quickstart.yaml"  # LightningCLI's `predict --help` needs a --config


@dataclass(frozen=True)
class Shown:
    """One `vipr` command line of a document: where it is, its words after `vipr`, and how it is shown."""

    where: str  # "docs/cluster.md:24"
    words: tuple[str, ...]
    inline: bool = False
    error: str | None = None  # the `vipr: error: …` line a ```text block shows after it

    @property
    def command(self) -> str:
        return self.words[0] if self.words else ""


# -- finding the commands ---------------------------------------------------------------------------
def fenced_lines(path: Path):
    """``(line number, label, text)`` of every line inside a fenced block, and ``None`` label outside."""
    label = None
    for number, line in enumerate(path.read_text().splitlines(), 1):
        fence = FENCE.match(line)
        if fence:
            label = None if label is not None else fence.group(2).lower()
            yield number, "fence", line
            continue
        yield number, label, line


def shell_commands(path: Path):
    """``(line number, joined line, output line after it)`` of the command lines of every fenced block."""
    rows = list(fenced_lines(path))
    index = 0
    while index < len(rows):
        number, label, line = rows[index]
        index += 1
        if label in (None, "fence") or (label not in SHELL_LABELS and label != "text"):
            continue
        text = line.strip()
        if text.startswith("$ "):
            text = text[2:]
        elif label == "text":
            continue
        if not text or text.startswith("#"):
            continue
        while text.endswith("\\") and index < len(rows) and rows[index][1] == label:
            text = text[:-1] + " " + rows[index][2].strip()
            index += 1
        heredoc = HEREDOC.search(text)
        if heredoc:  # the document's body is data, not commands
            while index < len(rows) and rows[index][2].strip() != heredoc.group(1):
                index += 1
            index += 1
        following = rows[index][2].strip() if index < len(rows) and rows[index][1] == label else ""
        yield number, text, following


def inline_spans(path: Path):
    """``(line number, text)`` of every inline code span outside fenced blocks."""
    text = "\n".join("" if label is not None else line for _, label, line in fenced_lines(path))
    for match in re.finditer(r"`([^`]+)`", text):
        if "\n\n" not in match.group(1):
            yield text.count("\n", 0, match.start()) + 1, " ".join(match.group(1).split())


def vipr_words(text: str) -> list[tuple[str, ...]]:
    """The words after `vipr` of each command that ``text`` runs (`a && b` runs two); [] for none."""
    try:
        words = shlex.split(text, comments=True)
    except ValueError:
        return [("<unsplittable>", text)] if re.search(r"(^|\s)vipr\s", text) else []
    found, segment = [], []
    for word in [*words, "&&"]:
        if word not in SEPARATORS:
            segment.append(word)
            continue
        while segment and re.match(r"^\w+=", segment[0]):  # VARIABLE=value before the command
            segment.pop(0)
        for index, word_ in enumerate(segment):
            if word_ in ENTRY_POINTS and (index == 0 or segment[0] in WRAPPERS):
                rest = segment[index + 1:]
                if not rest or COMMAND_WORD.match(rest[0]):
                    found.append(tuple(rest))
                break
        segment = []
    return found


def shown_commands() -> list[Shown]:
    """Every `vipr` command line of every document, fenced and inline."""
    shown = []
    for path in DOCUMENTS:
        name = str(path.relative_to(REPOSITORY))
        for number, text, following in shell_commands(path):
            error = following if following.startswith("vipr: error:") else None
            shown += [Shown(f"{name}:{number}", words, error=error) for words in vipr_words(text)]
        for number, text in inline_spans(path):
            if text.startswith("vipr "):
                shown += [Shown(f"{name}:{number}", words, inline=True) for words in vipr_words(text)]
    return shown


SHOWN = shown_commands()


# -- running vipr in-process -----------------------------------------------------------------------
@functools.cache
def workdir() -> Path:
    """A temporary copy of configs/, the working directory of every command run here."""
    folder = Path(tempfile.mkdtemp(prefix="vipr-docs-"))
    atexit.register(shutil.rmtree, folder, True)
    shutil.copytree(REPOSITORY / "configs", folder / "configs")
    return folder


def listing(folder: Path) -> set[str]:
    """Every path under ``folder``: a command that adds one wrote something."""
    return {str(path.relative_to(folder)) for path in folder.rglob("*")}


@functools.cache
def run(words: tuple[str, ...]) -> tuple[int, str, str]:
    """``vipr WORDS`` through ``main`` in the working copy: ``(exit status, stdout, stderr)``."""
    folder = workdir()
    before = listing(folder)
    out, err = io.StringIO(), io.StringIO()
    cwd, argv = os.getcwd(), sys.argv
    # LightningCLI warns when sys.argv holds arguments beside the ones it is given (pytest's here).
    os.chdir(folder)
    sys.argv = ["vipr"]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = main(list(words))
            except SystemExit as done:  # --help and --print_config exit from inside the parser
                status = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
    finally:
        os.chdir(cwd)
        sys.argv = argv
    written = listing(folder) - before
    assert not written, f"`vipr {shlex.join(words)}` wrote {sorted(written)}"
    return status, out.getvalue(), err.getvalue()


def help_text(words: tuple[str, ...]) -> str:
    """The help that ``vipr WORDS`` prints; it must exit 0."""
    status, out, err = run(words)
    assert status == 0, f"`vipr {shlex.join(words)}` exited {status}: {err[-2000:]}"
    return out


@functools.cache
def accepted_options(command: str, lightning_predict: bool = False) -> tuple[frozenset[str], frozenset[str]]:
    """``(options, open sections)`` that ``vipr COMMAND --help`` lists. An open section (a subclass
    such as ``--model``, whose ``--model.help`` is listed) takes dotted keys its help cannot list."""
    words = ("predict", "--config", LIGHTNING_HELP_CONFIG, "--help") if lightning_predict else (command, "--help")
    options = set()
    for line in help_text(words).splitlines():
        if not re.match(r"^  -", line):  # option entries start at column 2; their help text further in
            continue
        for entry in re.split(r",\s+(?=-)", re.split(r"\s{2,}", line.strip())[0]):
            options.add(entry.split()[0].split("=")[0].rstrip("["))
    sections = {option[:-len(".help")] for option in options if option.endswith(".help")}
    return frozenset(options), frozenset(sections)


def accepts(flag: str, options: frozenset[str], sections: frozenset[str]) -> bool:
    """Whether ``flag`` is a listed option or a dotted key below an open section (``--model.beta``)."""
    if flag in options:
        return True
    parts = flag.split(".")
    return any(".".join(parts[:end]) in sections for end in range(1, len(parts)))


def command_names(shown: Shown) -> list[str]:
    """The commands a line names: `fit|test` names two; a placeholder (`COMMAND`) stands for every one."""
    if not shown.words or shown.command.startswith("-"):
        return []
    if shown.command.isupper():
        return list(COMMANDS)
    return shown.command.split("|")


def unknown_flags(command: str, arguments: list[str]) -> list[str]:
    """The flags of ``vipr COMMAND ARGUMENTS`` that the command does not accept."""
    lightning = command in LIGHTNING_COMMANDS and not (command == "predict" and is_streaming_predict(arguments))
    # `vipr cache-flow` takes the options of `vipr fit`; `vipr predict --config` LightningCLI's.
    own = accepted_options("fit" if command == "cache-flow" else command,
                           lightning_predict=lightning and command == "predict")
    stage = accepted_options("fit")
    passes_overrides = command in TOOLS and TOOLS[command].passes_overrides
    unknown = []
    for argument in arguments:
        if not FLAG.match(argument):
            continue
        flag = argument.split("=", 1)[0]
        if accepts(flag, *own) or (passes_overrides and "." in flag and accepts(flag, *stage)):
            continue
        unknown.append(flag)
    return unknown


def config_files(words: tuple[str, ...]) -> list[str]:
    """The YAML files a command line names (its --config, --dataset, --overlay values, …)."""
    return [word.split("=", 1)[-1] for word in words if word.split("=", 1)[-1].endswith((".yaml", ".yml"))]


def runs_as_shown(shown: Shown) -> bool:
    """Whether a fenced line is cheap to run as it stands: help, a printed config, a dry run, an error example."""
    words = shown.words
    cheap = (not words or any(word in ("-h", "--help", "--print_config") or word.endswith(".help") for word in words)
             or (shown.command == "sweep" and "--dry_run" in words) or shown.error is not None)
    return cheap and not shown.inline


# -- the cases ----------------------------------------------------------------------------------------
def check(shown: Shown) -> None:
    """The command exists and takes every flag; a cheap line runs, any other parses with --print_config."""
    line = f"{shown.where}: `vipr {shlex.join(shown.words)}`"
    assert shown.command != "<unsplittable>", f"{line}: not a shell line (unbalanced quotes?)"
    for word in shown.words:
        assert not word.startswith("[-"), f"{line}: usage syntax ({word}) cannot be checked; show a runnable line"
    names = command_names(shown)
    for name in names:
        assert name in COMMANDS, f"{line}: no command {name!r}; `vipr --help` lists {', '.join(COMMANDS)}"
    if shown.command.isupper() or "|" in shown.command:
        for name in names:
            help_text((name, "--help"))
        return
    if names:
        unknown = unknown_flags(shown.command, list(shown.words[1:]))
        assert not unknown, f"{line}: `vipr {shown.command}` does not accept {', '.join(unknown)}"
    if shown.inline:
        return
    missing = [path for path in config_files(shown.words) if not (REPOSITORY / path).is_file()]
    if runs_as_shown(shown):
        if missing:  # a `--print_config` of a file the reader writes first: its flags were checked
            return
        status, out, err = run(shown.words)
        if shown.error is not None:
            last = err.strip().splitlines()[-1] if err.strip() else ""
            assert (status, last) == (2, shown.error), \
                f"{line}: exit {status}, `{last}`; the document shows `{shown.error}`"
        else:
            assert status == 0, f"{line}: exit {status}\n{(err or out)[-2000:]}"
    elif not missing:
        words = (*shown.words, "--print_config")
        status, out, err = run(words)
        assert status == 0, f"{line}: with --print_config, exit {status}\n{(err or out)[-2000:]}"


@pytest.mark.parametrize("shown", SHOWN, ids=[f"{shown.where} {' '.join(shown.words)[:60]}" for shown in SHOWN])
def test_a_command_the_docs_show_parses(shown):
    check(shown)


def test_the_docs_show_commands():
    """The extraction finds the README's quickstart line and the fenced lines of every guide."""
    where = {shown.where.split(":")[0] for shown in SHOWN if not shown.inline}
    assert ("pipeline", "--config", "configs/quickstart.yaml") in {shown.words for shown in SHOWN}
    assert {"README.md", "docs/configuration.md", "docs/training.md", "docs/deployment.md", "docs/reliability.md",
            "docs/cluster.md", "docs/datasets.md"} <= where


def test_a_misspelt_flag_fails():
    """The check can fail: a flag no command has, and a config key no stage has."""
    with pytest.raises(AssertionError, match="does not accept --dataset.rooot"):
        check(Shown("test:1", ("fit", "--config", "configs/apr_quickstart.yaml", "--dataset.rooot", "DIR")))
    with pytest.raises(AssertionError, match="does not accept --lags"):
        check(Shown("test:2", ("fuse", "--apr", "a", "--rpr", "r", "--out", "o", "--lags", "1")))
    with pytest.raises(AssertionError, match="with --print_config, exit 2"):
        check(Shown("test:3", ("fit", "--config", "configs/apr_quickstart.yaml", "--model.init_args.alphaa", "1")))


# -- links --------------------------------------------------------------------------------------------
def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@functools.cache
def anchors(path: Path) -> frozenset[str]:
    """The anchors of a document's headings (outside code blocks), a repeated one also as ``-1``, ``-2``, …"""
    seen: dict[str, int] = {}
    for _, label, line in fenced_lines(path):
        heading = re.match(r"^#{1,6}\s+(.*)$", line) if label is None else None
        if heading:
            anchor = slug(heading.group(1))
            seen[anchor] = seen.get(anchor, -1) + 1
    found = set()
    for anchor, count in seen.items():
        found |= {anchor, *(f"{anchor}-{n}" for n in range(1, count + 1))}
    return frozenset(found)


def links():
    """``(where, document, target)`` of every relative Markdown link outside code."""
    for path in DOCUMENTS:
        text = "\n".join("" if label is not None else line for _, label, line in fenced_lines(path))
        text = re.sub(r"`[^`\n]*`", lambda match: " " * len(match.group(0)), text)
        for match in re.finditer(r"\]\(([^)\s]+)\)", text):
            target = match.group(1)
            if not re.match(r"^[a-z]+:", target):
                yield f"{path.relative_to(REPOSITORY)}:{text.count(chr(10), 0, match.start()) + 1}", path, target


LINKS = list(links())


@pytest.mark.parametrize(("where", "path", "target"), LINKS, ids=[f"{where} {target}" for where, _, target in LINKS])
def test_a_link_in_the_docs_resolves(where, path, target):
    file, _, anchor = target.partition("#")
    linked = (path.parent / file).resolve() if file else path
    assert linked.exists(), f"{where}: {target}: no such file"
    if anchor:
        assert anchor in anchors(linked), f"{where}: {target}: no heading with that anchor in {linked.name}"
