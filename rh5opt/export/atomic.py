"""Atomic file output: a reader never sees a half-written file.

Every output file of rh5opt is first written to a temporary file in the destination's own
directory (so that the final rename stays on one file system) and then moved into place
with :func:`os.replace`, which is atomic on POSIX and Windows. If writing fails, the
temporary file is removed and the previous file, if any, is left untouched.

A write that fails because the disk is full (``ENOSPC``), the user's quota is used up
(``EDQUOT``) or the file size limit (``ulimit -f``, ``EFBIG``) is hit raises
:class:`DiskFullError`, an ``OSError`` whose message names the file (the bare ``OSError``
names nothing). A process killed while writing (``kill -9``, power loss) leaves only its
temporary file, named ``.<name>.<random>.tmp<suffix>`` (:func:`temporary_target`
recognises them), never a truncated file under the final name; whoever next writes into
the folder may delete such leftovers (:mod:`rh5opt.run_dir` does, under its lock).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

#: The ``errno`` values that mean "no room for this file": disk full, quota exceeded,
#: file size limit.
NO_SPACE_ERRNOS = frozenset(
    code for code in (errno.ENOSPC, getattr(errno, "EDQUOT", None), errno.EFBIG) if code is not None
)
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]+\.tmp(\.[^.]*)?$")


class DiskFullError(OSError):
    """Writing ``filename`` failed for lack of room (see :data:`NO_SPACE_ERRNOS`); the
    message says which file and that nothing was left under its name."""

    def __init__(self, code: int, message: str, filename: str | None = None):
        # (OSError pickles as (errno, strerror): filename optional, so that the error
        # crosses a process pool)
        super().__init__(code, message, *([filename] if filename is not None else []))
        self.message = message

    def __str__(self) -> str:  # the message alone, without OSError's "[Errno N] ...: 'file'"
        return self.message


def no_space(error: BaseException) -> bool:
    """Whether ``error`` is an OSError saying that there is no room for the file."""
    return isinstance(error, OSError) and error.errno in NO_SPACE_ERRNOS


def disk_full_error(error: OSError, path: str | os.PathLike[str], what: str = "",
                    doing: str = "writing") -> DiskFullError:
    """The :class:`DiskFullError` for ``error`` (one of :data:`NO_SPACE_ERRNOS`) raised
    while ``doing`` (default "writing") ``path``; ``what`` optionally says what it is."""
    reason = {errno.EFBIG: "the file size limit (ulimit -f) was hit"}.get(
        error.errno, "the disk is full (or the disk quota is used up)")
    label = f"{what} " if what else ""
    message = (f"{reason} while {doing} {label}{os.fspath(path)} ({os.strerror(error.errno)}); "
               "the file was not written and no partial copy was left: free some space and run again")
    return DiskFullError(error.errno, message, os.fspath(path))


def temporary_target(name: str) -> str | None:
    """The file name that ``name`` (a bare file name) is the temporary of, if it is one of
    :func:`atomic_output`'s temporaries; else None."""
    match = _TEMPORARY.match(name)
    return match.group("name") if match else None


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it onto ``path``.

    The caller writes the complete file to the yielded path (which keeps ``path``'s
    suffix, so tools that infer the format from the name still work). Missing parent
    directories are created.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp_name = tempfile.mkstemp(
            dir=target.parent, prefix=f".{target.name}.", suffix=f".tmp{target.suffix}"
        )
    except OSError as error:  # not even an empty file fits (no inode left)
        if no_space(error):
            raise disk_full_error(error, target) from error
        raise
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are ordinary readable files
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException as error:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if no_space(error) and not isinstance(error, DiskFullError):
            raise disk_full_error(error, target) from error
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically and return the path."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
