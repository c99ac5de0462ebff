"""The code that computes a sweep's cells, and its hash.

A sweep folder records ``code_hash()``; a re-run with other code is refused, so rows of
two code versions never read as one sweep. The hash covers only what can change a row:
the whole ``learner`` package (the numerics), and the ``lfdlog`` modules that the
modules making cells and rows import, followed through the import graph (``ROOTS``;
imports inside functions included, ``if TYPE_CHECKING:`` imports not). So a change to
the command line, the viewer, the bridges or the demo cache (a library's demos are
hashed by content, ``cells.library_hash``) leaves every sweep folder valid.

The graph is read from the source (``ast``), not from ``sys.modules``: a process that
ran other commands holds modules no cell needs, and a module imported only inside a
function is not loaded until that function runs. ``tests/test_sweep_code.py`` checks
that every ``lfdlog``/``learner`` module a process loads while computing real cells is
in the hashed set.
"""

from __future__ import annotations

import ast
import hashlib
from collections.abc import Iterable
from pathlib import Path

PACKAGES = ("lfdlog", "learner")
WHOLE = ("learner",)  # hashed whole: every module of the package
# What makes cells and rows: the cells' settings and ids, the worker's computation, the rows' columns.
ROOTS = ("lfdlog.sweep.cells", "lfdlog.sweep.compute", "lfdlog.sweep.results")
SOURCE_ROOT = Path(__file__).resolve().parents[2]


def module_file(name: str, root: Path = SOURCE_ROOT) -> Path | None:
    """The source file of module ``name`` under ``root`` (a package's ``__init__.py``), or None."""
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> Iterable[ast.Import | ast.ImportFrom]:
    """Every import statement of a module, at any depth, but not under ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                stack.extend(child.orelse)
                continue
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child
            stack.append(child)


def _imported_names(name: str, path: Path, root: Path) -> set[str]:
    """The modules the source of module ``name`` imports (of ours or not)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in _imports(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
            continue
        if node.level:
            parts = package.split(".")
            if node.level - 1 >= len(parts):
                raise ValueError(f"{path}: a relative import beyond the top package (level {node.level})")
            anchor = ".".join(parts[: len(parts) - (node.level - 1)])
            base = f"{anchor}.{node.module}" if node.module else anchor
        else:
            base = node.module or ""
        out.add(base)
        for a in node.names:  # ``from pkg import mod`` imports the module pkg.mod when there is one
            if module_file(f"{base}.{a.name}", root) is not None:
                out.add(f"{base}.{a.name}")
    return out


def import_closure(roots: Iterable[str] = ROOTS, root: Path = SOURCE_ROOT) -> set[str]:
    """The modules of ``PACKAGES`` that importing ``roots`` and running their functions
    can load: the roots, what they import, recursively, and every enclosing package
    (importing ``a.b.c`` runs ``a/__init__.py`` and ``a/b/__init__.py``)."""
    seen: set[str] = set()
    todo = list(roots)
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            mod = ".".join(parts[:i])
            if mod in seen or parts[0] not in PACKAGES:
                continue
            path = module_file(mod, root)
            if path is None:
                continue  # a name imported from a module (not a module), or not ours
            seen.add(mod)
            todo.extend(_imported_names(mod, path, root))
    return seen


def hashed_files(root: Path = SOURCE_ROOT) -> list[Path]:
    """The source files ``code_hash`` covers, in path order."""
    files = {p for package in WHOLE for p in (root / package).rglob("*.py")}
    files |= {p for m in import_closure(ROOTS, root) if (p := module_file(m, root)) is not None}
    return sorted(files, key=lambda p: p.relative_to(root).as_posix())


def code_hash(root: Path = SOURCE_ROOT) -> str:
    """sha256 over each hashed file's path (relative to ``root``) and bytes."""
    h = hashlib.sha256()
    for path in hashed_files(root):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()
