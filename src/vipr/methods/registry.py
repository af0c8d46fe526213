"""The method registry: one spec per method, which the pipeline, the report, the plots and the CLI read.

A *method* is what a pipeline plan names (``apr``, ``pe_online``, ``fusion_ekf``) and what runs
into its own run folder ``<out>/<name>``. Its spec says how it is made: trained by ``vipr fit``
with its configs (which name its LightningModule and data module), or computed by a function from
the run folders of the methods it is built on (the EKF). A method writes one or more report
*rows*: the ``method`` key its ``metrics.json`` carries (the PE stage writes ``vipr_paper``; the
online PE ``pe_online`` or ``pe_online_lag0`` after its look-ahead). A row's label, what it reads
and how far ahead it looks live here and nowhere else.

Look-ahead is the number of frames after frame t whose images the pose of frame t depends on:
the delay, in frames, between an image arriving and its pose being known on a vehicle. A run
may record its own in ``metrics.json`` (``lookahead_frames``: the vote PE, whose context is
configurable); otherwise its row's applies. ``None`` is a smoother over the whole sequence.

Adding a method is a module that calls :func:`register` and, for a trained one, its configs. The
pipeline imports the modules its config lists under ``methods:`` and those of installed packages
that declare an entry point in the group ``vipr.methods`` (docs/methods.md).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Callable, Literal

from vipr.core.errors import ConfigError

ENTRY_POINTS = "vipr.methods"


@dataclass(frozen=True)
class Row:
    """One row of the report.

    Attributes:
        label: its name in tables and plots.
        reads: what it reads, in a few words.
        lookahead_frames: see the module docstring (None: the whole sequence).
        learned: whether it is trained (False: a classical filter).
        paper: whether it is one of the paper's methods (Table 1 or §6) rather than the project's.
        rank: its place in the report's tables (lower first); rows of the same rank sort by key.
    """

    label: str
    reads: str
    lookahead_frames: int | None
    learned: bool
    paper: bool = False
    rank: int = 1000

    @property
    def online(self) -> bool:
        return self.lookahead_frames is not None


# A computed method's function: (the run folders of the methods it is built on, by name; its own
# run folder; the pipeline's dataset identity {root, format, scenes}) → None. It writes
# metrics.json (with a ``method`` key) and predictions/test.csv into its folder, as vipr test does.
Compute = Callable[[dict[str, Path], Path, dict], None]


@dataclass(frozen=True)
class Method:
    """A method of a pipeline plan.

    Attributes:
        name: its key in the stage plan and its run folder.
        rows: the report rows its runs may write, by ``method`` key; the first is its usual one.
        make: ``"fit"`` (``vipr fit`` then ``vipr test`` with its configs) or ``"compute"``.
        built_on: the methods whose run folders it needs; they run first.
        checkpoints: for a fitted method built on others, the config section (``data`` or
            ``model``) whose ``<name>_checkpoint`` options receive their ``last.ckpt``.
        compute: for a computed method, its function, or ``"module:function"`` imported when it runs.
        compute_options: keyword arguments of ``compute`` (the EKF's lag).
        configs: the ``vipr fit`` configs a plan's ``<name>: true`` runs, relative to ``config_root``.
        config_root: the folder of ``configs`` (default: the repository's configs/).
        compare: pairs (row, baseline row) a report over seeds compares seed by seed.
    """

    name: str
    rows: dict[str, Row]
    make: Literal["fit", "compute"] = "fit"
    built_on: tuple[str, ...] = ()
    checkpoints: Literal["data", "model"] | None = None
    compute: Compute | str | None = None
    compute_options: dict = field(default_factory=dict)
    configs: tuple[str, ...] = ()
    config_root: Path | None = None
    compare: tuple[tuple[str, str], ...] = ()

    def compute_function(self) -> Compute:
        if callable(self.compute):
            return self.compute
        module, _, function = str(self.compute).partition(":")
        return getattr(importlib.import_module(module), function)

    def default_configs(self) -> list[Path]:
        root = self.config_root or Path(__file__).parents[3] / "configs"
        return [root / config for config in self.configs]


_METHODS: dict[str, Method] = {}
_ROWS: dict[str, Row] = {}


def register(method: Method) -> Method:
    """Add ``method`` (after those it is built on, which must be registered; its run order is
    the order of registration). Registering the same spec again does nothing."""
    if _METHODS.get(method.name) == method:
        return method
    if method.name in _METHODS:
        raise ConfigError(f"method {method.name!r} is registered twice, with different specs")
    missing = [name for name in method.built_on if name not in _METHODS]
    if missing:
        raise ConfigError(f"method {method.name!r} is built on {missing}, which are not registered")
    if method.make == "compute" and method.compute is None:
        raise ConfigError(f"method {method.name!r} is computed but names no compute function")
    for key in method.rows:
        if key in _ROWS and _ROWS[key] != method.rows[key]:
            raise ConfigError(f"report row {key!r} of method {method.name!r} is another method's")
    _METHODS[method.name] = method
    _ROWS.update(method.rows)
    return method


def unregister(name: str) -> None:
    """Remove the method ``name`` and its rows (a test's toy method; a plugin reloaded)."""
    method = _METHODS.pop(name, None)
    for key in method.rows if method else ():
        _ROWS.pop(key, None)


def registered() -> dict[str, Method]:
    """Every registered method, by name, in run order."""
    return dict(_METHODS)


def registered_hint() -> str:
    """What an error naming an unknown method adds: the registered ones, and how to add one's own."""
    return f"registered: {', '.join(_METHODS)}; a method of your own: its module under the pipeline's `methods:`"


def get(name: str) -> Method:
    if name not in _METHODS:
        raise ConfigError(f"stage {name!r}: not a registered method ({registered_hint()})")
    return _METHODS[name]


def load(modules: list[str] = ()) -> None:
    """Import the method modules a pipeline config lists, then the entry points of group
    ``vipr.methods`` (each a module that registers its methods, or a :class:`Method` or a list of them)."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as error:
            raise ConfigError(f"methods: cannot import {name!r} ({error})") from None
    for point in entry_points(group=ENTRY_POINTS):
        loaded = point.load()
        for method in loaded if isinstance(loaded, (list, tuple)) else [loaded]:
            if isinstance(method, Method):
                register(method)


def row(key: str) -> Row:
    """The report row of ``key``; ``fusion_ekf_lag<k>`` is the EKF at a lag of k frames,
    ``e2e_zones<Z>`` the E2E variant on Z × Z flow zones; an unknown key (a run of a method that is
    not registered) is labelled by itself."""
    if key in _ROWS:
        return _ROWS[key]
    for prefix, base in (("fusion_ekf_lag", "fusion_ekf"), ("e2e_zones", "e2e")):
        count = key[len(prefix):]
        if key.startswith(prefix) and count.isdigit() and base in _ROWS:
            known = _ROWS[base]
            if prefix == "fusion_ekf_lag":
                return Row(f"EKF, lag {count}", known.reads, int(count), False)
            return Row(f"ViPR E2E, {count}×{count} zones", f"{known.reads}, on {count} × {count} flow zones",
                       known.lookahead_frames, True)
    return Row(key, "", None, True)


def label(key: str) -> str:
    return row(key).label


def lookahead(key: str, metrics: dict | None = None) -> int | None:
    """A run's look-ahead in frames: its ``metrics.json`` says, else its row does."""
    if metrics and "lookahead_frames" in metrics:
        value = metrics["lookahead_frames"]
        return None if value is None else int(value)
    return row(key).lookahead_frames


def lookahead_text(frames: int | None, frame_rate_hz: float | None) -> str:
    """``"look-ahead 1 frame (0.29 s)"``; ``"whole sequence"`` for a smoother."""
    if frames is None:
        return "whole sequence"
    seconds = f" ({frames / frame_rate_hz:.2f} s)" if frame_rate_hz else ""
    return f"look-ahead {frames} frame{'s' if frames != 1 else ''}{seconds}"


def ordered(keys) -> list[str]:
    """Row keys in the report's order (by rank, then key)."""
    return sorted(keys, key=lambda key: (row(key).rank, key))


def comparisons() -> list[tuple[str, str]]:
    """Every registered method's (row, baseline row) pairs."""
    return [pair for method in _METHODS.values() for pair in method.compare]
