"""Drawing a report's figures on two CPUs: a forked child draws one share, the caller the rest.

Matplotlib draws with the GIL held, so threads do not help; a spawned process would spend
about a second importing. A fork is a copy of the caller with the solution, analysis and
matplotlib already loaded, so the figures are split over two processes at no start-up
cost (W2: 2.1 s instead of 4.3–4.7 s for the seven figures on this 2-CPU machine).

A fork is only used where it is safe and useful: on Linux, with two CPUs or more, and when
the caller runs no other thread (a fork copies only the forking thread; locks another held
would stay locked in the child). Otherwise, or with ``processes=1``, the figures are
drawn in the caller. The child takes the default actions of SIGINT and SIGTERM (it dies
quietly when the caller ends it), writes its files atomically like the caller and ends
with ``os._exit`` (no atexit handlers, no flushing of the caller's buffers); a child that
fails or is killed is reported once by a :class:`~rh5opt.plots.figure_io.PlotFallbackWarning`
naming the child's error (its last line, sent through a pipe; the whole traceback goes to
stderr) and its figures are drawn by the caller, so every file is written either way. The
child inherits the caller's warning filters: a warning the caller's filters make an error
(as the test configuration does with every fallback warning) fails the child, and so warns
in the caller. An interrupt of the caller ends the child too.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Sequence

from rh5opt.util.fallbacks import warn_once
from rh5opt.plots.figure_io import PlotFallbackWarning

#: The child's share of :data:`rh5opt.plots.FIGURE_NAMES` (three of the four joint figures:
#: one reused panel grid); measured to balance the caller's four on W2.
CHILD_SHARE = ("joint_positions", "joint_velocities", "joint_accelerations")
#: Signals whose default action the child takes (see :func:`draw_split`).
_RESET_SIGNALS = (signal.SIGINT, signal.SIGTERM)

def fork_usable() -> bool:
    """Whether :func:`draw_split` forks here (see the module docstring)."""
    return (sys.platform.startswith("linux") and hasattr(os, "fork")
            and (os.cpu_count() or 1) >= 2 and threading.active_count() == 1)


def draw_split(names: Sequence[str], draw: Callable[[Sequence[str]], None], *,
               processes: int | None = None, beside: Callable[[], None] | None = None) -> None:
    """``draw(share)`` for two shares of ``names`` in two processes (the child's share is
    :data:`CHILD_SHARE`), or ``draw(names)`` in this one (``processes=1``, or where
    :func:`fork_usable` is false with ``processes=None``).

    ``beside()``, if given, is other work of the caller's, run in the caller while the child
    draws (before the caller's own share), or before ``draw(names)`` where nothing forks."""
    child_share = [n for n in names if n in CHILD_SHARE]
    own_share = [n for n in names if n not in CHILD_SHARE]
    if processes not in (None, 1, 2):
        raise ValueError(f"processes must be 1 or 2, not {processes!r}")
    if processes == 1 or not child_share or not own_share or not fork_usable():
        if beside is not None:
            beside()
        draw(names)
        return
    sys.stdout.flush()
    sys.stderr.flush()
    read_end, write_end = os.pipe()
    # The child ends quietly on SIGINT and SIGTERM, through its own handler (the caller's,
    # such as rh5opt.util.interrupts', would make the caller's SIGTERM to it a traceback): it
    # raises SystemExit, so that a figure being written is unwound by atomic_output and no
    # temporary file is left (the default action would kill it mid-write). The signals are
    # blocked across the fork, so that none reaches the child before its handler is set.
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _RESET_SIGNALS)
    pid = -1
    try:
        pid = os.fork()
    finally:
        if pid != 0:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    if pid == 0:  # the child: draw its share, never return into the caller's code
        code = 1
        try:
            os.close(read_end)
            for signum in _RESET_SIGNALS:
                signal.signal(signum, _end_child)
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            draw(child_share)
            code = 0
        except BaseException as error:
            # An OSError (a full disk, a file size limit) is the caller's to report: it draws
            # the share again itself and meets the same error, which rh5opt's CLI states in
            # one line; a traceback here would stand beside that line. So is the caller's
            # SIGTERM/SIGINT (_end_child). Anything else is shown.
            if not isinstance(error, (OSError, SystemExit, KeyboardInterrupt)):
                traceback.print_exc()
            try:
                last = traceback.format_exception_only(type(error), error)[-1].strip()
                os.write(write_end, last.encode("utf-8", "replace")[:4000])
            except BaseException:
                pass
        finally:
            sys.stderr.flush()
            os._exit(code)
    os.close(write_end)
    reaped = False
    try:
        if beside is not None:
            beside()
        draw(own_share)
        _, status = os.waitpid(pid, 0)
        reaped = True
        error = _read_all(read_end)
    finally:
        os.close(read_end)
        if not reaped:  # the caller failed or was interrupted: the child's work is moot
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        reason = (f"the process drawing {', '.join(child_share)} failed "
                  f"(exit status {os.waitstatus_to_exitcode(status)}"
                  f"{': ' + error if error else ''})")
        warn_once(f"plots-fork:{reason}", f"rh5opt.plots: {reason}; the caller drew those figures "
                  "itself, taking about twice as long", PlotFallbackWarning, stacklevel=3)
        draw(child_share)


def _end_child(signum: int, frame) -> None:
    """The drawing child's SIGINT/SIGTERM handler: unwind (removing a half-written figure's
    temporary file) and end."""
    raise SystemExit(128 + signum)


def _read_all(fd: int) -> str:
    """What the child wrote to the pipe ``fd`` (its error, or nothing), once it has ended."""
    chunks = []
    while chunk := os.read(fd, 4096):
        chunks.append(chunk)
    return b"".join(chunks).decode("utf-8", "replace")
