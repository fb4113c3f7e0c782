"""The rh5opt source files a piece of code depends on, found from the code's own imports.

A cache of compiled code is only as good as its key: a key that hashes a hand-written list of
modules goes stale the day someone adds a module the list forgets (the knot structures'
key once left out ``knots/kinematic_jacobians.py``, so edits to it kept running the old
compiled Jacobians). Here the list is *derived*: starting from a few root modules, every
``import``/``from  import`` statement of the package (at module level or inside a
function) is followed through the package's own files, parsed with :mod:`ast` and never
imported, until no new module is found.

Conventions:

* ``from pkg import name`` depends on ``pkg`` (its ``__init__.py``) and, where ``pkg.name`` is
  a module, on that module too; ``import pkg.mod`` on ``pkg.mod`` alone;
* a module's parent packages count too: Python runs their ``__init__.py`` on the way to it,
  so the closure is a superset of what importing the roots loads (``sys.modules`` after
  the import, which ``tests/test_structure_cache.py`` checks), plus the modules imported
  inside functions;
* only files of the ``rh5opt`` package are followed (third-party packages are keyed by their
  versions where that matters, e.g. CasADi's in the knot structure key).

Cost: parsing the knot builders' closure (~40 files) takes ~0.1 s; results are cached per
process (:func:`source_digest` is called once per distinct set of roots).
"""

from __future__ import annotations

import ast
import functools
import hashlib
from collections.abc import Iterable
from pathlib import Path

PACKAGE = "rh5opt"
#: The directory holding the ``rh5opt`` package's sources.
PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def module_file(name: str, root: Path = PACKAGE_ROOT) -> Path | None:
    """The source file of module ``name`` (``rh5opt.a.b``) under ``root``, or None."""
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    base = root.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = [PACKAGE, *rel.parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported_modules(path: Path, root: Path) -> set[str]:
    """The ``rh5opt`` modules that the file at ``path`` imports (relative imports resolved)."""
    name = _module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_bytes(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                if node.level > 1:
                    base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    with_parents = {".".join(m.split(".")[:n]) for m in found for n in range(1, m.count(".") + 2)}
    return {m for m in with_parents
            if m.split(".")[0] == PACKAGE and module_file(m, root) is not None}


def source_closure(roots: Iterable[str], root: Path = PACKAGE_ROOT) -> list[Path]:
    """Every source file that the modules ``roots`` import, directly or not, themselves
    included, sorted. Raises ValueError for a root that is not a module of the package."""
    todo = []
    for name in roots:
        if module_file(name, root) is None:
            raise ValueError(f"{name!r} is not a module of {PACKAGE} under {root}")
        parts = name.split(".")
        todo += [module_file(".".join(parts[:n]), root) for n in range(1, len(parts) + 1)]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for module in _imported_modules(path, root):
            todo.append(module_file(module, root))  # type: ignore[arg-type]
    return sorted(seen)


def digest_files(paths: Iterable[Path], root: Path = PACKAGE_ROOT) -> str:
    """The sha256 (hex) of the files' paths (relative to ``root``) and contents."""
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(str(path.relative_to(root)).encode() + b"\0")
        data = path.read_bytes()
        digest.update(len(data).to_bytes(8, "little") + data)
    return digest.hexdigest()


@functools.cache
def source_digest(roots: tuple[str, ...]) -> str:
    """The digest of :func:`source_closure` of ``roots`` (sorted tuple of module names), for
    cache keys: any edit of any file those modules reach changes it."""
    return digest_files(source_closure(roots))
