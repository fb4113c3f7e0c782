"""Stand-in point functions for the study backends' tests (imported by spawned workers)."""

from __future__ import annotations

import os
import signal


def echo_or_die(task: dict) -> dict:
    """Return the task's id, or kill this worker process when the task says so."""
    if task.get("die"):
        os.kill(os.getpid(), signal.SIGKILL)
    return {"id": task["id"], "pid": os.getpid()}
