"""The package layout: every module imports on its own, the import graph has no cycle, functions stay short,
and the code cites the repository's own design document."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).parents[1]
SOURCE = REPOSITORY / "src"


def modules() -> dict[str, Path]:
    """``vipr.…`` module name → file, for src/vipr and callbacks/ (installed as vipr.callbacks)."""
    found = {}
    for path in (SOURCE / "vipr").rglob("*.py"):
        parts = list(path.relative_to(SOURCE).with_suffix("").parts)
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    for path in (REPOSITORY / "callbacks").glob("*.py"):
        found["vipr.callbacks" if path.stem == "__init__" else f"vipr.callbacks.{path.stem}"] = path
    return found


def import_graph() -> dict[str, set[str]]:
    """Module → the vipr modules it imports, anywhere in it (also inside functions)."""
    names = modules()

    def resolve(name: str) -> str | None:
        while name and name not in names:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in names.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                edges |= {resolve(alias.name) for alias in node.names if alias.name.startswith("vipr")}
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("vipr") and not node.level:
                for alias in node.names:
                    full = f"{node.module}.{alias.name}"
                    edges.add(full if full in names else resolve(node.module))
        graph[name] = {edge for edge in edges if edge and edge != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found, counter = {}, {}, [], set(), [], [0]

    def visit(node: str) -> None:
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for other in graph[node]:
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                other = stack.pop()
                on_stack.discard(other)
                component.append(other)
                if other == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in graph:
        if node not in index:
            visit(node)
    return found


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 50
    assert cycles(graph) == []


def test_a_cycle_would_be_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def package_of(module: str) -> str:
    """The subpackage of vipr a module belongs to (``vipr.data.records`` → ``vipr.data``); a module
    directly in vipr (``vipr.__main__``) is its own."""
    return ".".join(module.split(".")[:2])


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Subpackage → the other subpackages its modules import (inside functions too)."""
    packages = {package_of(module) for module in graph}
    found = {package: set() for package in packages}
    for module, imported in graph.items():
        found[package_of(module)] |= {package_of(other) for other in imported} - {package_of(module)}
    # vipr/__init__.py re-exports nothing the subpackages need: an edge into "vipr" is the package itself.
    return {package: edges - {"vipr"} for package, edges in found.items()}


def test_the_subpackages_import_one_way():
    """Layers, not a web: no cycle between subpackages (callbacks/ included, as vipr.callbacks)."""
    packages = package_graph(import_graph())
    assert {"vipr.core", "vipr.data", "vipr.flow", "vipr.stages", "vipr.callbacks", "vipr.orchestration"} <= set(packages)
    # What each layer may not import: the callbacks and the stages know nothing of the CLI.
    assert "vipr.orchestration" not in packages["vipr.callbacks"] | packages["vipr.stages"]
    assert packages["vipr.core"] == set()
    assert cycles(packages) == []


def test_a_package_cycle_would_be_found():
    graph = {"vipr.data.a": {"vipr.flow.b"}, "vipr.flow.b": {"vipr.flow.c"}, "vipr.flow.c": {"vipr.data.d"},
             "vipr.data.d": set()}
    assert cycles(graph) == []
    assert cycles(package_graph(graph)) == [["vipr.data", "vipr.flow"]]


@pytest.mark.slow
def test_every_module_imports_on_its_own(tmp_path):
    """Each module in a process with no other vipr module imported before it: the process forks from
    the tests' server (tests/launcher.py), whose torch and Lightning are imported already, and drops
    every vipr module before each import, so a module that works only after another vipr module
    fails here. (Third-party modules stay: in a fresh process they would be loaded by the first
    vipr module imported and stay loaded for the rest, too.)"""
    import launcher

    script = (
        "import importlib, sys, traceback\n"
        "failed = []\n"
        f"for name in {sorted(modules())!r}:\n"
        "    for loaded in [m for m in sys.modules if m == 'vipr' or m.startswith('vipr.')]:\n"
        "        del sys.modules[loaded]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as error:\n"
        "        failed.append(f'{name}: {type(error).__name__}: {error}')\n"
        "print('\\n'.join(failed))\n"
        "sys.exit(1 if failed else 0)\n"
    )
    (tmp_path / "imports.py").write_text(script)
    done = launcher.run([], script=tmp_path / "imports.py", timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr[-2000:]


def test_functions_stay_short_outside_the_scene_builders():
    long = []
    for name, path in modules().items():
        if name.startswith("vipr.synth"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 80:
                long.append(f"{name}.{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert long == []


def test_the_code_cites_the_design_document_in_the_repository():
    assert (REPOSITORY / "docs" / "design.md").is_file()
    outside = []
    for path in [*modules().values(), *(REPOSITORY / "tests").rglob("*.py"), *(REPOSITORY / "configs").rglob("*.yaml"),
                 REPOSITORY / "README.md", *(REPOSITORY / "benchmarks").glob("*.py")]:
        text = path.read_text()
        if "DESIGN" + ".md" in text or "../" + "shared" in text:
            outside.append(str(path.relative_to(REPOSITORY)))
    assert outside == []
