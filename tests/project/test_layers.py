"""The rooms and their arrows: automaton <- components <- fmus <- studies.

No module imports from a layer above its own (also inside functions: a lazy import is still
an arrow); inside ``components/`` only the arrows CONTRIBUTING.md states
(``quadrotor -> control``, ``quadrotor -> fmi``, ``formation`` apart, every block room to
``native``, none back); the native rooms (``automaton/native``, ``components/native``)
import no block module; and no import cycle between modules, lazy imports included (an
import under ``if TYPE_CHECKING`` runs nothing and closes no cycle). Read from the source
with ``ast``, so the check needs none of the optional dependencies."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import networkx as nx
import pytest

from tests.helpers import ROOT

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


def _imports(name: str, path: Path, lazy: bool = True, typing: bool = True) -> set[str]:
    """The project modules that ``name`` imports (absolute or relative), at any depth or
    (``lazy=False``) at module level only (also inside a module-level ``if`` or ``try``, but
    not under ``if TYPE_CHECKING``); ``typing=False`` leaves out the imports under
    ``if TYPE_CHECKING`` at any depth (what runs)."""
    tree = _parse(path.read_text(encoding="utf-8"), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    nodes = _statements(tree, typing) if lazy else _module_level(tree)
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


@functools.lru_cache(maxsize=None)
def _parse(text: str, filename: str) -> ast.Module:
    """The tree of a source, parsed once per text (both graphs read every module; the
    trees are only read)."""
    return ast.parse(text, filename=filename)


def _type_only(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and ast.unparse(node.test).endswith("TYPE_CHECKING")


#: The fields that hold statements (an import is a statement, so it sits in one of these
#: at any depth: function, class, with, loop, try and its handlers, match cases).
_BODIES = ("body", "orelse", "finalbody", "handlers", "cases")


def _statements(tree: ast.Module, typing: bool = True):
    """Every statement at any depth (no expression holds one); ``typing=False``: not those
    under ``if TYPE_CHECKING`` (the ``else`` branch runs)."""
    stack: list[ast.AST] = list(tree.body)
    while stack:
        node = stack.pop()
        yield node
        if not typing and _type_only(node):
            stack.extend(node.orelse)  # type: ignore[attr-defined]  # (an If)
            continue
        for f in _BODIES:
            stack.extend(getattr(node, f, ()))


def _module_level(tree: ast.Module):
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        yield node
        if _type_only(node):
            continue  # for the type checker only: nothing runs
        if isinstance(node, (ast.If, ast.Try)):
            stack.extend(ast.iter_child_nodes(node))


def _layer(module: str) -> str:
    """The room of ``hycosim.<room>.rest``."""
    return module.split(".")[1]


def _graph(lazy: bool, typing: bool = True) -> nx.DiGraph:
    g = nx.DiGraph()
    for name, path in MODULES.items():
        g.add_node(name)
        g.add_edges_from((name, t) for t in _imports(name, path, lazy, typing))
    return g


GRAPH = _graph(lazy=True)
#: What runs: module level and lazy imports, not the type checker's.
RUNNING = _graph(lazy=True, typing=False)

#: The arrows between the rooms of components/ (CONTRIBUTING.md): quadrotor uses the
#: generic controllers and FMU blocks, formation stands apart; every block room may use
#: the native room's shared C header, the native room none of them.
COMPONENT_ARROWS = {"control": {"native"}, "fmi": {"native"}, "formation": {"native"},
                    "quadrotor": {"control", "fmi", "native"}, "native": set()}
#: What the engine's native room may import from the engine: its utilities, no block.
NATIVE_ENGINE = {"hycosim.automaton.atomic", "hycosim.automaton.exceptions"}


def _component_room(module: str) -> str | None:
    """The room of ``hycosim.components.<room>.rest`` (None for the package itself)."""
    parts = module.split(".")
    return parts[2] if parts[1] == "components" and len(parts) > 2 else None


def _upward(g: nx.DiGraph) -> list[str]:
    return sorted(f"{a} -> {b}" for a, b in g.edges if RANK[_layer(b)] > RANK[_layer(a)])


def _across_components(g: nx.DiGraph) -> list[str]:
    """Arrows between rooms of components/ that CONTRIBUTING.md does not state."""
    bad = []
    for a, b in g.edges:
        ra, rb = _component_room(a), _component_room(b)
        if ra and rb and ra != rb and rb not in COMPONENT_ARROWS.get(ra, set()):
            bad.append(f"{a} -> {b}")
    return sorted(bad)


def _native_imports_blocks(g: nx.DiGraph) -> list[str]:
    """Imports of the native rooms that reach a block module (what runs)."""
    bad = []
    for a, b in g.edges:
        if a.startswith("hycosim.automaton.native") and _layer(b) == "automaton" and \
                not b.startswith("hycosim.automaton.native") and b not in NATIVE_ENGINE:
            bad.append(f"{a} -> {b}")
        if a.startswith("hycosim.components.native") and _layer(b) == "components" and \
                not b.startswith("hycosim.components.native"):
            bad.append(f"{a} -> {b}")
    return sorted(bad)


def _cycles(g: nx.DiGraph) -> list[list[str]]:
    """The import cycles (strongly connected sets of two or more modules), sorted."""
    return sorted(sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1)


def test_the_modules_are_found():
    assert {"hycosim.automaton.master", "hycosim.components.control.mpc", "hycosim.fmus.build",
            "hycosim.studies.cli"} <= set(MODULES)


@pytest.mark.parametrize("layer", LAYERS)
def test_no_module_imports_from_a_layer_above_its_own(layer):
    up = [e for e in _upward(GRAPH) if _layer(e.split(" -> ")[0]) == layer]
    assert up == [], f"imports that run up the layers from {layer}/: {up}"


def test_the_rooms_of_components_import_along_the_stated_arrows_only():
    assert _across_components(GRAPH) == []


def test_the_native_rooms_import_no_block_module():
    assert _native_imports_blocks(RUNNING) == []


def test_no_import_cycles_lazy_imports_included():
    assert _cycles(RUNNING) == []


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
    # what runs: the lazy one, not the type-only one
    assert _imports("hycosim.components.quadrotor.m", f, typing=False) == {
        "hycosim.automaton.trace", "hycosim.components.control.mpc"}


def test_the_checker_fails_each_kind_of_bad_arrow():
    def graph(*edges: str) -> nx.DiGraph:
        return nx.DiGraph([e.split(" -> ") for e in edges])

    up = "hycosim.components.control.mpc -> hycosim.studies.cli"
    assert _upward(graph(up, "hycosim.studies.cli -> hycosim.automaton.block")) == [up]
    # inside components/: back along an arrow, from the room that stands apart, into it
    back = ["hycosim.components.control.blocks -> hycosim.components.quadrotor.plant",
            "hycosim.components.formation.consensus -> hycosim.components.control.mpc",
            "hycosim.components.fmi.block -> hycosim.components.formation.graph"]
    fine = ["hycosim.components.quadrotor.attitude -> hycosim.components.control.blocks",
            "hycosim.components.quadrotor.fmu_fleet -> hycosim.components.fmi.block",
            "hycosim.components.formation.consensus -> hycosim.components.native",
            "hycosim.components -> hycosim.components.quadrotor.plant"]
    assert _across_components(graph(*back, *fine)) == sorted(back)
    # a native room that imports a block, lazily or not (its utilities are fine)
    native = ["hycosim.automaton.native -> hycosim.automaton.family",
              "hycosim.components.native -> hycosim.components.control.blocks"]
    assert _native_imports_blocks(graph(
        *native, "hycosim.automaton.native -> hycosim.automaton.exceptions")) == sorted(native)
    # a cycle closed by a lazy import is a cycle
    assert _cycles(graph("hycosim.a.x -> hycosim.a.y", "hycosim.a.y -> hycosim.a.z",
                         "hycosim.a.z -> hycosim.a.x", "hycosim.a.z -> hycosim.a.w")) == [
        ["hycosim.a.x", "hycosim.a.y", "hycosim.a.z"]]

