"""The import graph of labrig/, drivers/ and calibration/, built from the source: no cycles, and
imports point down the layers only (docs/architecture.md).

Every import statement counts — at module level, inside a function, under ``if TYPE_CHECKING:`` —
because each is a dependency a reader has to hold in mind, and a type-only import is where a
runtime cycle starts the day someone moves it out of the guard.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("labrig", "drivers", "calibration")


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Module name → source file, for every ``.py`` under the packages."""
    found = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _base(name: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The module a ``from … import`` names, relative imports resolved against the importer."""
    if not node.level:
        return node.module or ""
    package = name.split(".") if is_package else name.split(".")[:-1]
    package = package[: len(package) - (node.level - 1)]
    return ".".join(package + ([node.module] if node.module else []))


def import_graph(found: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the modules of the tree it imports. ``from p import x`` is an edge to ``p.x`` when
    that is a module of the tree, else to ``p`` (where the name is defined); ``import a.b.c`` is
    an edge to the longest of ``a.b.c``, ``a.b``, ``a`` that is a module of the tree."""
    graph: dict[str, set[str]] = {}
    for name, path in found.items():
        targets: list[str] = []
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets += [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _base(name, path.name == "__init__.py", node)
                targets += [f"{base}.{a.name}" if f"{base}.{a.name}" in found else base
                            for a in node.names]
        edges = set()
        for target in targets:
            while target and target not in found:
                target = target.rpartition(".")[0]
            if target and target != name:
                edges.add(target)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Each strongly connected component of more than one module, as one cycle through it
    (``[a, b, …, a]``), sorted: Tarjan's algorithm, then a shortest path back to the start."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph.get(v, ()):
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(_cycle_through(graph, set(c), c[0]) for c in components)


def _cycle_through(graph: dict[str, set[str]], members: set[str], start: str) -> list[str]:
    """A shortest cycle from ``start`` back to itself inside one component (breadth first)."""
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(came_from[path[-1]])
                    return [start, *reversed(path[:-1]), start] if v != start else [start, start]
                if w not in came_from:
                    came_from[w] = v
                    following.append(w)
        frontier = following
    raise AssertionError(f"{start} is in a component but on no cycle")


def describe(found_cycles: list[list[str]]) -> str:
    return "; ".join(" → ".join(c) for c in found_cycles)


# --- the cycle finder, on graphs whose answer is known ---------------------------------------


def test_the_finder_names_a_cycle_in_a_fake_graph():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"f"}, "f": {"e"}}
    assert cycles(graph) == [["a", "b", "c", "a"], ["e", "f", "e"]]
    assert describe(cycles(graph)) == "a → b → c → a; e → f → e"


def test_the_finder_passes_a_fake_graph_without_a_cycle():
    assert cycles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_counts_type_only_and_function_level_imports(tmp_path):
    (tmp_path / "labrig").mkdir()
    (tmp_path / "drivers").mkdir()
    (tmp_path / "calibration").mkdir()
    (tmp_path / "labrig" / "__init__.py").write_text("")
    (tmp_path / "labrig" / "a.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from labrig.b import B\n")
    (tmp_path / "labrig" / "b.py").write_text("def f():\n    from . import a\n")
    (tmp_path / "labrig" / "c.py").write_text("import labrig.b\nfrom labrig import a as _\n")
    graph = import_graph(modules(tmp_path))
    assert graph == {"labrig": set(), "labrig.a": {"labrig.b"}, "labrig.b": {"labrig.a"},
                     "labrig.c": {"labrig.a", "labrig.b"}}
    assert describe(cycles(graph)) == "labrig.a → labrig.b → labrig.a"


# --- the tree ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(modules())


def test_no_module_imports_itself_back(graph):
    found = cycles(graph)
    assert not found, f"import cycles: {describe(found)}"


def _edges_from(graph: dict[str, set[str]], prefix: str) -> list[tuple[str, str]]:
    return sorted((m, t) for m, ts in graph.items() if m == prefix or m.startswith(prefix + ".")
                  for t in ts)


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_calibration_imports_only_drivers(graph):
    bad = [(m, t) for m, t in _edges_from(graph, "calibration")
           if not (_in(t, "calibration") or _in(t, "drivers"))]
    assert not bad, f"calibration imports above its layer: {bad}"


def test_model_and_control_import_no_io_no_drivers_no_cli(graph):
    above = ("drivers", "calibration", "labrig.sim", "labrig.rig", "labrig.loop", "labrig.record",
             "labrig.live", "labrig.commands", "labrig.cli", "labrig.backends")
    bad = [(m, t) for layer in ("labrig.model", "labrig.control")
           for m, t in _edges_from(graph, layer) if any(_in(t, a) for a in above)]
    assert not bad, f"model/control import above their layer: {bad}"


def test_no_command_imports_another(graph):
    commands = [m for m in graph if m.startswith("labrig.commands.")]
    bad = [(m, t) for m in commands for t in graph[m]
           if t in commands and not t.rpartition(".")[2].startswith("_")
           and t != "labrig.commands.options"]
    assert not bad, f"a command imports another command: {bad}"


def package_of(module: str) -> str:
    """The layer a module belongs to: ``labrig.<x>`` (a package or a top-level module), or
    ``drivers``, or ``calibration``."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "labrig" else parts[0]


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    packages: dict[str, set[str]] = {}
    for module, targets in graph.items():
        edges = packages.setdefault(package_of(module), set())
        edges.update(package_of(t) for t in targets if package_of(t) != package_of(module))
    return packages


def test_the_package_graph_groups_modules_by_layer():
    graph = {"labrig.loop.armed": {"labrig.loop.rows", "labrig.safety", "drivers.daq"},
             "labrig.safety": {"drivers.faults"}, "drivers.daq": {"drivers.faults"},
             "labrig.loop.rows": set(), "drivers.faults": set()}
    assert package_graph(graph) == {"labrig.loop": {"labrig.safety", "drivers"},
                                    "labrig.safety": {"drivers"}, "drivers": set()}


def test_no_package_imports_itself_back(graph):
    found = cycles(package_graph(graph))
    assert not found, f"import cycles between packages: {describe(found)}"
