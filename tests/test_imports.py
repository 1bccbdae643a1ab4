"""The package layering of docs/ARCHITECTURE (the README's Layout): imports point down only.

Each module of ``backend/octscan`` is read with :mod:`ast` (nothing is imported, so a module
that fails to import cannot hide its arrows); every ``import`` and ``from ... import`` naming an
octscan module counts, at module level or inside a function (a lazy import is still a
dependency), except under ``if TYPE_CHECKING:`` (annotations only). Checked:

- no import cycle between modules;
- no forbidden arrow between packages (:data:`FORBIDDEN`): ``service`` and ``controller`` never
  import ``sim`` or ``twin``, ``twin`` never ``sim``, ``viz`` neither; and the two shared layers
  stay below their users: ``world`` (physics) imports none of ``scan``, ``sim``, ``twin``,
  ``bridge``, ``service``, ``viz``, and ``scan`` (the closed loop) none of ``sim``, ``twin``,
  ``service``, ``viz``.

The deprecated shims of the old module paths must still resolve to the new objects.
"""

from __future__ import annotations

import ast
import importlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE_ROOT = Path(__file__).resolve().parents[1] / "backend" / "octscan"

FORBIDDEN: Mapping[str, frozenset[str]] = {
    "service": frozenset({"sim", "twin"}),
    "controller": frozenset({"sim", "twin", "service", "viz"}),
    "twin": frozenset({"sim"}),
    "viz": frozenset({"sim", "twin"}),
    "world": frozenset({"scan", "sim", "twin", "bridge", "service", "controller", "viz"}),
    "scan": frozenset({"sim", "twin", "service", "controller", "viz"}),
}
"""Package -> the packages it must not import (top-level names under ``octscan``)."""

SHIMS = (
    ("octscan.sim.runner", "run_scan", "octscan.sim.runner"),
    ("octscan.sim.scenario", "build_scenario", "octscan.scan.scenario"),
    ("octscan.sim.scenario", "Scenario", "octscan.scan.scenario"),
    ("octscan.sim.metrics", "scan_metrics", "octscan.scan.metrics"),
)
"""(old module, name, its home): names that users' scripts may import from the old paths."""


@dataclass(frozen=True)
class Arrow:
    """One import: ``source`` imports ``target`` (both dotted module names) at ``line``."""

    source: str
    target: str
    line: int

    def __str__(self) -> str:
        return f"{self.source} -> {self.target} (line {self.line})"


def module_files(root: Path = PACKAGE_ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``root`` (packages by __init__)."""
    out: dict[str, Path] = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of every node inside an ``if TYPE_CHECKING:`` (or ``typing.TYPE_CHECKING``) body."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                skip.update(id(sub) for sub in ast.walk(child))
    return skip


def _imported_names(node: ast.Import | ast.ImportFrom, package: str) -> Iterator[str]:
    """The dotted names an import statement may bind (a ``from`` gives module and module.name)."""
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
        return
    base = node.module or ""
    if node.level:
        parts = package.split(".")
        anchor = parts[: len(parts) - node.level + 1]
        base = ".".join([*anchor, base] if base else anchor)
    yield base
    yield from (f"{base}.{alias.name}" for alias in node.names)


def _resolve(name: str, modules: Mapping[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a module of ours (``a.b.func`` -> ``a.b``)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_arrows(modules: Mapping[str, Path]) -> list[Arrow]:
    """Every import from one octscan module to another (duplicates kept, first line wins)."""
    arrows: dict[tuple[str, str], Arrow] = {}
    for module, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        skip = _type_checking_nodes(tree)
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in ast.walk(tree):
            if id(node) in skip or not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for name in _imported_names(node, package):
                if not name.startswith("octscan"):
                    continue
                target = _resolve(name, modules)
                if target is not None and target != module:
                    arrows.setdefault((module, target), Arrow(module, target, node.lineno))
    return sorted(arrows.values(), key=lambda a: (a.source, a.target))


def import_cycles(modules: Mapping[str, Path], arrows: list[Arrow]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative), sorted."""
    graph: dict[str, list[str]] = {m: [] for m in modules}
    for a in arrows:
        graph[a.source].append(a.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(start, iter(graph[start]))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph[w])))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    cycles.append(sorted(component))
    return sorted(cycles)


def layer(module: str) -> str:
    """The top-level package under octscan (``octscan.scan.stepper`` -> ``scan``)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def forbidden_arrows(arrows: list[Arrow]) -> list[Arrow]:
    """The arrows that run against :data:`FORBIDDEN`."""
    return [a for a in arrows if layer(a.target) in FORBIDDEN.get(layer(a.source), frozenset())]


@pytest.fixture(scope="module")
def modules() -> dict[str, Path]:
    return module_files()


@pytest.fixture(scope="module")
def arrows(modules: dict[str, Path]) -> list[Arrow]:
    return import_arrows(modules)


def test_the_walk_sees_the_package(modules: dict[str, Path], arrows: list[Arrow]) -> None:
    # Guards against a vacuous pass (wrong root, nothing parsed).
    assert {"octscan.scan.stepper", "octscan.world.scene", "octscan.sim.runner"} <= set(modules)
    edges = {(a.source, a.target) for a in arrows}
    assert ("octscan.scan.stepper", "octscan.scan.sensing") in edges


def test_no_import_cycles(modules: dict[str, Path], arrows: list[Arrow]) -> None:
    cycles = import_cycles(modules, arrows)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_arrow_runs_back_up(arrows: list[Arrow]) -> None:
    bad = forbidden_arrows(arrows)
    assert not bad, "forbidden imports:\n" + "\n".join(map(str, bad))


def test_the_checks_catch_what_they_should(tmp_path: Path) -> None:
    # A tiny package with a cycle, a forbidden arrow and one hidden under TYPE_CHECKING.
    root = tmp_path / "octscan"
    (root / "service").mkdir(parents=True)
    (root / "sim").mkdir()
    for init in (root, root / "service", root / "sim"):
        (init / "__init__.py").write_text("")
    (root / "sim" / "a.py").write_text("from octscan.sim import b\n")
    (root / "sim" / "b.py").write_text("def f() -> None:\n    from . import a\n")
    (root / "service" / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from octscan.sim import a\n"
        "from octscan.sim.b import f\n"
    )
    mods = module_files(root)
    found = import_arrows(mods)
    assert import_cycles(mods, found) == [["octscan.sim.a", "octscan.sim.b"]]
    assert [(a.source, a.target) for a in forbidden_arrows(found)] == [
        ("octscan.service.c", "octscan.sim.b")
    ]


@pytest.mark.parametrize(("old", "name", "home"), SHIMS)
def test_old_paths_still_resolve(old: str, name: str, home: str) -> None:
    assert getattr(importlib.import_module(old), name) is getattr(
        importlib.import_module(home), name
    )
