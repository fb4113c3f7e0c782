"""SIGINT and SIGTERM as an exception, so that a run can say it was interrupted.

A Python program dies on SIGTERM without running any ``finally`` block, and turns SIGINT
into ``KeyboardInterrupt``. :func:`signals_as_interrupts` makes both raise
:class:`Interrupted` (a ``KeyboardInterrupt`` that remembers its signal) in the main
thread, so that code such as :class:`rh5opt.results.run_dir.RunDirectory` can write an
``"interrupted"`` summary before the process ends with the conventional status
``128 + signal number`` (130 for SIGINT, 143 for SIGTERM).

Only the ``rh5opt`` command installs these handlers (around the subcommand it runs);
rh5opt used as a library leaves the process's signal handling alone unless the caller
enters :func:`signals_as_interrupts` itself. The handlers that were installed before are
restored on exit, and a second signal of the same kind while the first is being handled
goes to that previous handler (a second Ctrl-C or SIGTERM ends the process at once, as
the user expects).

Python runs signal handlers between bytecodes of the main thread: a long call into C that
does not return to Python (one Ipopt solve, one compiler process) is interrupted only
when it returns.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

#: The signals turned into :class:`Interrupted`.
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal; ``exit_status`` is ``128 + signum``."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"interrupted by {self.signal_name}")

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def interruption_of(error: BaseException) -> tuple[str, int]:
    """``(signal name, exit status)`` of an interruption (a plain KeyboardInterrupt is SIGINT)."""
    if isinstance(error, Interrupted):
        return error.signal_name, error.exit_status
    return "SIGINT", 128 + signal.SIGINT


@contextlib.contextmanager
def signals_as_interrupts(signals=SIGNALS) -> Iterator[None]:
    """Within the block, the given signals raise :class:`Interrupted` in the main thread.

    Outside the main thread (where Python cannot install handlers) this does nothing.
    The previous handlers are restored when the block ends, however it ends.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in signals}
    raised: set[int] = set()

    def handler(signum: int, frame: FrameType | None) -> None:
        if signum in raised:  # the second one: hand it to the previous handler
            signal.signal(signum, previous[signum])
            signal.raise_signal(signum)
            return
        raised.add(signum)
        raise Interrupted(signum)

    for s in signals:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
