"""The rooms and their arrows: automaton <- components <- fmus <- studies.

No module imports from a layer above its own (also inside functions: a lazy import is still
an arrow), and no import cycle between modules. Read from the source with ``ast``, so the
check needs none of the optional dependencies."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("automaton", "components", "fmus", "studies")
RANK = {name: i for i, name in enumerate(LAYERS)}


def _modules() -> dict[str, Path]:
    mods = {}
    for top in LAYERS:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            mods[".".join(("hycosim", *parts))] = path
    return mods


MODULES = _modules()


def _imports(name: str, path: Path, lazy: bool = True) -> set[str]:
    """The project modules that ``name`` imports (absolute or relative), at any depth or
    (``lazy=False``) at module level only (also inside a module-level ``if`` or ``try``, but
    not under ``if TYPE_CHECKING``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    nodes = ast.walk(tree) if lazy else _module_level(tree)
    for node in nodes:
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            # `from pkg import mod` names a module when pkg.mod is one
            targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in MODULES else stem
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in MODULES:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _module_level(tree: ast.Module):
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and ast.unparse(node.test).endswith("TYPE_CHECKING"):
            continue  # for the type checker only: nothing runs
        if isinstance(node, (ast.If, ast.Try)):
            stack.extend(ast.iter_child_nodes(node))


def _layer(module: str) -> str:
    """The room of ``hycosim.<room>.rest``."""
    return module.split(".")[1]


def _graph(lazy: bool) -> nx.DiGraph:
    g = nx.DiGraph()
    for name, path in MODULES.items():
        g.add_node(name)
        g.add_edges_from((name, t) for t in _imports(name, path, lazy))
    return g


GRAPH = _graph(lazy=True)


def test_the_modules_are_found():
    assert {"hycosim.automaton.master", "hycosim.components.control.mpc", "hycosim.fmus.build",
            "hycosim.studies.cli"} <= set(MODULES)


@pytest.mark.parametrize("layer", LAYERS)
def test_no_module_imports_from_a_layer_above_its_own(layer):
    up = sorted(f"{a} -> {b}" for a, b in GRAPH.edges
                if _layer(a) == layer and RANK[_layer(b)] > RANK[layer])
    assert up == [], f"imports that run up the layers from {layer}/: {up}"


def test_no_import_cycles_at_module_level():
    # Lazy imports inside functions may close a loop (a kernel's self-test calls its numpy
    # twin); what runs at import must not.
    cycles = sorted(sorted(c) for c in nx.simple_cycles(_graph(lazy=False)) if len(c) > 1)
    assert cycles == [], f"import cycles: {cycles}"


def test_the_checker_sees_upward_and_relative_imports(tmp_path):
    # the checker itself: a relative import two levels up and a lazy import in a function
    f = tmp_path / "m.py"
    f.write_text("from ..control import mpc\n"
                 "def g():\n    from hycosim.studies import cli\n"
                 "    import hycosim.automaton.trace\n")
    found = _imports("hycosim.components.quadrotor.m", f)
    assert found == {"hycosim.components.control.mpc", "hycosim.studies.cli",
                     "hycosim.automaton.trace"}
    # at module level only: the lazy import and the type-only one are not import-time arrows
    f.write_text("from typing import TYPE_CHECKING\nimport hycosim.automaton.trace\n"
                 "if TYPE_CHECKING:\n    from hycosim.studies import cli\n"
                 "def g():\n    from hycosim.components.control import mpc\n")
    assert _imports("hycosim.components.quadrotor.m", f, lazy=False) == {"hycosim.automaton.trace"}
