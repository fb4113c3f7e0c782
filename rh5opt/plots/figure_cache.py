"""A report's figures kept by everything they are drawn from, so that a solve that finds the
same solution again copies them instead of drawing them.

Drawing the seven figures (PNG and PDF) is most of a warm ``rh5opt solve``: about 4.5 s of
CPU for W2, 2.3 s of wall time on two cores, against 0.35 s of solving. A warm re-run of a
case finds the same solution to the last bit (the solve is deterministic), so its figures
are the same files; :func:`cached_figures` copies them from ``<cache dir>/figures/<key>/``
(about 20 ms) where :func:`figures_key` matches, and :func:`store_figures` keeps what was
drawn. A solution that differs in any bit is a miss and is drawn.

**The key** is derived, never listed by hand, from

* the figures' arguments: every field of the solution, of its analysis and of the Pinocchio
  model (its serialization), walked generically (:func:`value_digest`: dataclasses field by
  field, arrays by dtype, shape and bytes); a value of a type the walk does not know makes
  the figures uncacheable (drawn, nothing stored);
* the code: :func:`rh5opt.codegen.sources.source_digest` of :mod:`rh5opt.plots` (the closure
  of its imports: every module of the package that drawing reaches);
* the third-party code loaded in the process (every top-level module outside the standard
  library: its name, ``__version__`` and file; conservative: a module loaded by another
  path of the run is a different key, drawn again);
* matplotlib's settings (every rcParam) and the fonts it can choose from, and
  ``$SOURCE_DATE_EPOCH`` (the date written into the PDFs; without it a copied PDF keeps the
  date it was first drawn at, its only difference from a fresh drawing).

An entry is a folder holding the files and ``manifest.json`` (the key and each file's size
and sha256), moved into place whole (``os.replace`` of a temporary folder), so a reader sees
all of an entry or none; one whose manifest disagrees with its files is a miss and is
replaced. The :data:`KEEP` most recently used entries are kept (about 1.6 MB each for W2);
a store that is killed midway leaves a ``.<key>.*.part`` folder, removed by the next store.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rh5opt.util.atomic import atomic_output

#: Bumped when the layout of an entry or the meaning of its key changes.
FORMAT = 1
#: How many entries are kept (the most recently used).
KEEP = 24
_SUBDIR = "figures"
_MANIFEST = "manifest.json"


class Unkeyable(TypeError):
    """A value of a type :func:`value_digest` does not know: the figures are not cached."""


def _feed(digest, value, where: str) -> None:
    if value is None or isinstance(value, (bool, int, float, str)):
        digest.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, np.generic):
        _feed(digest, value.item(), where)
    elif isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        if array.dtype.hasobject:
            raise Unkeyable(f"{where}: an object array")
        digest.update(f"array:{array.dtype.str}:{array.shape};".encode())
        digest.update(array.tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        digest.update(f"{type(value).__module__}.{type(value).__qualname__}{{".encode())
        for field in dataclasses.fields(value):
            digest.update(f"{field.name}=".encode())
            _feed(digest, getattr(value, field.name), f"{where}.{field.name}")
        digest.update(b"}")
    elif isinstance(value, dict):
        digest.update(f"dict:{len(value)}{{".encode())
        for key in sorted(value, key=repr):
            _feed(digest, key, where)
            _feed(digest, value[key], f"{where}[{key!r}]")
        digest.update(b"}")
    elif isinstance(value, (list, tuple)):
        digest.update(f"{type(value).__name__}:{len(value)}[".encode())
        for i, item in enumerate(value):
            _feed(digest, item, f"{where}[{i}]")
        digest.update(b"]")
    elif type(value).__name__ == "Model" and hasattr(value, "saveToString"):  # pinocchio
        digest.update(b"pinocchio.Model:" + value.saveToString().encode())
    else:
        raise Unkeyable(f"{where}: a {type(value).__module__}.{type(value).__qualname__}")


def value_digest(value, where: str = "value") -> str:
    """The sha256 (hex) of ``value`` walked field by field (see the module docstring);
    :class:`Unkeyable` for a value of a type it does not know."""
    digest = hashlib.sha256()
    _feed(digest, value, where)
    return digest.hexdigest()


def _third_party() -> list[tuple[str, str | None, str | None]]:
    """(name, ``__version__``, file) of every loaded top-level module outside the standard
    library and rh5opt."""
    out = []
    for name in sorted({n.partition(".")[0] for n in list(sys.modules)}):
        if name in sys.stdlib_module_names or name.startswith("_") or name == "rh5opt":
            continue
        module = sys.modules.get(name)
        if module is None:
            continue
        with warnings.catch_warnings():  # some packages deprecate __version__ (MarkupSafe)
            warnings.simplefilter("ignore", DeprecationWarning)
            version = getattr(module, "__version__", None)
        out.append((name, version if isinstance(version, str) else None,
                    getattr(module, "__file__", None)))
    return out


def figures_key(solution, model, analysis) -> str | None:
    """The key of the figures of ``solution`` (see the module docstring), or None where one
    of the arguments cannot be keyed."""
    import matplotlib
    import matplotlib.backends.backend_pdf  # noqa: F401 - its modules (fontTools) in the key
    from matplotlib import font_manager

    from rh5opt.codegen.sources import source_digest

    try:
        arguments = [value_digest(solution, "solution"), value_digest(model, "model"),
                     value_digest(analysis, "analysis")]
    except Unkeyable:
        return None
    fonts = sorted((f.fname, f.name, f.style, f.variant, str(f.weight), f.stretch)
                   for f in font_manager.fontManager.ttflist)
    settings = sorted((key, repr(value)) for key, value in matplotlib.rcParams.items())
    description = {"format": FORMAT, "arguments": arguments,
                   "code": source_digest(("rh5opt.plots",)), "modules": _third_party(),
                   "rc": settings, "fonts": fonts,
                   "source_date_epoch": os.environ.get("SOURCE_DATE_EPOCH")}
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cache_root() -> Path:
    """``<cache dir>/figures`` (:func:`rh5opt.codegen.cache.usable_cache_dir`)."""
    from rh5opt.codegen.cache import usable_cache_dir

    return usable_cache_dir() / _SUBDIR


def cached_figures(key: str, names: Sequence[str], out_dir: str | os.PathLike[str]) -> list[Path] | None:
    """Copy the entry ``key``'s files ``names`` into ``out_dir`` (each atomically) and return
    their paths, or None where there is no entry or it disagrees with its manifest."""
    entry = cache_root() / key[:32]
    try:
        manifest = json.loads((entry / _MANIFEST).read_text())
        if manifest.get("format") != FORMAT or manifest.get("key") != key \
                or sorted(manifest.get("files", {})) != sorted(names):
            return None
        blobs = {}
        for name in names:
            data = (entry / name).read_bytes()
            if len(data) != manifest["files"][name]["size"] or \
                    hashlib.sha256(data).hexdigest() != manifest["files"][name]["sha256"]:
                return None
            blobs[name] = data
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in blobs.items():
        with atomic_output(out / name) as tmp:
            tmp.write_bytes(data)
        paths.append(out / name)
    try:
        os.utime(entry)  # most recently used: kept longest
    except OSError:
        pass
    return paths


def store_figures(key: str, paths: Sequence[Path]) -> None:
    """Keep the drawn files ``paths`` as the entry ``key``, then drop all but the :data:`KEEP`
    most recently used entries. A cache that cannot be written is left as it is (the
    figures were written; only a later run's copy is lost)."""
    try:
        root = cache_root()
        root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{key[:32]}.", suffix=".part", dir=root))
        try:
            files = {}
            for path in paths:
                shutil.copyfile(path, staging / path.name)
                files[path.name] = {"size": path.stat().st_size, "sha256": _file_sha256(path)}
            (staging / _MANIFEST).write_text(json.dumps({"format": FORMAT, "key": key,
                                                         "files": files}, indent=1))
            entry = root / key[:32]
            if entry.exists():
                shutil.rmtree(entry, ignore_errors=True)  # a disagreeing entry, or an equal one
            os.replace(staging, entry)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        entries = sorted((p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")),
                         key=lambda p: p.stat().st_mtime, reverse=True)
        # and the staging folders of stores killed midway (one of a concurrent store, removed
        # here, makes that store give up: harmless, its figures were written)
        stale = [p for p in root.iterdir() if p.name.startswith(".") and p.name.endswith(".part")]
        for old in entries[KEEP:] + stale:
            shutil.rmtree(old, ignore_errors=True)
    except OSError:
        return
