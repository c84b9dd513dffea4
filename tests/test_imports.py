"""The import graph of ``dualctrl_sim`` and ``planners`` keeps the design's rules (DESIGN.md:
modules import down, never up): no import cycle, nothing below the CLI imports
``dualctrl_sim.cli``, no private name imported from another module, and nothing in
``planners`` imports ``dualctrl_sim``.

The graph is read from the source with ``ast`` (every import statement, at the top of a
module, in a function or under ``TYPE_CHECKING`` alike; relative imports resolved), so the
test imports nothing of the project and takes well under a second.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PACKAGES = ("dualctrl_sim", "planners")
CLI = "dualctrl_sim.cli"


@dataclass(frozen=True)
class Import:
    """One imported project module, and the private names taken from it (``from M import
    _x``; a submodule named ``_x`` is a module, not a private name)."""

    module: str
    line: int
    private: tuple[str, ...] = ()


def module_files() -> dict[str, Path]:
    """Every module of the packages by its dotted name (a package by its ``__init__``)."""
    files = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            files[".".join(parts)] = path
    return files


def imports(name: str, path: Path, modules: set[str]) -> Iterator[Import]:
    """The project modules that module ``name`` (at ``path``) imports."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in modules:
                    yield Import(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            names = []  # the names taken from ``source`` itself, not its submodules
            for alias in node.names:
                submodule = f"{source}.{alias.name}"
                if submodule in modules:
                    yield Import(submodule, node.lineno)
                else:
                    names.append(alias.name)
            if source in modules and names:
                private = (n for n in names if n.startswith("_") and not n.startswith("__"))
                yield Import(source, node.lineno, tuple(private))


def import_graph() -> dict[str, list[Import]]:
    """Each project module's imports of project modules (itself left out)."""
    files = module_files()
    modules = set(files)
    return {
        name: [i for i in imports(name, path, modules) if i.module != name]
        for name, path in files.items()
    }


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm,
    iterative), each sorted; a module importing itself is left out by the graph."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            for successor in successors:
                if successor not in index:
                    index[successor] = low[successor] = len(index)
                    stack.append(successor)
                    on_stack.add(successor)
                    work.append((successor, iter(sorted(graph[successor]))))
                    break
                if successor in on_stack:
                    low[node] = min(low[node], index[successor])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, list[Import]]:
    return import_graph()


def test_the_graph_sees_the_project(graph):
    """A guard against a vacuous pass: the walk finds the modules and their imports, the
    relative and the function-level ones too."""
    assert {CLI, "planners.base", "dualctrl_sim.experiments.report"} <= graph.keys()
    assert "planners.base" in {i.module for i in graph["planners.mpc"]}
    assert "dualctrl_sim.experiments.report" in {
        i.module
        for i in graph["dualctrl_sim.experiments.commands"]  # in a function
    }


def test_relative_and_function_level_imports_are_resolved(tmp_path):
    path = tmp_path / "c.py"
    path.write_text(
        "from . import d, _e\n"
        "from .. import f\n"
        "def g():\n"
        "    from .d import _h, i\n"
        "    import a.f\n"
    )
    modules = {"a", "a.f", "a.b", "a.b.d"}
    found = list(imports("a.b.c", path, modules))
    assert found == [
        Import("a.b.d", 1),
        Import("a.b", 1, ("_e",)),
        Import("a.f", 2),
        Import("a.b.d", 4, ("_h",)),
        Import("a.f", 5),
    ]


def test_no_import_cycle(graph):
    edges = {name: {i.module for i in found} for name, found in graph.items()}
    found = cycles(edges)
    described = []
    for component in found:
        members = set(component)
        inside = [
            f"{name} -> {i.module} (line {i.line})"
            for name in component
            for i in graph[name]
            if i.module in members
        ]
        described.append(" <-> ".join(component) + ":\n    " + "\n    ".join(inside))
    assert not found, "import cycles:\n  " + "\n  ".join(described)


def test_nothing_below_the_cli_imports_it(graph):
    importers = [
        f"{name} (line {i.line})"
        for name, found in graph.items()
        for i in found
        if i.module == CLI and name != CLI and not name.endswith(".__main__")
    ]
    assert not importers, f"{CLI} is imported by: " + ", ".join(importers)


def test_no_private_name_is_imported_from_another_module(graph):
    taken = [
        f"{name} imports {', '.join(i.private)} from {i.module} (line {i.line})"
        for name, found in graph.items()
        for i in found
        if i.private
    ]
    assert not taken, "private names imported across modules:\n  " + "\n  ".join(taken)


def test_planners_know_nothing_of_the_box_problem(graph):
    upward = [
        f"{name} imports {i.module} (line {i.line})"
        for name, found in graph.items()
        if name.split(".")[0] == "planners"
        for i in found
        if i.module.split(".")[0] == "dualctrl_sim"
    ]
    assert not upward, "planners import dualctrl_sim:\n  " + "\n  ".join(upward)
