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

Cost: parsing the knot builders' closures (83 files for W2's structures) took 1.4 s of a
1.55 s warm build on the shared 2-core machine, every run. So what a file imports is kept by
the sha256 of its contents (and its module name, which resolves relative imports, and the
Python version): in the process, and on disk in ``<cache dir>/sources/`` (written
atomically; unreadable or missing means parse again), so that a warm run reads and hashes
the files but parses only those that changed. Which imported names are modules of the
package is checked against the files at every call, never cached. :func:`source_digest` is
also cached per process (called once per distinct set of roots).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import sys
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


def _parsed_imports(path: Path, name: str, package: str) -> set[str]:
    """Every module name the file's ``import`` statements name (relative ones resolved
    against ``package``), whether or not it is one of the package's."""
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
    return found


#: Bumped when what is stored per file changes.
IMPORTS_FORMAT = 1
#: The parsed imports of files by content key (see the module docstring), this process's.
_KNOWN: dict[str, list[str]] = {}
_STORE_LOADED = False
_STORE_DIRTY = False


def _store_path() -> Path | None:
    from rh5opt.codegen.cache import cache_dir

    try:
        return cache_dir() / "sources" / f"imports-v{IMPORTS_FORMAT}.json"
    except ValueError:  # a cache directory inside the checkout: no store
        return None


def _load_store() -> None:
    global _STORE_LOADED
    _STORE_LOADED = True
    path = _store_path()
    try:
        stored = json.loads(path.read_text()) if path is not None else {}
    except (OSError, ValueError):
        return
    if isinstance(stored, dict):
        for key, names in stored.items():
            if isinstance(names, list) and all(isinstance(n, str) for n in names):
                _KNOWN.setdefault(key, names)


def _save_store() -> None:
    """Write the known imports (merged with what is stored now) atomically; a cache that
    cannot be written only costs the next run its parsing."""
    global _STORE_DIRTY
    path = _store_path()
    if path is None or not _STORE_DIRTY:
        return
    from rh5opt.codegen.cache import write_atomic

    _STORE_DIRTY = False
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, json.dumps(_KNOWN, sort_keys=True, separators=(",", ":")))
    except OSError:
        pass


def _content_key(data: bytes, name: str, package: str) -> str:
    digest = hashlib.sha256(f"{sys.version_info[:2]}\0{name}\0{package}\0".encode())
    digest.update(data)
    return digest.hexdigest()


def forget_parsed_imports() -> None:
    """Drop this process's memory of parsed imports (the store on disk is read again), as a
    new process starts; for tests."""
    global _STORE_LOADED
    _KNOWN.clear()
    _STORE_LOADED = False


def _imported_modules(path: Path, root: Path, locate=None) -> set[str]:
    """The ``rh5opt`` modules that the file at ``path`` imports (relative imports resolved);
    ``locate(name)``: :func:`module_file` under ``root`` (memoized by the caller)."""
    locate = locate or (lambda module: module_file(module, root))
    global _STORE_DIRTY
    name = _module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    if not _STORE_LOADED:
        _load_store()
    key = _content_key(path.read_bytes(), name, package)
    if key in _KNOWN:
        found = set(_KNOWN[key])
    else:
        found = _parsed_imports(path, name, package)
        _KNOWN[key] = sorted(found)
        _STORE_DIRTY = True
    with_parents = {".".join(m.split(".")[:n]) for m in found for n in range(1, m.count(".") + 2)}
    return {m for m in with_parents if m.split(".")[0] == PACKAGE and locate(m) is not None}


def source_closure(roots: Iterable[str], root: Path = PACKAGE_ROOT) -> list[Path]:
    """Every source file that the modules ``roots`` import, directly or not, themselves
    included, sorted. Raises ValueError for a root that is not a module of the package."""
    # Each module's file is looked up once per call, still against the files at every call:
    # W2's knot closures looked ~2600 times for ~90 modules (two stat calls each), 55 ms
    # on a quiet machine and 0.4 s of a warm build under load, where a stat is slow.
    files: dict[str, Path | None] = {}

    def locate(module: str) -> Path | None:
        if module not in files:
            files[module] = module_file(module, root)
        return files[module]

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
        for module in _imported_modules(path, root, locate):
            todo.append(locate(module))  # type: ignore[arg-type]
    _save_store()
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
