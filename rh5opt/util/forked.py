"""Two pieces of work at once on two CPUs: a forked child does one, the caller the other.

Python work holds the GIL, so threads do not help; a spawned process would spend about a
second importing. A fork is a copy of the caller with everything already loaded, so two
pieces of a report (two shares of the figures; the figures and the 1 kHz trajectory) run on
two CPUs at no start-up cost — and a module only one piece needs is imported in that
process alone (``rh5opt solve``: scipy's interpolators, 0.5 s, in the child writing the
1 kHz file while the caller imports matplotlib for the figures).

A fork is only used where it is safe and useful (:func:`fork_usable`): on Linux, with two
CPUs or more, and when the caller runs no other thread (a fork copies only the forking
thread; locks another held would stay locked in the child). Otherwise, or with
``processes=1``, both pieces run in the caller, the child's first. The child takes the
default actions of SIGINT and SIGTERM through its own handler (it ends quietly when the
caller ends it), writes its files atomically like the caller and ends with ``os._exit`` (no
atexit handlers, no flushing of the caller's buffers). What the child's work returns comes
back pickled through a pipe. A child that fails or is killed is reported once, by a warning
naming the child's error (its last line; the whole traceback goes to stderr), and its work
is done again by the caller, so every result is produced either way. The child inherits the
caller's warning filters: a warning the caller's filters make an error (as the test
configuration does with every fallback warning) fails the child, and so warns in the caller.
An interrupt of the caller ends the child too.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from typing import TypeVar

from rh5opt.util.atomic import remove_temporaries_being_written
from rh5opt.util.fallbacks import FallbackWarning, warn_once

T = TypeVar("T")

#: Signals whose default action the child takes (see :func:`run_beside`).
_RESET_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: The first byte of the child's message: its work's pickled result follows, or its error.
_DONE, _FAILED = b"+", b"-"


class ForkFallbackWarning(FallbackWarning, UserWarning):
    """A forked child's work failed and was done again in the caller (about twice as long)."""


def fork_usable() -> bool:
    """Whether :func:`run_beside` forks here (see the module docstring)."""
    return (sys.platform.startswith("linux") and hasattr(os, "fork")
            and (os.cpu_count() or 1) >= 2 and threading.active_count() == 1)


def run_beside(child_work: Callable[[], T], own_work: Callable[[], None], *, what: str,
               redo: str, warning: type[Warning] = ForkFallbackWarning,
               processes: int | None = None) -> T:
    """``child_work()`` in a forked child while ``own_work()`` runs in the caller; return what
    ``child_work`` returned (it must pickle).

    Both run in the caller (``child_work`` first) with ``processes=1`` or where
    :func:`fork_usable` is false. ``what`` names the child in a failure's warning (``"the
    process drawing joint_positions"``: "<what> failed (exit status 1: <error>)"), ``redo``
    says what the caller did instead and what it cost; ``warning`` is its category."""
    if processes not in (None, 1, 2):
        raise ValueError(f"processes must be 1 or 2, not {processes!r}")
    if processes == 1 or not fork_usable():
        result = child_work()
        own_work()
        return result
    sys.stdout.flush()
    sys.stderr.flush()
    read_end, write_end = os.pipe()
    # The child ends quietly on SIGINT and SIGTERM, through its own handler (the caller's,
    # such as rh5opt.util.interrupts', would make the caller's SIGTERM to it a traceback): it
    # raises SystemExit, so that a file being written is unwound by atomic_output and no
    # temporary file is left (the default action would kill it mid-write). The signals are
    # blocked across the fork, so that none reaches the child before its handler is set.
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _RESET_SIGNALS)
    pid = -1
    try:
        pid = os.fork()
    finally:
        if pid != 0:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    if pid == 0:  # the child: do its work, never return into the caller's code
        _child(child_work, read_end, write_end, mask)
    os.close(write_end)
    reaped = False
    try:
        own_work()
        message = _read_all(read_end)  # until the child closes its end: it has ended
        _, status = os.waitpid(pid, 0)
        reaped = True
    finally:
        os.close(read_end)
        if not reaped:  # the caller failed or was interrupted: the child's work is moot
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    if code == 0 and message[:1] == _DONE:
        return pickle.loads(message[1:])
    error = message[1:].decode("utf-8", "replace") if message[:1] == _FAILED else ""
    reason = f"{what} failed (exit status {code}{': ' + error if error else ''})"
    warn_once(f"fork:{reason}", f"{reason}; {redo}", warning, stacklevel=3)
    return child_work()


def _child(work: Callable[[], object], read_end: int, write_end: int, mask) -> None:
    """The forked child of :func:`run_beside`: ``work()``, its result or error to the pipe,
    ``os._exit``."""
    code = 1
    try:
        os.close(read_end)
        for signum in _RESET_SIGNALS:
            signal.signal(signum, _end_child)
        sys.unraisablehook = _ended_in_a_finalizer
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        _write_all(write_end, _DONE + pickle.dumps(work()))
        code = 0
    except BaseException as error:
        # An OSError (a full disk, a file size limit) is the caller's to report: it does the
        # work again itself and meets the same error, which rh5opt's CLI states in one line;
        # a traceback here would stand beside that line. So is the caller's SIGTERM/SIGINT
        # (_end_child). Anything else is shown.
        if not isinstance(error, (OSError, SystemExit, KeyboardInterrupt)):
            traceback.print_exc()
        try:
            last = traceback.format_exception_only(type(error), error)[-1].strip()
            _write_all(write_end, _FAILED + last.encode("utf-8", "replace")[:4000])
        except BaseException:
            pass
    finally:
        sys.stderr.flush()
        os._exit(code)


def _end_child(signum: int, frame) -> None:
    """The child's SIGINT/SIGTERM handler: unwind (removing a half-written file's temporary
    file) and end."""
    raise SystemExit(128 + signum)


def _ended_in_a_finalizer(unraisable) -> None:
    """The child's ``sys.unraisablehook``. A signal whose handler runs inside a finalizer (a
    ``__del__``, a weakref callback: matplotlib runs many while drawing) raises there, where
    Python prints the exception as "Exception ignored in ..." with a traceback and goes on:
    the child would keep working after the caller ended it, and its stderr would carry a
    traceback beside the caller's one-line error (seen once in CI, a figure being drawn when
    the 1 kHz file hit the file size limit). So the child ends at once here, removing the
    temporaries of the files it was writing (no ``finally`` runs after ``os._exit``). Any
    other unraisable exception is shown as Python shows it."""
    if isinstance(unraisable.exc_value, SystemExit):
        remove_temporaries_being_written()
        sys.stderr.flush()
        os._exit(unraisable.exc_value.code if isinstance(unraisable.exc_value.code, int) else 1)
    sys.__unraisablehook__(unraisable)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _read_all(fd: int) -> bytes:
    """What the child wrote to the pipe ``fd``, once it has closed it (ended)."""
    chunks = []
    while chunk := os.read(fd, 65536):
        chunks.append(chunk)
    return b"".join(chunks)
