"""Progress of a study on stderr: one line per finished point, with the ETA.

Written here rather than taken from ``tqdm``: rh5opt does not depend on it (the local pool
must work without extras), and a study's log wants one self-contained line per finished
point (which point, its status and cells, how many are left, when the rest will be done),
which reads the same in a terminal, a CI log or a file — where a redrawn bar does not. On a
terminal, a status line below the log also ticks while points run (points take seconds to
minutes).
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO


def format_duration(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Counts finished points of ``total``; the ETA is the mean time per point so far
    (with parallel workers: wall time / finished) times the points left."""

    def __init__(self, total: int, *, stream: TextIO | None = None, enabled: bool = True,
                 tick: float = 1.0):
        self.total = total
        self.done = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.start = time.perf_counter()
        self._live = enabled and getattr(self.stream, "isatty", lambda: False)()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tick = tick

    def eta(self) -> float | None:
        if not self.done:
            return None
        elapsed = time.perf_counter() - self.start
        return elapsed / self.done * (self.total - self.done)

    def _status(self) -> str:
        elapsed = time.perf_counter() - self.start
        eta = self.eta()
        percent = 100 * self.done // max(self.total, 1)
        left = "ETA " + (format_duration(eta) if eta is not None else "?")
        return f"[{self.done:>{len(str(self.total))}}/{self.total}] {percent:3d}%  " \
               f"elapsed {format_duration(elapsed)}, {left}"

    def __enter__(self) -> Progress:
        if self._live and self.total:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self._tick):
            with self._lock:
                self.stream.write("\r\033[K" + self._status())
                self.stream.flush()

    def point(self, text: str) -> None:
        """One point finished: log ``text`` with the counts and the ETA."""
        with self._lock:
            self.done += 1
            if not self.enabled:
                return
            prefix = "\r\033[K" if self._live else ""
            self.stream.write(f"{prefix}{self._status()}  {text}\n")
            self.stream.flush()

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._live:
            with self._lock:
                self.stream.write("\r\033[K")
                self.stream.flush()
