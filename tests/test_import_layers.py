"""The layer rules of docs/ARCHITECTURE.md, read from the source with ast (module-level AND function-local imports):
no import cycle in dm_vo/ or matcher/, matcher/ never imports dm_vo/, neither imports or runs apps/, eval/ never
imports viz/, the core maths imports no I/O module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dm_vo", "matcher")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> tuple[dict[str, set[str]], dict[str, str]]:
    """Module -> the modules of these packages it imports anywhere in its file; module -> its source."""
    paths = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}

    def resolve(name: str) -> str | None:  # ``a.b.c`` may be a name c defined in module a.b
        while name and name not in paths:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    sources: dict[str, str] = {}
    for mod, path in paths.items():
        sources[mod] = text = path.read_text()
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = package
                    for _ in range(node.level - 1):
                        pkg = pkg.rpartition(".")[0]
                    base = f"{pkg}.{base}".rstrip(".")
                names = [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            targets |= {t for t in map(resolve, names) if t and t != mod}
        graph[mod] = targets
    return graph, sources


GRAPH, SOURCES = _import_graph()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def _edges(src: str, dst: tuple[str, ...]) -> list[tuple[str, str]]:
    def under(m: str, p: str) -> bool:
        return m == p or m.startswith(p + ".")

    return sorted((a, b) for a, bs in GRAPH.items() if under(a, src) for b in bs if any(under(b, d) for d in dst))


def test_the_graph_is_read() -> None:
    assert len(GRAPH) > 100
    assert "dm_vo.tracking.frontend" in GRAPH["dm_vo.vo_runner"]  # module level
    assert "dm_vo.matchers.auto" in GRAPH["dm_vo.matchers"]  # function-local, inside create_matcher


def test_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycles() -> None:
    assert _cycles(GRAPH) == []


@pytest.mark.parametrize("src, banned", [
    ("matcher", ("dm_vo",)),
    ("dm_vo.eval", ("dm_vo.viz",)),
    ("dm_vo.geometry", ("dm_vo.atomic", "dm_vo.mapdb", "dm_vo.sources", "dm_vo.viz", "dm_vo.eval", "dm_vo.tracking")),
    ("dm_vo.graph", ("dm_vo.atomic", "dm_vo.mapdb", "dm_vo.sources", "dm_vo.viz", "dm_vo.eval", "dm_vo.tracking")),
    ("dm_vo.local_ba", ("dm_vo.atomic", "dm_vo.mapdb", "dm_vo.sources", "dm_vo.viz", "dm_vo.eval", "dm_vo.tracking")),
    ("dm_vo.tracks", ("dm_vo.atomic", "dm_vo.mapdb", "dm_vo.sources", "dm_vo.viz", "dm_vo.eval", "dm_vo.tracking")),
    ("dm_vo.tracking", ("dm_vo.sources", "dm_vo.viz", "dm_vo.eval", "dm_vo.vo_runner", "dm_vo.atomic")),
])
def test_layers(src: str, banned: tuple[str, ...]) -> None:
    assert _edges(src, banned) == []


def test_no_library_module_imports_or_runs_apps() -> None:
    offenders = [m for m, text in SOURCES.items()
                 if any(s in text for s in ("from apps", "import apps", '"apps.', "'apps."))]
    assert offenders == []
