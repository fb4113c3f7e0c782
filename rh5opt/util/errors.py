"""Clear error messages for bad names given by a user, and for a disk without room.

Every place in rh5opt that looks a user-given name up (robot, variant, joint, frame,
case, cost term, ...) raises the ValueError built here, so that all such messages read
alike: they name the bad value, suggest the closest valid ones, and list the valid
values when there are few enough to read.

Every write that fails for lack of room (the output files, the compile cache, a compiler's
output) raises :class:`DiskFullError`, built by :func:`disk_full_error`: one message naming
the file, whoever wrote it.
"""

from __future__ import annotations

import difflib
import errno
import os
from collections.abc import Iterable

#: Above this many valid values the message lists only a first few of them.
MAX_LISTED = 30
_SHOWN_WHEN_TOO_MANY = 10


def close_matches(name: str, valid: Iterable[str], n: int = 3, cutoff: float = 0.6) -> list[str]:
    """Return up to ``n`` valid names closest to ``name``, best first.

    Matching ignores case (so ``"RH5"`` suggests ``"rh5"``) but returns the valid names
    spelled as they are.
    """
    by_lower: dict[str, str] = {}
    for v in valid:
        by_lower.setdefault(str(v).lower(), str(v))
    hits = difflib.get_close_matches(str(name).lower(), list(by_lower), n=n, cutoff=cutoff)
    return [by_lower[h] for h in hits]


def unknown_name_error(
    kind: str,
    name: object,
    valid: Iterable[str],
    *,
    context: str | None = None,
    max_listed: int = MAX_LISTED,
) -> ValueError:
    """Build (not raise) the ValueError for an unknown ``name`` of the given ``kind``.

    ``kind`` is a singular noun such as ``"joint"`` or ``"robot"``; ``context`` optionally
    says where the name was looked up (``"robot 'rh5'"``). Example message::

        unknown variant 'jmp' of robot 'rh5'; did you mean 'jump'? Valid variant names
        (3): 'fixed-arms', 'jump', 'full'.

    Valid values are listed in the order given (put the most useful first).
    """
    valid_list = list(dict.fromkeys(str(v) for v in valid))  # unique, in the given order
    where = f" of {context}" if context else ""
    message = f"unknown {kind} {str(name)!r}{where}"
    suggestions = close_matches(str(name), valid_list)
    if suggestions:
        message += "; did you mean " + " or ".join(repr(s) for s in suggestions) + "?"
    else:
        message += "."
    if not valid_list:
        message += f" There is no valid {kind}."
    elif len(valid_list) <= max_listed:
        listed = ", ".join(repr(v) for v in valid_list)
        message += f" Valid {kind} names ({len(valid_list)}): {listed}."
    else:
        shown = ", ".join(repr(v) for v in valid_list[:_SHOWN_WHEN_TOO_MANY])
        message += f" There are {len(valid_list)} valid {kind} names: {shown}, ..."
    return ValueError(message)


#: The ``errno`` values that mean "no room for this file": disk full, quota exceeded,
#: file size limit.
NO_SPACE_ERRNOS = frozenset(
    code for code in (errno.ENOSPC, getattr(errno, "EDQUOT", None), errno.EFBIG) if code is not None
)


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
