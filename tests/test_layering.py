"""The package's layering: the engine imports nothing outside itself, the client knows nothing of
the server, and no two parts of the package import each other (no import cycle), counting the
imports inside functions too. Read from the source (ast), so a lazy import cannot hide a cycle."""

from __future__ import annotations

import ast
from pathlib import Path

import foamlab

ROOT = Path(foamlab.__file__).resolve().parent


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports() -> dict[str, set[str]]:
    """module -> the foamlab modules it imports (absolute names), anywhere in its body."""
    graph: dict[str, set[str]] = {}
    for path in ROOT.rglob("*.py"):
        if "_frontend" in path.parts:
            continue
        mod = _module_name(path)
        is_pkg = path.name == "__init__.py"
        pkg = mod if is_pkg else mod.rpartition(".")[0]
        out: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                out |= {a.name for a in node.names if a.name.startswith("foamlab")}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")
                    base = base[: len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.startswith("foamlab"):
                    out.add(target)
        graph[mod] = out
    return graph


def _part(mod: str) -> str:
    """The top-level part of the package a module belongs to (foamlab.engine.x -> engine)."""
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "foamlab"


def test_engine_imports_nothing_outside_itself():
    bad = {(m, t) for m, ts in _imports().items() if _part(m) == "engine"
           for t in ts if _part(t) != "engine"}
    assert not bad, sorted(bad)


def test_client_knows_nothing_of_the_server():
    assert not _imports()["foamlab.client"], _imports()["foamlab.client"]


def test_no_import_cycle_between_parts_of_the_package():
    edges: dict[str, set[str]] = {}
    for m, ts in _imports().items():
        a = _part(m)
        if a == "foamlab":
            continue  # the package's __init__ re-exports; it is nobody's dependency
        for t in ts:
            b = _part(t)
            if b not in (a, "foamlab"):
                edges.setdefault(a, set()).add(b)
    # depth-first search for a cycle
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        path.append(u)
        for v in sorted(edges.get(u, ())):
            if state.get(v) == 1:
                return path[path.index(v):] + [v]
            if v not in state and (c := visit(v)):
                return c
        state[u] = 2
        path.pop()
        return None

    for u in sorted(edges):
        if u not in state:
            cycle = visit(u)
            assert cycle is None, " -> ".join(cycle)
    assert "engine" in {p for ps in edges.values() for p in ps}  # the graph is not empty
