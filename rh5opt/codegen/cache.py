"""Where compiled knot functions are cached on disk, and how entries are kept consistent.

One cache entry is a group of files in ``<cache dir>/codegen/`` that share a stem
``<function name>-<first 16 hex digits of the key>``:

``<stem>.so``
    the shared library, the only file that is loaded;
``<stem>.json``
    sidecar metadata: the full key, what the library was built from and with, its size and
    sha256 and the function's signature. A library whose sidecar is missing or disagrees
    is treated as corrupt or stale and rebuilt;
``<stem>.c``
    the generated C code, kept for debugging (nothing reads it back);
``<stem>.lock``
    an empty file locked (``flock``) while the entry is checked or built, so that two
    processes asking for the same function build it once.

Every file is written under a temporary name in the same directory and then moved into
place with ``os.replace``, so a reader never sees a half-written library even without
the lock. A process killed mid-build (``kill -9``) leaves only such temporaries
(``.<stem>.*.part``), which the next build of the entry deletes under the lock; a
library moved into place before its sidecar was written has no (or a disagreeing)
sidecar and is rebuilt. A write that fails for lack of room (disk full, quota,
``ulimit -f``) raises :class:`rh5opt.util.errors.DiskFullError` naming the file.

The cache directory must be writable (:func:`usable_cache_dir`): one that
``$RH5OPT_CACHE_DIR`` names and that cannot be used is an error (the user asked for
it); an unusable *default* one (read-only home, ``~/.cache`` a file, ...) is replaced by
a temporary directory for the process and the processes it starts, with one warning
(:class:`CacheDirWarning`) saying what that costs.
"""

from __future__ import annotations

import atexit
import glob
import hashlib
import json
import os
import re
import shutil
import tempfile
import time
import warnings
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path

try:  # POSIX only; elsewhere atomic replacement alone keeps readers safe.
    import fcntl
except ImportError:  # pragma: no cover - exercised only on Windows
    fcntl = None  # type: ignore[assignment]

from rh5opt.util.errors import disk_full_error, no_space

#: Bumped whenever the layout of an entry or the meaning of its key changes.
CACHE_FORMAT = 1

CACHE_DIR_ENV = "RH5OPT_CACHE_DIR"
_SUBDIR = "codegen"


def _repository_root() -> Path | None:
    """The source checkout this package runs from, if it runs from one (not a wheel)."""
    candidate = Path(__file__).resolve().parents[2]
    if (candidate / "pyproject.toml").is_file() and (candidate / "rh5opt").is_dir():
        return candidate
    return None


def cache_dir() -> Path:
    """Root of rh5opt's cache: ``$RH5OPT_CACHE_DIR``, else ``$XDG_CACHE_HOME/rh5opt``,
    else ``~/.cache/rh5opt``.

    The directory is not created here. Raises ValueError if it lies inside the source
    checkout, because generated artifacts must never end up in the repository.
    """
    explicit = os.environ.get(CACHE_DIR_ENV)
    if explicit:
        root = Path(explicit).expanduser()
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        # The XDG spec says relative values are invalid and must be ignored.
        base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
        root = base / "rh5opt"
    root = root.resolve()
    repo = _repository_root()
    if repo is not None and root.is_relative_to(repo):
        raise ValueError(
            f"cache directory {str(root)!r} is inside the rh5opt repository {str(repo)!r}; "
            f"generated libraries must live outside it. Set {CACHE_DIR_ENV} to a directory "
            "elsewhere (or unset it to use ~/.cache/rh5opt)."
        )
    return root


class CacheDirWarning(RuntimeWarning):
    """The default cache directory is unusable: a temporary one is used instead."""


#: What each cache directory asked for turned out to be: itself, or the temporary one
#: that replaces an unusable default (checked once per process and directory).
_USABLE: dict[Path, Path] = {}


def _unusable(root: Path) -> str | None:
    """Why files cannot be created in ``root`` (created if missing), or None if they can."""
    if root.exists() and not root.is_dir():
        return "Not a directory"
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return exc.strerror or str(exc)
    if not os.access(root, os.W_OK | os.X_OK):
        return "Permission denied"
    try:  # as root, or on a read-only mount, only trying tells
        fd, probe = tempfile.mkstemp(dir=root, prefix=".rh5opt-probe-")
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    _unlink_quietly(Path(probe))
    return None


def usable_cache_dir() -> Path:
    """:func:`cache_dir`, created and checked writable (once per process).

    If ``$RH5OPT_CACHE_DIR`` names a directory that cannot be used (a path through a file,
    no permission, a read-only file system), ValueError naming it and the variable. If the
    *default* directory cannot be used, a temporary directory (deleted when this process
    exits) replaces it, for this process and, through ``$RH5OPT_CACHE_DIR``, the processes
    it starts; a :class:`CacheDirWarning` says so once and what it costs.
    """
    root = cache_dir()
    if root in _USABLE:
        return _USABLE[root]
    reason = _unusable(root)
    if reason is None:
        _USABLE[root] = root
        return root
    if os.environ.get(CACHE_DIR_ENV):
        raise ValueError(f"cannot use {str(root)!r} as rh5opt's cache directory ({reason}); set "
                         f"{CACHE_DIR_ENV} to a writable directory (it names this one) or unset "
                         "it to use ~/.cache/rh5opt")
    fallback = Path(tempfile.mkdtemp(prefix="rh5opt-cache-")).resolve()
    atexit.register(shutil.rmtree, fallback, ignore_errors=True)
    os.environ[CACHE_DIR_ENV] = str(fallback)
    _USABLE[root] = _USABLE[fallback] = fallback
    warnings.warn(
        f"rh5opt: the cache directory {str(root)!r} cannot be used ({reason}); compiled "
        f"functions go to the temporary directory {str(fallback)!r}, deleted when this process "
        "ends, so every run compiles its knot functions again (seconds per structure for a "
        "small robot, about 30 s for an RH5 case). Set "
        f"{CACHE_DIR_ENV} to a writable directory to keep them.", CacheDirWarning, stacklevel=2)
    return fallback


def library_dir() -> Path:
    """Directory holding the compiled knot functions (created if missing), in
    :func:`usable_cache_dir`."""
    path = usable_cache_dir() / _SUBDIR
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot use {str(path)!r} in rh5opt's cache directory "
                         f"({exc.strerror or exc}); set {CACHE_DIR_ENV} to a writable "
                         "directory") from exc
    return path


def compute_key(fields: dict[str, object]) -> str:
    """sha256 (hex) of a canonical JSON rendering of ``fields``."""
    text = json.dumps({"format": CACHE_FORMAT, **fields}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory.

    Raises :class:`~rh5opt.util.errors.DiskFullError` (naming ``path``) for lack of room.
    """
    raw = data.encode() if isinstance(data, str) else data
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    except OSError as exc:
        if no_space(exc):
            raise disk_full_error(exc, path, "rh5opt's cache file") from exc
        raise
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
        os.replace(tmp, path)
    except BaseException as exc:
        _unlink_quietly(Path(tmp))
        if no_space(exc):
            raise disk_full_error(exc, path, "rh5opt's cache file") from exc
        raise


class LockBusy(Exception):
    """A lock asked for without waiting is held by someone else (:func:`file_lock`)."""


@contextmanager
def file_lock(path: Path, *, wait: bool = True) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the (empty) file ``path``, created if missing; the
    kernel drops it if the process dies. With ``wait=False``, raise :class:`LockBusy` at
    once instead of waiting for another holder."""
    with open(path, "a+b") as fh:
        if fcntl is not None:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                raise LockBusy(str(path)) from None
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def remove_temporaries(path: Path) -> None:
    """Delete the temporaries that killed :func:`write_atomic` calls left for ``path``; call
    only under a lock that every writer of ``path`` holds."""
    for leftover in path.parent.glob(f".{glob.escape(path.name)}.*.part"):
        _unlink_quietly(leftover)


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass


@dataclass(frozen=True)
class CacheEntry:
    """The files of one cached library (see the module docstring)."""

    name: str
    key: str
    directory: Path

    @property
    def stem(self) -> str:
        safe = re.sub(r"[^A-Za-z0-9_]", "_", self.name)[:80]
        return f"{safe}-{self.key[:16]}"

    def _file(self, suffix: str) -> Path:
        return self.directory / f"{self.stem}{suffix}"

    library = property(lambda self: self._file(".so"), doc="The compiled library.")
    metadata = property(lambda self: self._file(".json"), doc="The sidecar (written last).")
    source = property(lambda self: self._file(".c"), doc="The generated C code.")
    lock_file = property(lambda self: self._file(".lock"), doc="The entry's lock.")

    def new_temporary_library(self) -> Path:
        """A fresh, empty temporary file next to the library for the compiler to write."""
        fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=f".{self.stem}.so.", suffix=".part")
        os.close(fd)
        return Path(tmp)

    def remove_leftovers(self) -> None:
        """Delete temporary files of builds that were killed; call only under the lock."""
        for leftover in self.directory.glob(f".{self.stem}.*.part"):
            _unlink_quietly(leftover)

    def locked(self, *, wait: bool = True) -> AbstractContextManager[None]:
        """Hold an exclusive lock on this entry (threads and processes alike); ``wait=False``:
        raise :class:`LockBusy` if someone holds it (e.g. a background build)."""
        return file_lock(self.lock_file, wait=wait)

    def read_metadata(self) -> dict | None:
        """The sidecar as a dict, or None if it is missing or unreadable."""
        try:
            data = json.loads(self.metadata.read_text())
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) else None

    def write_metadata(self, data: dict) -> None:
        write_atomic(self.metadata, json.dumps(data, indent=1, sort_keys=True) + "\n")

    def problem(self, signature: dict) -> str | None:
        """Why the cached library cannot be trusted, "" if there is simply none yet, or
        None if it looks valid (a valid entry still has to load, see build.py).

        ``signature`` is the expected value of the sidecar's "signature" field.
        """
        has_library = self.library.exists()
        if not has_library and not self.metadata.exists():
            return ""
        if not has_library:
            return "the library file is missing but its metadata is present"
        meta = self.read_metadata()
        if meta is None:
            return f"its metadata file {self.metadata.name} is missing or unreadable"
        if meta.get("format") != CACHE_FORMAT or meta.get("key") != self.key:
            return "its metadata belongs to a different build (key or format mismatch)"
        if meta.get("signature") != signature:
            return "its inputs/outputs do not match the function (stale caller-provided key?)"
        size = self.library.stat().st_size
        if size != meta.get("library_bytes"):
            return f"the library has {size} bytes, its metadata says {meta.get('library_bytes')}"
        if file_sha256(self.library) != meta.get("library_sha256"):
            return "the library's sha256 differs from the one recorded when it was built"
        return None


def build_library(entry: CacheEntry, *, source: str, build, signature: dict, metadata: dict,
                  force: bool = False) -> float | None:
    """Compile ``source`` into ``entry`` unless a valid library is cached there.

    ``build(source_path, output_path)`` runs the compiler. Under the entry's lock: the C
    source is written, the library built into a temporary file and moved into place, and
    the sidecar recorded (``metadata`` plus key, signature, size, sha256, build time).
    Returns the build time in seconds, or None when the cached library was kept. Shared by
    every hand-written C kernel of rh5opt (solver backward pass, rollout, knot assembly).
    """
    with entry.locked():
        if not force and entry.problem(signature) is None:
            return None
        entry.remove_leftovers()
        write_atomic(entry.source, source)
        start = time.perf_counter()
        temporary = entry.new_temporary_library()
        try:
            build(entry.source, temporary)
            os.replace(temporary, entry.library)
        except BaseException:
            temporary.unlink(missing_ok=True)
            raise
        seconds = time.perf_counter() - start
        entry.write_metadata({
            "format": CACHE_FORMAT,
            "key": entry.key,
            "signature": signature,
            **metadata,
            "library_bytes": entry.library.stat().st_size,
            "library_sha256": file_sha256(entry.library),
            "build_seconds": round(seconds, 3),
            "built_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "built_by_pid": os.getpid(),
        })
        return seconds
