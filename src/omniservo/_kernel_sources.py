"""The source files a compiled kernel is built from, found by reading the package's code.

Numba compiles a kernel together with every compiled helper it calls and every global constant
it reads, wherever they are defined; its disk cache checks the kernel's own file only. The
kernel cache (:mod:`omniservo._cache`) therefore keys each kernel by :meth:`KernelSources.hash_of`
a hash of the kernel's own file and of every package file that defines a name the kernel uses,
followed transitively:

- a function or class defined at the top level of a module: the names its body uses;
- a top-level assignment (``X = A + B``, ``fn = batch_kernel(_fn)``): the names of its value;
- ``from omniservo.x import name``: the binding of ``name`` in ``x`` (a submodule ``x/name.py``
  when there is one); ``import omniservo.x as m`` and other references to a whole module: every
  top-level binding of that module.

An edit to a module then recompiles only the kernels that use something it defines, not every
kernel of the package. The analysis errs on the side of more files, never fewer: every name in
a body counts (a local that shadows a global included), a whole file is hashed once any of its
names is used, a kernel with free variables (built inside a factory) or whose definition cannot
be found counts every binding of its module, and so does a star import. Names from outside the
package (``numpy``, ``numba``, builtins) are not followed: Numba's own cache checks its version.
"""

from __future__ import annotations

import ast
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from types import FunctionType

PACKAGE = "omniservo"

_Node = tuple[str, str]
"""A top-level binding: (file relative to the package, name); the name ``"*"`` stands for every
binding of the file."""


@dataclass
class _Module:
    """One parsed source file: its bytes and what each top-level name is bound to."""

    rel: str
    content: bytes
    tree: ast.Module
    bindings: dict[str, list[tuple[str, object]]] = field(default_factory=dict)
    star_imports: list[str] = field(default_factory=list)


class KernelSources:
    """Reads the package under ``package_dir`` on demand; each file is parsed at most once."""

    def __init__(self, package_dir: Path) -> None:
        self.package_dir = package_dir.resolve()
        self._modules: dict[str, _Module | None] = {}
        self._direct: dict[_Node, list[_Node]] = {}

    # ----------------------------------------------------------------------------- public
    def files_of(self, py_func: FunctionType) -> frozenset[str] | None:
        """The package files (paths relative to the package) that ``py_func``'s kernel is built
        from, its own included; ``None`` when ``py_func`` is not defined in the package."""
        rel = self._relative(Path(py_func.__code__.co_filename))
        module = self._module(rel) if rel is not None else None
        if rel is None or module is None:
            return None
        node = _definition(module.tree, py_func.__code__.co_firstlineno)
        if node is None or py_func.__code__.co_freevars:
            return self._whole_module(rel)
        return self._reach({(rel, name) for name in _names_used(node)} | {(rel, "")})

    def hash_of(self, files: frozenset[str]) -> str:
        """SHA-256 of ``files``' relative paths and contents, in sorted order (hex digits)."""
        digest = hashlib.sha256()
        for rel in sorted(files):
            module = self._module(rel)
            content = module.content if module is not None else b""
            digest.update(rel.encode())
            digest.update(b"\0")
            digest.update(len(content).to_bytes(8, "little"))
            digest.update(content)
        return digest.hexdigest()

    # ---------------------------------------------------------------------------- parsing
    def _relative(self, path: Path) -> str | None:
        try:
            return path.resolve().relative_to(self.package_dir).as_posix()
        except (ValueError, OSError):
            return None

    def _module(self, rel: str) -> _Module | None:
        if rel not in self._modules:
            path = self.package_dir / rel
            try:
                content = path.read_bytes()
                tree = ast.parse(content, filename=str(path))
            except (OSError, SyntaxError, ValueError):
                self._modules[rel] = None
            else:
                module = _Module(rel, content, tree)
                for statement in _top_level(tree.body):
                    self._bind(module, statement)
                self._modules[rel] = module
        return self._modules[rel]

    def _module_file(self, dotted: str) -> str | None:
        """``omniservo.a.b`` → ``a/b.py`` or ``a/b/__init__.py``, if it exists."""
        parts = dotted.split(".")
        if parts[0] != PACKAGE:
            return None
        for rel in ("/".join([*parts[1:], "__init__.py"]), "/".join(parts[1:]) + ".py"):
            if rel != ".py" and (self.package_dir / rel).is_file():
                return rel
        return None

    def _absolute(self, module: _Module, node: ast.ImportFrom) -> str:
        if not node.level:
            return node.module or ""
        package = [PACKAGE, *module.rel.split("/")[:-1]]
        base = package[: len(package) - node.level + 1]
        return ".".join([*base, *([node.module] if node.module else [])])

    def _bind(self, module: _Module, statement: ast.stmt) -> None:
        add = module.bindings.setdefault
        if isinstance(statement, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            add(statement.name, []).append(("body", statement))
        elif isinstance(statement, ast.Import):
            for alias in statement.names:
                rel = self._module_file(alias.name)
                if rel is None:
                    continue
                if alias.asname:
                    add(alias.asname, []).append(("module", rel))
                else:  # ``import omniservo.x.y`` binds ``omniservo``: count the module named
                    add(alias.name.split(".")[0], []).append(("module", rel))
        elif isinstance(statement, ast.ImportFrom):
            source = self._absolute(module, statement)
            for alias in statement.names:
                if alias.name == "*":
                    rel = self._module_file(source)
                    if rel is not None:
                        module.star_imports.append(rel)
                    continue
                submodule = self._module_file(f"{source}.{alias.name}")
                if submodule is not None:
                    add(alias.asname or alias.name, []).append(("module", submodule))
                    continue
                rel = self._module_file(source)
                if rel is not None:
                    add(alias.asname or alias.name, []).append(("name", (rel, alias.name)))
        elif isinstance(statement, ast.Assign | ast.AnnAssign | ast.AugAssign):
            targets = statement.targets if isinstance(statement, ast.Assign) else [statement.target]
            for target in targets:
                for name in ast.walk(target):
                    if isinstance(name, ast.Name):
                        add(name.id, []).append(("value", statement))

    # -------------------------------------------------------------------------- resolving
    def _reach(self, starts: set[_Node]) -> frozenset[str]:
        """The files of every binding reachable from ``starts`` (a plain graph search, so that
        cycles between bindings cannot cut a result short)."""
        files: set[str] = set()
        seen: set[_Node] = set()
        todo = list(starts)
        while todo:
            node = todo.pop()
            if node in seen:
                continue
            seen.add(node)
            files.add(node[0])
            todo += self._edges(node)
        return frozenset(files)

    def _whole_module(self, rel: str) -> frozenset[str]:
        return self._reach({(rel, "*")})

    def _edges(self, node: _Node) -> list[_Node]:
        """The bindings that ``node`` uses directly; ``(rel, "*")`` stands for a whole module."""
        if node in self._direct:
            return self._direct[node]
        rel, name = node
        module = self._module(rel)
        edges: list[_Node] = []
        if module is not None and name == "*":
            edges += [(rel, bound) for bound in module.bindings]
            edges += [(star, "*") for star in module.star_imports]
        elif module is not None:
            bindings = module.bindings.get(name, [])
            for kind, what in bindings:
                if kind in ("body", "value"):
                    assert isinstance(what, ast.AST)
                    edges += [(rel, used) for used in _names_used(what)]
                elif kind == "name":
                    assert isinstance(what, tuple)
                    edges.append(what)
                elif kind == "module":
                    assert isinstance(what, str)
                    edges.append((what, "*"))
            if not bindings:  # a builtin, or a name a star import may bring
                edges += [(star, name) for star in module.star_imports]
        self._direct[node] = edges
        return edges


def _top_level(body: list[ast.stmt]) -> list[ast.stmt]:
    """The module's statements, those inside top-level ``if``/``try``/``with`` blocks included."""
    statements: list[ast.stmt] = []
    for statement in body:
        statements.append(statement)
        if isinstance(statement, ast.If | ast.With):
            statements += _top_level(statement.body)
            statements += _top_level(getattr(statement, "orelse", []))
        elif isinstance(statement, ast.Try):
            statements += _top_level(statement.body + statement.orelse + statement.finalbody)
            for handler in statement.handlers:
                statements += _top_level(handler.body)
    return statements


def _definition(tree: ast.Module, line: int) -> ast.FunctionDef | None:
    """The function defined at ``line`` (its ``def`` or its first decorator), at any depth."""
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef):
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            if line in (node.lineno, first):
                return node
    return None


def _names_used(node: ast.AST) -> set[str]:
    """Every name read anywhere in ``node`` (decorators and annotations included)."""
    return {child.id for child in ast.walk(node) if isinstance(child, ast.Name)}
