"""The import graph of ``backhoe_dob`` has no circles (issue 21, "The house in order").

Every ``import``/``from ... import`` of every module is an edge, wherever it stands: at module
level, inside a function (a lazy import only postpones a circle to the first call) or under
``if``/``try``.  Relative imports are resolved against the importing module's package, and
``from pkg import name`` points at the submodule ``pkg.name`` when there is one, else at
``pkg``.  Importing a submodule does not count as importing its parent packages (every
submodule of a package whose ``__init__`` re-exports it would otherwise be a circle).

One case per top-level subpackage (and one for the top-level modules): a case fails if a
circle runs through any of its modules, and names the circle.
"""
from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / 'backhoe_dob'
PACKAGE = ROOT.name


def module_name(path: Path) -> str:
    parts = (PACKAGE, *path.relative_to(ROOT).with_suffix('').parts)
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(ROOT.rglob('*.py'))}


def imported(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that module ``name`` (file ``path``) imports, anywhere in it."""
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - (node.level - 1)]
                source = '.'.join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ''
            targets = [f'{source}.{alias.name}' if f'{source}.{alias.name}' in known else source
                       for alias in node.names]
        else:
            continue
        found.update(t for t in targets if t in known and t != name)
    return found


@functools.lru_cache(maxsize=1)
def import_graph() -> dict[str, set[str]]:
    found = modules()
    return {name: imported(name, path, set(found)) for name, path in found.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    result: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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
            if len(component) > 1:
                result.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return result


def a_circle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One circle through the first module of ``component``, as a path back to it."""
    members = set(component)
    start = component[0]
    paths = {start: [start]}
    frontier = [start]
    while frontier:  # breadth first: the shortest way back
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f'{component} is not a circle')  # pragma: no cover


def group(name: str) -> str:
    """The top-level subpackage of a module, or ``'top-level'``."""
    parts = name.split('.')
    if len(parts) > 2 or (len(parts) == 2 and (ROOT / parts[1]).is_dir()):
        return parts[1]
    return 'top-level'


GROUPS = ['bag', 'sweep', 'commands', 'nodes', 'core', 'top-level']


def test_the_groups_cover_every_module():
    named = set(GROUPS)
    assert {group(name) for name in modules()} <= named


def test_the_graph_sees_relative_function_level_and_package_imports():
    graph = import_graph()
    reader = graph[f'{PACKAGE}.bag.reader']
    assert f'{PACKAGE}.bag.records' in reader           # from .records import ...
    assert f'{PACKAGE}.bag.db3' in reader               # inside open_bag
    assert f'{PACKAGE}.bag.records' in graph[f'{PACKAGE}.bag.writer']  # from . import records
    assert f'{PACKAGE}.core.errors' in graph[f'{PACKAGE}.bag.schemas']  # from ..core.errors
    assert circles({'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}) == [['a', 'b', 'c']]


@pytest.mark.parametrize('name', GROUPS)
def test_no_import_circle_runs_through(name):
    graph = import_graph()
    found = [a_circle(graph, c) for c in circles(graph) if any(group(m) == name for m in c)]
    assert not found, 'import circles: ' + '; '.join(' -> '.join(c) for c in found)
