"""Where a study's points run: a local process pool, or a Dask ``distributed`` cluster.

A backend takes the points' tasks (plain dicts, see :mod:`rh5opt.study.worker`) and yields
each result as soon as it is finished, in whatever order; :meth:`close` stops everything
still running (an interrupted study keeps what was yielded: the runner writes each result
at once).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Iterator, Sequence
from typing import Any

from rh5opt.study.worker import check_worker, solve_point

#: Seconds to wait for a Dask scheduler to answer before giving up.
CONNECT_TIMEOUT_S = 10.0


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group: the parent decides (it terminates the pool),
    # the workers must not die half-way with a traceback each.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalBackend:
    """``workers`` processes of this machine (started fresh: the ``spawn`` method, so that
    no state of the parent, such as loaded libraries or threads, is inherited)."""

    def __init__(self, workers: int | None = None):
        workers = default_workers() if workers is None else workers
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"--workers must be a positive integer, not {workers!r}")
        self.workers = workers
        self._pool = None

    def describe(self) -> str:
        return f"{self.workers} local worker{'s' * (self.workers != 1)}"

    def run(self, tasks: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        if not tasks:
            return
        context = multiprocessing.get_context("spawn")
        self._pool = context.Pool(min(self.workers, len(tasks)), initializer=_ignore_sigint)
        try:
            yield from self._pool.imap_unordered(solve_point, tasks, chunksize=1)
            self._pool.close()
            self._pool.join()
        finally:
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


class DaskBackend:
    """The workers of the Dask ``distributed`` scheduler at ``address``.

    Connecting and checking that the workers can import rh5opt happen in the constructor,
    so that an unreachable scheduler is reported before anything else is done. Workers need
    rh5opt installed; workers on other machines compile the knot functions into their own
    cache on first use (the workers of one machine share it and wait for one another).
    """

    def __init__(self, address: str, *, timeout: float = CONNECT_TIMEOUT_S):
        try:
            from distributed import Client
        except ImportError:
            raise ValueError("--scheduler needs Dask distributed: pip install 'rh5opt[study]'") \
                from None
        self.address = address
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as error:
            raise ValueError(f"cannot reach the Dask scheduler at {address!r} within "
                             f"{timeout:g} s ({type(error).__name__}: {error}); start one with "
                             "`dask scheduler` (and workers with `dask worker ADDRESS`) or run "
                             "without --scheduler on the local pool") from None
        self._futures: list = []

    def describe(self) -> str:
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"the Dask scheduler at {self.address} ({n} worker{'s' * (n != 1)} now)"

    def check_workers(self) -> None:
        """Raise if a connected worker cannot import rh5opt."""
        if not self.client.scheduler_info().get("workers"):
            return  # none yet: tasks wait for workers to join
        try:
            self.client.run(check_worker)
        except Exception as error:  # noqa: BLE001 - any failure means the workers cannot run points
            raise ValueError(f"the workers of the Dask scheduler at {self.address!r} cannot run "
                             f"rh5opt ({type(error).__name__}: {error}); install rh5opt in the "
                             "workers' environment") from None

    def run(self, tasks: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        from distributed import as_completed

        # Larger points first (the order given): priority falls with the position.
        self._futures = [self.client.submit(solve_point, task, pure=False,
                                            key=f"rh5opt-study-{task['id']}-{os.getpid()}-{i}",
                                            priority=len(tasks) - i)
                         for i, task in enumerate(tasks)]
        by_key = {f.key: task for f, task in zip(self._futures, tasks, strict=True)}
        try:
            for future in as_completed(self._futures):
                try:
                    yield future.result()
                except Exception as error:  # noqa: BLE001 - a lost worker, a failed transfer
                    yield {"id": by_key[future.key]["id"], "worker": None,
                           "error": f"{type(error).__name__} on the cluster: {error}"}
                future.release()
        finally:
            self.close()

    def close(self) -> None:
        if self._futures:
            self.client.cancel(self._futures)
            self._futures = []

    def shutdown(self) -> None:
        self.close()
        self.client.close()
