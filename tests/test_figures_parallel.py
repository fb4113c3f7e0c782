"""write_figures in two processes (a forked child draws three joint grids; an option, not
the default): the same files as in one, byte for byte where the format is deterministic (PNG), and a child's failure is an
error here with its traceback, not a missing figure."""

from __future__ import annotations

import os

import pytest

import rh5opt.plots as plots
from rh5opt.analysis import analyze
from rh5opt.viz.result import load_result

from .viz_support import short_result


@pytest.fixture(scope="module")
def solved():
    loaded = load_result(short_result())
    return loaded.solution, loaded.robot, analyze(loaded.solution, loaded.robot)


def test_two_processes_write_the_same_figures(solved, tmp_path):
    solution, robot, analysis = solved
    one = plots.write_figures(solution, robot.model, analysis, tmp_path / "one", workers=1)
    two = plots.write_figures(solution, robot.model, analysis, tmp_path / "two", workers=2)
    assert [p.name for p in one] == [p.name for p in two] == \
        [f"{n}.{f}" for n in plots.FIGURE_NAMES for f in plots.FORMATS]
    for a, b in zip(one, two):
        assert b.is_file() and b.stat().st_size > 0
        if a.suffix == ".png":
            assert a.read_bytes() == b.read_bytes(), a.name


def test_a_failing_child_is_an_error_with_its_traceback(solved, tmp_path, monkeypatch):
    solution, robot, analysis = solved
    parent, real = os.getpid(), plots.joint_figures

    def broken_in_the_child(*args, **kwargs):
        if os.getpid() != parent:
            raise ValueError("planted failure in the joint grids")
        return real(*args, **kwargs)

    monkeypatch.setattr(plots, "joint_figures", broken_in_the_child)
    with pytest.raises(RuntimeError, match="joint_positions.*failed in a child process") as err:
        plots.write_figures(solution, robot.model, analysis, tmp_path, workers=2)
    assert "planted failure in the joint grids" in str(err.value)
    with pytest.raises(ValueError, match="workers"):
        plots.write_figures(solution, robot.model, analysis, tmp_path, workers=3)
