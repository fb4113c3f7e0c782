"""Atomic file output: a reader never sees a half-written file.

Every output file of rh5opt is first written to a temporary file in the destination's own
directory (so that the final rename stays on one file system) and then moved into place
with :func:`os.replace`, which is atomic on POSIX and Windows. If writing fails, the
temporary file is removed and the previous file, if any, is left untouched.

A write that fails because the disk is full (``ENOSPC``), the user's quota is used up
(``EDQUOT``) or the file size limit (``ulimit -f``, ``EFBIG``) is hit raises
:class:`rh5opt.util.errors.DiskFullError`, an ``OSError`` whose message names the file (the bare
``OSError`` names nothing). A process killed while writing (``kill -9``, power loss) leaves only its
temporary file, named ``.<name>.<random>.tmp<suffix>`` (:func:`temporary_target`
recognises them), never a truncated file under the final name; whoever next writes into
the folder may delete such leftovers (:mod:`rh5opt.results.run_dir` does, under its lock).

The temporaries being written are listed (:func:`remove_temporaries_being_written`), for a
process that must end at once without unwinding: a forked child whose SIGTERM arrives inside
a finalizer, where Python ignores the exception that would have unwound the ``with`` block
(:mod:`rh5opt.util.forked`).
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

from rh5opt.util.errors import DiskFullError, disk_full_error, no_space

_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]+\.tmp(\.[^.]*)?$")
#: The temporaries of the :func:`atomic_output` blocks open in this process.
_BEING_WRITTEN: set[Path] = set()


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
    _BEING_WRITTEN.add(tmp)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException as error:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if no_space(error) and not isinstance(error, DiskFullError):
            raise disk_full_error(error, target) from error
        raise
    finally:
        _BEING_WRITTEN.discard(tmp)


def remove_temporaries_being_written() -> None:
    """Delete the temporary files of this process's open :func:`atomic_output` blocks (for a
    process about to end with ``os._exit``, which runs no ``finally``)."""
    for tmp in list(_BEING_WRITTEN):
        with contextlib.suppress(OSError):
            tmp.unlink()
        _BEING_WRITTEN.discard(tmp)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically and return the path."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
