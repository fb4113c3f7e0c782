"""``python -m rh5opt.codegen.background``: build optimized libraries behind a fast tier.

Started by :func:`rh5opt.codegen.build.start_background_builds`, which writes the work to
this process's standard input as JSON: ``{"jobs": [...]}``, each job naming its cache entry
(``name``, ``key``, ``directory``), the C ``code``, the compiler (``command``, ``identity``),
the ``flags``, the function's ``signature`` and the sidecar's build fields (``metadata``).

The process lowers its priority and its session's (``nice`` 19, :func:`lower_priority`: a
foreground solve or compile on the same cores keeps them) and builds one entry at a time with
:func:`rh5opt.codegen.cache.build_library`: under the entry's lock (so it waits for, or is
waited for by, any other builder of it, and skips an entry someone completed meanwhile),
compiled (by :func:`rh5opt.codegen.build.compile_code`: from :mod:`rh5opt.codegen.fastc`'s
rewrite of the code, as the foreground builds) into a temporary file moved into place, the
sidecar written last. Killed at any
point, it leaves no half library (see :mod:`rh5opt.codegen.cache`). One line per entry goes
to standard output (the cache's ``background.log``); the exit status is 1 if any build
failed, else 0. A job with a ``twin_key`` (a caller-keyed library) is also entered under
its C code's key, as the foreground does after compiling under a caller key.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from rh5opt.codegen.build import compile_code, link_library
from rh5opt.codegen.cache import CacheEntry, build_library
from rh5opt.codegen.compiler import Compiler


def run(jobs: list[dict]) -> int:
    """Build every job (see the module docstring); 0 if all are built or were already."""
    failed = 0
    for job in jobs:
        entry = CacheEntry(name=job["name"], key=job["key"], directory=Path(job["directory"]))
        compiler = Compiler(command=tuple(job["command"]), identity=job["identity"])
        flags = tuple(job["flags"])
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
        # the build's own fields: build_library reads them after the build, which adds
        # whether it compiled fastc's rewrite of the code
        metadata = dict(job["metadata"])

        def build(src: Path, out: Path, code: str = job["code"], flags=flags,
                  compiler=compiler, metadata=metadata) -> None:
            metadata["fastc"] = compile_code(compiler, src, out, flags, code)

        try:
            seconds = build_library(entry, source=job["code"], build=build,
                                    signature=job["signature"], metadata=metadata)
        except Exception as exc:  # one failed entry does not stop the others
            failed += 1
            print(f"{stamp} pid {os.getpid()}: {entry.stem} ({' '.join(flags)}) failed: {exc}",
                  flush=True)
            continue
        what = "was built already" if seconds is None else f"built in {seconds:.1f} s"
        if job.get("twin_key"):
            # also under its code's key, where a later caller key of the same code finds it
            twin = CacheEntry(name=job["name"], key=job["twin_key"], directory=entry.directory)
            with twin.locked():
                if twin.problem(job["signature"]) is not None:
                    link_library(entry, twin, {"user_key": None})
        print(f"{stamp} pid {os.getpid()}: {entry.stem} ({' '.join(flags)}) {what}", flush=True)
    return 1 if failed else 0


#: Linux's nice value of the calling process's autogroup (see :func:`lower_priority`).
AUTOGROUP = Path("/proc/self/autogroup")


def lower_priority() -> None:
    """``nice`` 19 for this process and, where the kernel groups processes by session
    (Linux's autogroup scheduling, on by default in most distributions), for its session's
    group too.

    Why both: this process is started in a session of its own (so that a Ctrl-C at the
    terminal does not stop it), and under autogroup scheduling a process's nice value only
    weighs it against the processes of its own session: between sessions the CPU is shared
    equally, so a niced compiler in its own session took a whole core of two from the
    foreground solve, test or figures that started it (measured: the hard jump's test took
    161 s instead of 47 s at the same tree while the background builds of earlier runs
    compiled, four of them at once). Writing 19 to
    ``/proc/self/autogroup`` gives the group the weight of a nice-19 process (an
    unprivileged process may lower its group's priority); where the file is missing (no
    autogroup, not Linux) the process's own nice value is what counts."""
    try:
        os.nice(19)
    except (AttributeError, OSError):  # pragma: no cover - no nice on this platform
        pass
    try:
        AUTOGROUP.write_text("19")
    except OSError:
        pass


def main() -> int:
    lower_priority()
    return run(json.loads(sys.stdin.read())["jobs"])


if __name__ == "__main__":
    sys.exit(main())
