"""A pipeline's stage plan: which registered methods it runs, with which ``vipr fit`` configs.

The plan is a YAML file (``configs/pipelines/quickstart.yaml``), one key per method of the
registry (:mod:`vipr.methods`), in any order; they run in the registry's order, which puts every
method after those it is built on::

    apr: {configs: [../recipes/cpu/apr.yaml]}           # paths relative to this file
    pe_votes: {configs: [../recipes/cpu/pe_votes.yaml], arguments: [--trainer.max_epochs, "10"]}
    posenet: {configs: [../recipes/cpu/posenet.yaml], threads: share}  # the cores over --jobs (default: all)
    fusion_ekf: true                                    # a computed method (or a method's own configs)
    apr_lstm: false                                     # not run

A pipeline config may hold the plan inline (``stages: {apr: {configs: [...]}, ...}``); its config
paths are then relative to the current folder.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from vipr.core.errors import ConfigError
from vipr.methods import registered
from vipr.methods.registry import registered_hint


@dataclass
class StagePlan:
    """One stage of a pipeline: the method's ``vipr fit`` configs (absolute paths) and extra arguments.
    A computed method's plan has neither."""

    configs: list[Path] = field(default_factory=list)
    arguments: list[str] = field(default_factory=list)
    # The intra-op threads it trains on where its module fixes none (StageModule.cpu_threads): a
    # number, `share` (the machine's over the pipeline's --jobs) or None, every core
    # (vipr.orchestration.schedule).
    threads: int | str | None = None


def read_plan(source) -> dict[str, StagePlan]:
    """The stages of a plan, by method name, in run order.

    Args:
        source: the plan file (a path; its configs are relative to its folder), or the plan itself
            as a mapping (a pipeline config's inline ``stages:``; configs relative to the current folder).
    """
    if isinstance(source, dict):
        entries, path, base = source, "(inline)", Path.cwd()
    else:
        path = Path(source) if isinstance(source, (str, Path)) else Path(source.absolute)  # jsonargparse Path_fr
        base = path.parent
        try:
            entries = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as error:
            raise ConfigError(f"stage plan {path}: cannot read it ({error})") from None
    if not isinstance(entries, dict) or not entries:
        raise ConfigError(f"stage plan {path}: expected a mapping of method names to {{configs: [...]}} or true")
    methods = registered()
    unknown = [name for name in entries if name not in methods]
    if unknown:
        raise ConfigError(f"stage plan {path}: {', '.join(map(str, unknown))} not a registered method "
                          f"({registered_hint()})")
    plans = {}
    for name, method in methods.items():
        entry = entries.get(name, False)
        if entry is False or entry is None:
            continue
        where = f"stage plan {path}, {name}"
        threads = None
        if entry is True:
            configs, arguments = method.default_configs(), []
        elif isinstance(entry, dict) and set(entry) <= {"configs", "arguments", "threads"}:
            configs = [(base / str(config)).resolve() for config in entry.get("configs") or []]
            arguments = entry.get("arguments") or []
            if not isinstance(arguments, list):
                raise ConfigError(f"{where}: arguments must be a list of strings, got {arguments!r}")
            arguments = [str(argument) for argument in arguments]
            threads = entry.get("threads")
            if threads not in (None, "share") and (isinstance(threads, bool) or not isinstance(threads, int)
                                                   or threads < 1):
                raise ConfigError(f"{where}: threads must be a whole number of 1 or more or `share`, got {threads!r}")
        else:
            raise ConfigError(f"{where}: expected true, false or {{configs: [...], arguments: [...], threads: N}}, "
                              f"got {entry!r}")
        if method.make == "fit" and not configs:
            raise ConfigError(f"{where}: a trained method needs its vipr fit configs ({{configs: [FILE, ...]}})")
        if method.make == "compute" and (configs or arguments):
            raise ConfigError(f"{where}: a computed method takes no configs; write `{name}: true`")
        for config in configs:
            if not config.is_file():
                raise ConfigError(f"{where}: config {config} does not exist")
        if method.make == "compute" and threads is not None:
            raise ConfigError(f"{where}: a computed method takes no threads; write `{name}: true`")
        plans[name] = StagePlan(configs, arguments, threads)
    return plans


def check_dependencies(plans: dict[str, StagePlan]) -> None:
    """Every planned method's ``built_on`` methods are planned too."""
    methods = registered()
    for name in plans:
        missing = [other for other in methods[name].built_on if other not in plans]
        if missing:
            raise ConfigError(f"vipr pipeline: stage {name} needs the stages {' and '.join(missing)}")


def built_on(plans: dict[str, StagePlan], redone: list[str]) -> list[str]:
    """The planned methods that depend, directly or not, on any of ``redone``."""
    methods, found = registered(), set(redone)
    for name in plans:  # run order: a method's inputs come before it
        if set(methods[name].built_on) & found:
            found.add(name)
    return [name for name in plans if name in found and name not in redone]
