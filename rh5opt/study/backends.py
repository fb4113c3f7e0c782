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
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import wait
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


def _serve(conn, function: Callable[[dict], dict]) -> None:
    """A worker process: run ``function`` on each task received until told to stop."""
    # Ctrl-C reaches the whole process group: the parent decides (it stops the workers),
    # the workers must not die half-way with a traceback each.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return            # the parent is gone
        if task is None:
            return
        try:
            conn.send(function(task))
        except (BrokenPipeError, OSError):
            return            # the parent is gone


def _death(process, task: dict) -> dict[str, Any]:
    process.join(5)
    code = process.exitcode
    how = f"exit code {code}"
    if code is not None and code < 0:
        how = f"killed by {signal.Signals(-code).name}"
    return {"id": task["id"], "worker": f"local:{process.pid}",
            "error": f"the worker process died ({how}) while solving this point"}


class LocalBackend:
    """``workers`` processes of this machine, each solving one point at a time.

    Written on ``multiprocessing.Process`` and pipes rather than a ready-made pool:
    ``multiprocessing.Pool`` waits forever for the task of a worker that died (a crash in
    native code, the OOM killer), and ``concurrent.futures.ProcessPoolExecutor`` fails every
    pending task when one worker dies. Here the point whose worker died is recorded as an
    error, a new worker takes its place, and the other points go on. Workers are started
    fresh (``spawn``), so that nothing of the parent (loaded libraries, threads) is inherited.
    """

    def __init__(self, workers: int | None = None, *,
                 function: Callable[[dict], dict] = solve_point):
        workers = default_workers() if workers is None else workers
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"--workers must be a positive integer, not {workers!r}")
        self.workers = workers
        self.function = function
        self._processes: list = []

    def describe(self) -> str:
        return f"{self.workers} local worker{'s' * (self.workers != 1)}"

    def _start(self, context):
        parent, child = context.Pipe()
        # not a daemon: a worker may start processes of its own (e.g. a parallel compile)
        process = context.Process(target=_serve, args=(child, self.function))
        process.start()
        child.close()     # the parent's copy: a worker's death then reads as EOF
        self._processes.append(process)
        return process, parent

    def run(self, tasks: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        context = multiprocessing.get_context("spawn")
        pending = deque(tasks)
        idle = [self._start(context) for _ in range(min(self.workers, len(pending)))]
        busy: dict[Any, tuple[Any, dict]] = {}     # connection → (process, task)
        try:
            while pending or busy:
                while idle and pending:
                    process, conn = idle.pop()
                    task = pending.popleft()
                    conn.send(task)
                    busy[conn] = (process, task)
                for conn in wait(list(busy)):
                    process, task = busy.pop(conn)
                    try:
                        result = conn.recv()
                    except (EOFError, OSError):
                        result = _death(process, task)
                        conn.close()
                        if pending:
                            idle.append(self._start(context))
                    else:
                        idle.append((process, conn))
                    yield result
            for process, conn in idle:
                conn.send(None)
            for process in self._processes:
                process.join(5)
        finally:
            self.close()

    def close(self) -> None:
        """Stop every worker at once (what is running is lost; what was yielded is not)."""
        for process in self._processes:
            if process.is_alive():
                process.kill()
        for process in self._processes:
            process.join()
        self._processes = []


class DaskBackend:
    """The workers of the Dask ``distributed`` scheduler at ``address``.

    Connecting and checking that the workers can import rh5opt happen in the constructor,
    so that an unreachable scheduler is reported before anything else is done. Workers need
    rh5opt installed; workers on other machines compile the knot functions into their own
    cache on first use (the workers of one machine share it and wait for one another).
    """

    def __init__(self, address: str, *, timeout: float = CONNECT_TIMEOUT_S,
                 function: Callable[[dict], dict] = solve_point):
        self.function = function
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
        self._futures = [self.client.submit(self.function, task, pure=False,
                                            key=f"rh5opt-study-{task['id']}-{os.getpid()}-{i}",
                                            priority=len(tasks) - i)
                         for i, task in enumerate(tasks)]
        by_key = {f.key: task for f, task in zip(self._futures, tasks, strict=True)}
        try:
            for future in as_completed(self._futures, loop=self.client.loop):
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
