"""No import cycles in our code, at two grains, with every import counted: module level, inside functions
(the lazy imports that hide a cycle from import-linter's layer contracts and from a plain `import`) and inside
classes. Only imports under `if TYPE_CHECKING:` are left out: they never run.

- modules: `a` imports `b` imports ... `a`;
- components: a top-level package's direct children (`station.engine`, `station.analysis`, `db.store`,
  `web.api`), so `station.engine.unit_steps -> station.analysis -> station.engine.plan` is the cycle
  engine <-> analysis even though no single module is in it twice.

A cycle that cannot be cut yet is named in ALLOWED with why and who removes it; the allow-list must only
shrink: an entry that is no longer a cycle fails the test too, so whoever cuts one deletes its entry."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("station", "db", "web", "fixtures")

# Each entry: the cycle's members, sorted (a strongly connected component of the graph), and why it stays.
ALLOWED_COMPONENT_CYCLES: dict[tuple[str, ...], str] = {}
ALLOWED_MODULE_CYCLES: dict[tuple[str, ...], str] = {}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def our_modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            if "migrations" in path.parts and pkg == "db":
                continue  # alembic's scripts are loaded by alembic, never imported
            mods[module_name(path)] = path
    return mods


def _type_checking_only(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or \
        (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Every Import/ImportFrom in the tree, skipping the bodies of `if TYPE_CHECKING:`."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _type_checking_only(node):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _resolve(name: str, mods: dict[str, set[str]]) -> str | None:
    """The deepest of our modules `name` names (`station.engine.plan.Limit` -> `station.engine.plan`)."""
    while name:
        if name in mods:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph(sources: dict[str, tuple[str, bool]]) -> dict[str, set[str]]:
    """{module: (its source, is it a package's __init__)} -> {module: the modules of ours it imports}."""
    graph: dict[str, set[str]] = {m: set() for m in sources}
    for mod, (src, is_pkg) in sources.items():
        for node in _imports(ast.parse(src, mod)):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                if node.level:  # relative: from the module's package, up level-1 packages
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    prefix = ".".join(base + ([node.module] if node.module else []))
                else:
                    prefix = node.module or ""
                # `from pkg import sub` imports the submodule; `from mod import name` the module
                targets = [f"{prefix}.{a.name}" for a in node.names]
            for t in targets:
                dep = _resolve(t, graph)
                if dep is not None and dep != mod:
                    graph[mod].add(dep)
    return graph


def component(mod: str) -> str:
    return ".".join(mod.split(".")[:2])


def collapse(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        c = component(mod)
        out.setdefault(c, set()).update(component(d) for d in deps if component(d) != c)
    return out


def cycles(graph: dict[str, set[str]]) -> list[tuple[str, ...]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[tuple[str, ...]] = []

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
            scc = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                found.append(tuple(sorted(scc)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def a_path(graph: dict[str, set[str]], scc: tuple[str, ...]) -> str:
    """One concrete loop through the component, for the message: a -> b -> ... -> a."""
    members, start = set(scc), scc[0]
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    path = [start]
                    while v != start:
                        path.append(v)
                        v = prev[v]
                    return " -> ".join([start, *reversed(path[1:]), start])
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return " -> ".join(scc)


def report(graph: dict[str, set[str]], allowed: dict[tuple[str, ...], str]) -> list[str]:
    found = cycles(graph)
    problems = [f"import cycle: {a_path(graph, c)}" for c in found if c not in allowed]
    problems += [f"allow-listed cycle {c} is gone: delete its entry" for c in allowed if c not in found]
    return problems


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph({m: (p.read_text(), p.name == "__init__.py") for m, p in our_modules().items()})


def test_no_import_cycle_between_modules(graph):
    assert report(graph, ALLOWED_MODULE_CYCLES) == []


def test_no_import_cycle_between_components(graph):
    assert report(collapse(graph), ALLOWED_COMPONENT_CYCLES) == []


def test_the_graph_sees_function_level_relative_and_class_level_imports():
    """The test itself can fail: a cycle made only of a lazy, a relative and a class-level import is found, and
    an import under TYPE_CHECKING is not counted."""
    graph = import_graph({
        "station.a": ("import os\ndef f():\n    from station import b\n", False),
        "station.b": ("from .c import d\n", False),
        "station.c": ("", True),
        "station.c.d": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import station.b\n"
                        "class K:\n    from ..a import f\n", False),
    })
    assert graph == {"station.a": {"station.b"}, "station.b": {"station.c.d"}, "station.c": set(),
                     "station.c.d": {"station.a"}}
    assert cycles(graph) == [("station.a", "station.b", "station.c.d")]
    assert report(graph, {}) == ["import cycle: station.a -> station.b -> station.c.d -> station.a"]
    assert report(graph, {("station.x", "station.y"): "gone"})[-1].startswith("allow-listed cycle")
    assert cycles(collapse(graph)) == [("station.a", "station.b", "station.c")]
