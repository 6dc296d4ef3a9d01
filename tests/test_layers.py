"""The package's layers point one way: no import cycle between its subpackages.

Every module under ``src/teleprim`` is parsed with :mod:`ast` (nothing is imported), each
``teleprim`` import is resolved (absolute, relative, and those inside functions alike) to the
subpackage or top-level module it lands in, and the graph of those units must have no
strongly connected component of more than one node. The intended order is written down in
:data:`LAYERS` and checked too.
"""

from __future__ import annotations

import ast
import textwrap
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

import teleprim

PACKAGE = Path(teleprim.__file__).parent

#: The intended layers, lowest first; a unit may import only units of its own or a lower
#: layer. The root ``teleprim/__init__.py`` (a lazy facade over the public names) and the CLI
#: sit above everything.
LAYERS: tuple[frozenset[str], ...] = tuple(frozenset(layer) for layer in (
    {"errors", "interrupts", "names"},
    {"io", "schema", "inputs"},
    {"numerics"},
    {"dmp"},
    {"task"},  # the rig: file format, validation, kinematic insertion/collision check
    {"data"},
    {"learning"},
    {"sharing"},
    {"sim"},
    {"evaluation"},
    {"report"},
    {"interfaces"},  # live parts: the browser console, ROS 2, Foxglove (a person, a robot)
    {"cli", "__main__", "teleprim"},
))


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute module ``from ... import`` names, resolving a relative import."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def import_edges(root: Path) -> dict[str, set[str]]:
    """Module -> the ``root`` modules it imports, from every import statement anywhere in it.

    ``from pkg import name`` counts as importing ``pkg.name`` when that is a module of the
    package, else ``pkg``.
    """
    top = root.name
    files = sorted(root.rglob("*.py"))
    modules = {_module_name(f, root) for f in files}
    edges: dict[str, set[str]] = {}
    for f in files:
        name = _module_name(f, root)
        targets = edges.setdefault(name, set())
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"), filename=str(f))):
            if isinstance(node, ast.Import):
                found = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(node, name, f.name == "__init__.py")
                found = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            targets.update(m for m in found if m == top or m.startswith(top + "."))
    return edges


def unit_of(module: str) -> str:
    """The subpackage or top-level module a module belongs to (``teleprim`` for the root)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def unit_graph(edges: Mapping[str, Iterable[str]]) -> dict[str, set[str]]:
    """Collapse a module graph to its units, dropping imports within a unit."""
    graph: dict[str, set[str]] = {}
    for src, dsts in edges.items():
        targets = graph.setdefault(unit_of(src), set())
        for dst in dsts:
            if unit_of(dst) != unit_of(src):
                targets.add(unit_of(dst))
                graph.setdefault(unit_of(dst), set())
    return graph


def cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node, each sorted, sorted."""
    nodes = sorted(graph)
    index = {n: i for i, n in enumerate(nodes)}
    rows = [index[a] for a in nodes for b in graph[a]]
    cols = [index[b] for a in nodes for b in graph[a]]
    adj = csr_matrix(([1] * len(rows), (rows, cols)), shape=(len(nodes), len(nodes)))
    n, labels = connected_components(adj, directed=True, connection="strong")
    groups = [sorted(nodes[i] for i in range(len(nodes)) if labels[i] == k) for k in range(n)]
    return sorted(g for g in groups if len(g) > 1)


def shortest_cycle(graph: Mapping[str, Iterable[str]], group: Iterable[str]) -> list[str]:
    """A shortest closed walk through the first unit of ``group`` (breadth-first, in sorted
    order), e.g. ``["data", "sim", "data"]``."""
    group = sorted(group)
    start = group[0]
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for a in frontier:
            for b in sorted(set(graph[a]) & set(group)):
                if b == start:
                    path = [a]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if b not in parent:
                    parent[b] = a
                    nxt.append(b)
        frontier = nxt
    raise ValueError(f"{group} is not a cycle")


def witnesses(edges: Mapping[str, Iterable[str]], group: Iterable[str]) -> list[str]:
    """The module-level imports that make up a cycle between the units of ``group``."""
    group = set(group)
    return sorted(f"{src} -> {dst}" for src, dsts in edges.items() for dst in dsts
                  if unit_of(src) in group and unit_of(dst) in group and unit_of(src) != unit_of(dst))


def layer_violations(graph: Mapping[str, Iterable[str]], layers=LAYERS) -> list[str]:
    """Edges from a unit to one in a higher layer (or to a unit no layer names)."""
    rank = {u: i for i, layer in enumerate(layers) for u in layer}
    bad = []
    for src in sorted(graph):
        for dst in sorted(graph[src]):
            if src not in rank or dst not in rank:
                bad.append(f"{src} -> {dst}: {src if src not in rank else dst} is in no layer")
            elif rank[dst] > rank[src]:
                bad.append(f"{src} -> {dst}: imports upward")
    return bad


def _report(edges, found) -> str:
    graph = unit_graph(edges)
    return "; ".join(f"cycle {' <-> '.join(g)} (e.g. {' -> '.join(shortest_cycle(graph, g))}) via "
                     f"{', '.join(witnesses(edges, g))}" for g in found)


def test_no_cycle_between_subpackages():
    edges = import_edges(PACKAGE)
    found = cycles(unit_graph(edges))
    assert not found, _report(edges, found)


def test_layers_point_one_way():
    graph = unit_graph(import_edges(PACKAGE))
    assert not layer_violations(graph), layer_violations(graph)
    # Every unit of the package is placed in a layer (a new subpackage must be placed).
    assert set(graph) <= set().union(*LAYERS)


def test_graph_is_read_from_the_code():
    # Known imports, top-level and inside functions, so a parser that sees nothing fails.
    graph = unit_graph(import_edges(PACKAGE))
    assert "task" in graph["data"]  # data/synth.py checks its demos against the rig
    assert "data" in graph["sim"]  # sim/operators.py loads recordings (inside a function)
    assert "evaluation" in graph["report"]
    assert "report" in graph["cli"]


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "pkg"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text), encoding="utf-8")
    return root


def test_checker_reports_a_deliberate_cycle(tmp_path):
    # a -> b at module level (relative), b -> c inside a function, c -> a via "from pkg import".
    root = _package(tmp_path, {
        "__init__.py": "",
        "a/__init__.py": "",
        "a/x.py": "from ..b import y\n",
        "b/__init__.py": "",
        "b/y.py": "def f():\n    import pkg.c.z\n",
        "c/__init__.py": "",
        "c/z.py": "from pkg import a\nfrom pkg.d import w\n",
        "d/__init__.py": "",
        "d/w.py": "import numpy\nfrom . import v\n",
        "d/v.py": "",
    })
    edges = import_edges(root)
    assert edges["pkg.a.x"] == {"pkg.b.y"}
    assert edges["pkg.b.y"] == {"pkg.c.z"}
    assert edges["pkg.c.z"] == {"pkg.a", "pkg.d.w"}
    assert edges["pkg.d.w"] == {"pkg.d.v"}  # numpy is not ours; a within-unit import
    graph = unit_graph(edges)
    assert graph == {"pkg": set(), "a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    found = cycles(graph)
    assert found == [["a", "b", "c"]]
    message = _report(edges, found)
    assert "a <-> b <-> c" in message and "(e.g. a -> b -> c -> a)" in message
    assert "pkg.b.y -> pkg.c.z" in message
    assert "pkg.c.z -> pkg.d.w" not in message  # d is outside the cycle
    with pytest.raises(AssertionError, match="cycle a <-> b <-> c"):
        assert not found, message
    # Break the cycle and it is gone; the layer check still names the upward edge.
    (root / "c" / "z.py").write_text("from pkg.d import w\n", encoding="utf-8")
    graph = unit_graph(import_edges(root))
    assert cycles(graph) == []
    layers = tuple(frozenset(x) for x in ({"pkg"}, {"d"}, {"c"}, {"a"}, {"b"}))
    assert layer_violations(graph, layers) == ["a -> b: imports upward"]


def test_cycles_and_self_loops():
    graph = {"x": {"y"}, "y": {"x", "w"}, "w": {"v"}, "v": {"x"}, "z": {"z"}}
    assert cycles(graph) == [["v", "w", "x", "y"]]
    assert shortest_cycle(graph, ["v", "w", "x", "y"]) == ["v", "x", "y", "w", "v"]
    assert shortest_cycle({"x": {"y"}, "y": {"x"}}, ["x", "y"]) == ["x", "y", "x"]
    assert cycles({"x": set()}) == []
