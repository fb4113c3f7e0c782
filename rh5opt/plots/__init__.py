"""Figures of a solved motion, one figure per file, each as PNG and PDF.

:func:`write_figures` draws them all from a solution and its analysis: task space,
joint positions, velocities, accelerations, torques (with limits), contact wrenches and
the stability top view. Every time series shades the contact phases and marks the
impacts; every title of a solve that did not converge says so (:mod:`rh5opt.plots.phases`).
"""

from __future__ import annotations

import os
import signal
import traceback
from pathlib import Path

import pinocchio as pin

from rh5opt.analysis import Analysis
from rh5opt.analysis.kinematics import split_states
from rh5opt.plots.figure_io import FORMATS, save_figure
from rh5opt.plots.timeseries import contact_wrench_figure, joint_figures, task_space_figure
from rh5opt.plots.topview import stability_top_view
from rh5opt.solution import Solution

#: The figures written by write_figures, in order (file names without extension).
FIGURE_NAMES = (
    "task_space",
    "joint_positions",
    "joint_velocities",
    "joint_accelerations",
    "joint_torques",
    "contact_wrenches",
    "stability_top_view",
)

__all__ = ["FIGURE_NAMES", "FORMATS", "write_figures"]


#: The figures one call of joint_figures makes.
_JOINT_FIGURES = ("joint_positions", "joint_velocities", "joint_accelerations", "joint_torques")
#: The figures a forked child draws when write_figures uses two processes: three joint grids,
#: half of the work on W2 (measured: making the four grids 0.8 s, writing each 0.7-1.0 s,
#: the task-space, wrench and top-view figures 0.6, 0.8, 0.5 s).
_CHILD_FIGURES = ("joint_positions", "joint_velocities", "joint_accelerations")


def write_figures(
    solution: Solution, model: pin.Model, analysis: Analysis, out_dir: str | os.PathLike[str],
    workers: int | None = None,
) -> list[Path]:
    """Draw every figure of :data:`FIGURE_NAMES` into ``out_dir``; return the files written.

    ``workers``: 1 (the default) draws them all here; 2 draws three joint grids in a forked
    child meanwhile (POSIX only; the work split in halves). Measured on W2 on the shared
    2-core development machine (load ~2 from other jobs): one process 5.8-5.9 s wall; two
    7.7-8.4 s wall, 4.0 + 3.9 s CPU (the grids are made in both, and the two vCPUs were not
    free); under a load of ~6 two processes took 20 s against 31 s, by taking more of the
    machine. So the default stays one process. A child that fails raises RuntimeError here
    with its traceback; an interruption here ends the child too.
    """
    if workers is None:
        workers = 1
    if workers not in (1, 2):
        raise ValueError(f"workers must be 1 or 2, not {workers}")
    if workers == 2 and not hasattr(os, "fork"):
        raise ValueError("workers=2 needs os.fork (POSIX)")
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    if workers == 1:
        _draw(FIGURE_NAMES, solution, model, analysis, out_dir)
    else:
        child = _fork_drawing(_CHILD_FIGURES, solution, model, analysis, out_dir)
        try:
            _draw([n for n in FIGURE_NAMES if n not in _CHILD_FIGURES], solution, model,
                  analysis, out_dir)
            child.wait()
        except BaseException:  # failed or interrupted (SIGINT/SIGTERM): no orphan drawing on
            child.stop()
            raise
    return [Path(out_dir) / f"{name}.{fmt}" for name in FIGURE_NAMES for fmt in FORMATS]


def _draw(names, solution: Solution, model: pin.Model, analysis: Analysis, out_dir) -> None:
    names = set(names)
    soles = analysis.kinematics.soles
    figures = {}
    if "task_space" in names:
        figures["task_space"] = task_space_figure(solution, analysis.kinematics, analysis.tracking)
    if names & set(_JOINT_FIGURES):
        qs, vs = split_states(model, solution.xs)
        figures.update(joint_figures(solution, qs, vs, analysis.joint_limits, soles))
    if "contact_wrenches" in names:
        figures["contact_wrenches"] = contact_wrench_figure(solution, soles)
    if "stability_top_view" in names:
        figures["stability_top_view"] = stability_top_view(solution, analysis.kinematics,
                                                           analysis.stability)
    for name in FIGURE_NAMES:
        if name in names:
            save_figure(figures[name], out_dir, name)


class _Child:
    """A forked process drawing some figures; its stderr comes back through a pipe."""

    def __init__(self, pid: int, stderr_fd: int, names) -> None:
        self.pid, self.stderr_fd, self.names = pid, stderr_fd, tuple(names)
        self.done = False  # reaped and its pipe closed

    def _read(self) -> str:
        chunks = []
        while chunk := os.read(self.stderr_fd, 65536):
            chunks.append(chunk)
        return b"".join(chunks).decode(errors="replace")

    def wait(self) -> None:
        text = self._read()
        _, status = os.waitpid(self.pid, 0)
        self.done = True
        os.close(self.stderr_fd)
        if os.waitstatus_to_exitcode(status) != 0:
            raise RuntimeError(f"drawing the figures {', '.join(self.names)} failed in a child "
                               f"process (exit status {os.waitstatus_to_exitcode(status)}):\n"
                               f"{text.strip()[-2000:]}")

    def stop(self) -> None:
        if self.done:
            return
        try:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
        self.done = True
        os.close(self.stderr_fd)


def _fork_drawing(names, solution, model, analysis, out_dir) -> _Child:
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: draw, report failures on the pipe, never return
        code = 1
        try:
            os.close(read_fd)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            _draw(names, solution, model, analysis, out_dir)
            code = 0
        except BaseException:
            os.write(write_fd, traceback.format_exc().encode())
        finally:
            os._exit(code)
    os.close(write_fd)
    return _Child(pid, read_fd, names)
