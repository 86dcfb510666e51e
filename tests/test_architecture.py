"""The package's structure: no import cycle, sensor types told apart in one place, no silenced
override errors, no module over 500 lines.

These read the sources (with :mod:`ast`), never import them: a module that would only fail at
import time still shows here, with the file and line to look at.
"""

from __future__ import annotations

import ast
import re
from collections import deque
from collections.abc import Iterator
from functools import cache
from itertools import pairwise
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = SRC / "omniservo"

SENSOR_CLASSES = frozenset({"UnifiedCamera", "CameraRig", "GeneralisedCamera", "ImagingSensor"})
SENSOR_DISPATCH_FILE = PACKAGE / "scenarios" / "build.py"  # the one place that builds sensors by type
MAX_LINES = 500


# ----------------------------------------------------------------------------- reading the sources
def _sources() -> list[Path]:
    return sorted(path for path in SRC.rglob("*.py") if "__pycache__" not in path.parts)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def _modules() -> dict[str, Path]:
    return {_module_name(path): path for path in _sources() if path.is_relative_to(PACKAGE)}


@cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _where(path: Path, line: int) -> str:
    return f"{path.relative_to(ROOT)}:{line}"


# ----------------------------------------------------------------------------- import graph
def _is_package(module: str) -> bool:
    return _modules()[module].name == "__init__.py"


def _resolve_relative(module: str, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import …`` written in ``module``."""
    base = module.split(".") if _is_package(module) else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, target] if target else base)


def _imported_modules(module: str) -> Iterator[tuple[str, int]]:
    """Every package module ``module`` imports, anywhere in it (functions, TYPE_CHECKING …)."""
    known = _modules()
    for node in ast.walk(_tree(known[module])):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known:
                    yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            target = node.module if node.level == 0 else _resolve_relative(module, node.level, node.module)
            if target is None or target.split(".")[0] != "omniservo":
                continue
            for alias in node.names:
                submodule = f"{target}.{alias.name}"
                if submodule in known:
                    yield submodule, node.lineno
                elif target in known:
                    yield target, node.lineno


def _import_graph() -> dict[str, dict[str, int]]:
    """``graph[a][b]`` = the first line of ``a`` that imports ``b``.

    A package's ``__init__`` importing its own submodules is no dependency here: it only
    gathers names, and the submodules' own imports are what can close a cycle.
    """
    graph: dict[str, dict[str, int]] = {}
    for module in _modules():
        edges = graph.setdefault(module, {})
        for target, line in _imported_modules(module):
            own_submodule = _is_package(module) and target.startswith(module + ".")
            if target != module and not own_submodule:
                edges.setdefault(target, line)
    return graph


def _strongly_connected(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module, iteratively."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(sorted(component))
    return components


def _shortest_cycle(graph: dict[str, dict[str, int]], members: list[str]) -> list[str]:
    """A shortest cycle through the first module of a strongly connected component."""
    start, inside = members[0], set(members)
    parent: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for child in sorted(graph[node]):
            if child not in inside:
                continue
            if child == start:
                path = [node]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                return [*reversed(path), start]
            if child not in parent:
                parent[child] = node
                queue.append(child)
    raise AssertionError(f"no cycle through {start}")  # pragma: no cover - a component has one


def _describe_cycle(graph: dict[str, dict[str, int]], cycle: list[str]) -> str:
    steps = [f"  {a} → {b}  ({_where(_modules()[a], graph[a][b])})" for a, b in pairwise(cycle)]
    return " → ".join(cycle) + "\n" + "\n".join(steps)


def test_no_import_cycle() -> None:
    graph = _import_graph()
    cycles = [_describe_cycle(graph, _shortest_cycle(graph, c)) for c in _strongly_connected(graph)]
    assert not cycles, "import cycles among the package's modules:\n" + "\n".join(cycles)


def test_the_cycle_finder_reports_a_known_cycle() -> None:
    graph = {"a": {"b": 1}, "b": {"c": 2}, "c": {"a": 3, "d": 4}, "d": {}, "e": {"e": 5}}
    assert _strongly_connected(graph) == [["a", "b", "c"]]
    assert _shortest_cycle(graph, ["a", "b", "c"]) == ["a", "b", "c", "a"]


# ----------------------------------------------------------------------------- sensor dispatch
def _class_names(node: ast.expr) -> Iterator[tuple[str, int]]:
    """The class names in the second argument of ``isinstance``: names, tuples, unions."""
    if isinstance(node, ast.Name):
        yield node.id, node.lineno
    elif isinstance(node, ast.Attribute):
        yield node.attr, node.lineno
    elif isinstance(node, ast.Tuple | ast.List | ast.Set):
        for element in node.elts:
            yield from _class_names(element)
    elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr):
        yield from _class_names(node.left)
        yield from _class_names(node.right)
    elif isinstance(node, ast.Subscript):  # typing.Union[A, B]
        yield from _class_names(node.slice)


def test_sensor_types_are_told_apart_only_where_sensors_are_built() -> None:
    found = []
    for path in _sources():
        if path == SENSOR_DISPATCH_FILE:
            continue
        for node in ast.walk(_tree(path)):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)):
                continue
            if node.func.id != "isinstance" or len(node.args) != 2:
                continue
            for name, line in _class_names(node.args[1]):
                if name in SENSOR_CLASSES:
                    found.append(f"{_where(path, line)}: isinstance(…, {name})")
    assert not found, (
        f"code that branches on the sensor's type outside {SENSOR_DISPATCH_FILE.relative_to(ROOT)} "
        "(use the sensor's own interface):\n" + "\n".join(found)
    )


# ----------------------------------------------------------------------------- type checking
IGNORE_OVERRIDE = re.compile(r"type:\s*ignore\[[^\]]*\boverride\b")


def test_no_ignored_override_errors() -> None:
    found = [
        f"{_where(path, number)}: {line.strip()}"
        for path in _sources()
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if IGNORE_OVERRIDE.search(line)
    ]
    assert not found, "an override that breaks its base class's signature, silenced:\n" + "\n".join(found)


# ----------------------------------------------------------------------------- module size
def test_no_module_over_the_line_limit() -> None:
    found = []
    for path in _sources():
        lines = len(path.read_text(encoding="utf-8").splitlines())
        if lines > MAX_LINES:
            found.append(f"{_where(path, 1)}: {lines} lines")
    assert not found, f"modules over {MAX_LINES} lines (split them by concept):\n" + "\n".join(found)
