"""Saving figures fast must not change them: save_figure's PNG has exactly the pixels of a
plain ``savefig`` of the same figure (constrained layout included), its PDF is a PDF, the
figure keeps its layout engine; a joint grid reused for another quantity draws exactly what
a fresh one draws; the garbage collector is paused only inside the block."""

from __future__ import annotations

import gc
import threading
import warnings
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from PIL import Image

from rh5opt.analysis import analyze
from rh5opt.analysis.kinematics import split_states
from rh5opt.plots import FIGURE_NAMES, iter_figures, make_figures
from rh5opt.plots.figure_io import PNG_DPI, gc_paused, new_figure, save_figure
from rh5opt.plots.joints import JointGrid, joint_series
from rh5opt.plots.png import PngEncoding, encode_png, write_png
from rh5opt.report import load_result

from .viz_support import short_result


@pytest.fixture(scope="module")
def solved():
    loaded = load_result(short_result())
    return loaded.solution, loaded.robot, analyze(loaded.solution, loaded.robot)


def _constrained_figure(*_):
    figure = new_figure(4.0, 3.0)  # constrained layout, as the simulation and study figures use
    axes = figure.subplots(2, 1, sharex=True)
    for ax, label in zip(axes, ("force (N)", "torque (N·m)"), strict=True):
        ax.plot([0.0, 1.0, 2.0], [-1200.0, 30.0, 800.0], label=label)
        ax.set_ylabel(label)
        ax.legend()
    axes[1].set_xlabel("time (s)")
    figure.suptitle("a constrained figure")
    return figure


@pytest.mark.parametrize("name", ["task_space", "joint_torques", "constrained"])
def test_save_figure_writes_what_savefig_draws(solved, tmp_path: Path, name: str) -> None:
    solution, robot, analysis = solved
    if name == "constrained":
        reference, saved = _constrained_figure(), _constrained_figure()
    else:
        reference, saved = (make_figures(solution, robot.model, analysis, [name])[name] for _ in range(2))
    reference.savefig(tmp_path / "reference.png", dpi=PNG_DPI)
    engine = saved.get_layout_engine()
    assert (engine is None) == (name != "constrained")
    png, pdf = save_figure(saved, tmp_path, name)
    assert (png.name, pdf.name) == (f"{name}.png", f"{name}.pdf")
    expected = np.asarray(Image.open(tmp_path / "reference.png"))
    written = Image.open(png)
    assert written.mode == "RGB" and written.info["dpi"] == pytest.approx((PNG_DPI, PNG_DPI), abs=0.05)  # pixels per metre
    assert np.array_equal(np.asarray(written.convert("RGBA")), expected)
    assert pdf.read_bytes().startswith(b"%PDF-") and pdf.stat().st_size > 5_000
    assert saved.get_layout_engine() is engine
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["reference.png", png.name, pdf.name])


@pytest.mark.parametrize("opaque", [True, False])
def test_png_encoder_round_trips_pixels(tmp_path: Path, opaque: bool) -> None:
    rng = np.random.default_rng(7)
    rgba = rng.integers(0, 256, size=(37, 53, 4), dtype=np.uint8)
    rgba[5:20, 10:40] = (255, 255, 255, 255)  # a flat area, as figures have
    if opaque:
        rgba[..., 3] = 255
    write_png(tmp_path / "x.png", rgba, 150)
    image = Image.open(tmp_path / "x.png")
    assert image.mode == ("RGB" if opaque else "RGBA")
    assert np.array_equal(np.asarray(image.convert("RGBA")), rgba)
    with pytest.raises(ValueError, match="uint8 pixels"):
        encode_png(rgba[..., :3], 150)
    assert PngEncoding(rgba, 150).result() == (tmp_path / "x.png").read_bytes()
    with pytest.raises(ValueError, match="uint8 pixels"):
        PngEncoding(rgba[..., :3], 150).result()


def test_no_compressing_thread_outlives_a_failed_save(solved, tmp_path: Path, monkeypatch) -> None:
    solution, robot, analysis = solved
    figure = make_figures(solution, robot.model, analysis, ["stability_top_view"])["stability_top_view"]
    threads = threading.active_count()

    def broken_savefig(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(figure, "savefig", broken_savefig)
    with pytest.raises(OSError, match="disk full"):
        save_figure(figure, tmp_path, "top")
    assert threading.active_count() == threads
    assert list(tmp_path.iterdir()) == []  # neither file, no temporary left


def test_gc_paused_restores_the_collector_as_it_was() -> None:
    assert gc.isenabled()
    with gc_paused():
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:
        with gc_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()
    finally:
        gc.enable()
    with pytest.raises(RuntimeError), gc_paused():
        raise RuntimeError("drawing failed")
    assert gc.isenabled()


def _pixels(figure) -> np.ndarray:
    figure.canvas.draw()
    return np.asarray(figure.canvas.buffer_rgba()).copy()


def test_a_reused_joint_grid_draws_what_a_fresh_one_draws(solved) -> None:
    solution, robot, analysis = solved
    qs, vs = split_states(robot.model, solution.xs)
    limits, soles = analysis.joint_limits, analysis.kinematics.soles
    positions, velocities, accelerations, torques = joint_series(solution, qs, vs, limits)
    reused = JointGrid(solution, limits.names, soles)
    # positions (limits, lines), then torques (step, other limits), then accelerations (no limits)
    for before, series in ((positions, torques), (torques, accelerations), (accelerations, velocities)):
        assert reused.show(series) is reused.figure
        fresh = JointGrid(solution, limits.names, soles).show(series)
        assert np.array_equal(_pixels(reused.figure), _pixels(fresh)), (before.name, series.name)
        assert reused.figure.get_suptitle() == fresh.get_suptitle()
    names = [name for name, _ in iter_figures(solution, robot.model, analysis, reuse=True)]
    assert names == list(FIGURE_NAMES)


@pytest.mark.filterwarnings("default::rh5opt.plots.figure_io.PlotFallbackWarning")
def test_savefig_settings_that_change_the_file_are_honoured_with_one_warning(tmp_path: Path) -> None:
    reference = _constrained_figure()
    with matplotlib.rc_context({"savefig.bbox": "tight", "savefig.facecolor": "0.9"}):
        reference.savefig(tmp_path / "reference.png", dpi=PNG_DPI)
        with pytest.warns(UserWarning, match="savefig.facecolor, savefig.bbox set: its PNG is written by"):
            (png, _), *_ = [save_figure(_constrained_figure(), tmp_path / "a", "x")]
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once is enough
            save_figure(_constrained_figure(), tmp_path / "b", "x")
    expected = np.asarray(Image.open(tmp_path / "reference.png"))
    assert np.array_equal(np.asarray(Image.open(png)), expected)


def _assert_y_labels_sit_labelpad_left_of_the_tick_labels(figure, what: str) -> None:
    figure.dpi = PNG_DPI
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    for ax in figure.axes:
        low, high = ax.get_ylim()
        ticks = [t.label1.get_window_extent(renderer) for t in ax.yaxis.get_major_ticks()
                 if t.label1.get_visible() and t.label1.get_text() and low <= t.get_loc() <= high]
        gap = min(b.x0 for b in ticks) - ax.yaxis.label.get_window_extent(renderer).x1
        assert gap == pytest.approx(ax.yaxis.labelpad * renderer.dpi / 72, abs=1.5), (what, ax.get_title())


def test_y_labels_sit_labelpad_left_of_the_widest_tick_label(solved) -> None:
    """As matplotlib places them (within 1.5 px at the PNG's 150 dpi), also after the joint
    grid switched to a quantity with other tick labels."""
    solution, robot, analysis = solved
    qs, vs = split_states(robot.model, solution.xs)
    limits = analysis.joint_limits
    positions, _, accelerations, torques = joint_series(solution, qs, vs, limits)
    grid = JointGrid(solution, limits.names, analysis.kinematics.soles)
    for series in (positions, torques, accelerations):
        _assert_y_labels_sit_labelpad_left_of_the_tick_labels(grid.show(series), series.name)
    for name, figure in make_figures(solution, robot.model, analysis, ["task_space", "contact_wrenches"]).items():
        _assert_y_labels_sit_labelpad_left_of_the_tick_labels(figure, name)



# The two-process split forks, which rh5opt does only in a process without other threads
# (rh5opt.plots.split.fork_usable); the suite's process may hold threads of earlier tests, so
# these checks run in a fresh interpreter on the short walk's result.
_SPLIT_CHECK = """
import json, os, sys, warnings
from pathlib import Path
import rh5opt.plots as plots
import rh5opt.plots.split as split
from rh5opt.analysis import analyze
from rh5opt.report import load_result

loaded = load_result(sys.argv[1])
solution, model = loaded.solution, loaded.robot
analysis = analyze(solution, model)
out = Path(sys.argv[2])
report = {"fork_usable": split.fork_usable()}
for processes in (1, 2):
    (out / str(processes)).mkdir()
    paths = plots.write_figures(solution, model, analysis, out / str(processes), processes=processes)
    report[str(processes)] = sorted(p.name for p in paths if p.is_file() and p.stat().st_size)
try:
    plots.write_figures(solution, model, analysis, out, processes=3)
except ValueError as exc:
    report["bad"] = str(exc)
caller, real = os.getpid(), plots.save_figure

def fails_in_the_child(figure, out_dir, name):
    if os.getpid() != caller:
        raise RuntimeError("planted failure in the forked child")
    return real(figure, out_dir, name)

plots.save_figure = fails_in_the_child
(out / "failing").mkdir()
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    plots.write_figures(solution, model, analysis, out / "failing", processes=2)
report["warnings"] = [str(w.message) for w in caught]
report["failing"] = sorted(p.name for p in (out / "failing").iterdir())

from rh5opt.util.fallbacks import FallbackWarning

def warns_in_the_child(figure, out_dir, name):
    if os.getpid() != caller:
        warnings.warn("planted fallback in the forked child", FallbackWarning)
    return real(figure, out_dir, name)

plots.save_figure = warns_in_the_child
(out / "warning").mkdir()
report["strict"] = os.environ.get("RH5OPT_FALLBACKS")
try:  # RH5OPT_FALLBACKS=error (tests/conftest.py): an error in the child, then in the caller
    plots.write_figures(solution, model, analysis, out / "warning", processes=2)
except FallbackWarning as error:
    report["child_warning"] = str(error)
print(json.dumps(report))
"""


def test_figures_split_over_two_processes_equal_those_drawn_in_one_and_survive_a_failing_child(
        tmp_path: Path) -> None:
    """In a fresh process (no other threads): the forked child's share and the caller's are
    the files one process writes (every PNG byte for byte, every PDF present); a child that
    fails is reported by one warning naming its error and its figures are drawn by the
    caller; a fallback warning in the child, an error there as in the tests, is one in the
    caller too (it does not pass silently in the child)."""
    import json
    import subprocess
    import sys

    from rh5opt.plots import FORMATS

    run = subprocess.run([sys.executable, "-c", _SPLIT_CHECK, str(short_result()), str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    files = sorted(f"{n}.{f}" for n in FIGURE_NAMES for f in FORMATS)
    assert report["fork_usable"] and report["1"] == files and report["2"] == files
    for name in FIGURE_NAMES:
        assert (tmp_path / "1" / f"{name}.png").read_bytes() == \
            (tmp_path / "2" / f"{name}.png").read_bytes(), name
    assert "processes must be 1 or 2" in report["bad"]
    assert report["failing"] == files
    assert len(report["warnings"]) == 1 and "joint_positions" in report["warnings"][0] \
        and "failed (exit status 1: RuntimeError: planted failure in the forked child)" \
        in report["warnings"][0]
    assert report["strict"] == "error"
    assert "FallbackWarning: planted fallback in the forked child" in report["child_warning"]
    assert "planted failure in the forked child" in run.stderr  # the child's traceback


# A caller interrupted while its forked child draws (here: waits): inside rh5opt's
# SIGINT/SIGTERM handlers, as `rh5opt solve` runs. Handshakes: the child says it started
# through a pipe, then waits for a signal; the caller is interrupted once it has read that.
_INTERRUPTED_SPLIT = """
import os, signal, sys
from rh5opt.util.interrupts import Interrupted, signals_as_interrupts
from rh5opt.plots.split import draw_split, fork_usable

assert fork_usable()
caller = os.getpid()
started_read, started_write = os.pipe()

def draw(share):
    if os.getpid() != caller:  # the child
        os.write(started_write, b"x")
        signal.pause()  # until the caller ends it
        return
    assert os.read(started_read, 1) == b"x"
    os.kill(caller, signal.SIGTERM)  # the caller interrupted mid drawing
    signal.pause()

try:
    with signals_as_interrupts():
        draw_split(["task_space", "joint_positions"], draw, processes=2)
except Interrupted as exc:
    print("caller:", exc, flush=True)
"""


def test_a_caller_interrupted_mid_split_ends_its_child_quietly() -> None:
    """The caller's SIGTERM to its drawing child ends the child by the default action, not
    by the caller's handler (which made it print a traceback of its own interruption:
    seen under an interrupted ``rh5opt solve`` drawing its figures)."""
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", _INTERRUPTED_SPLIT], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "caller: interrupted by SIGTERM"
    assert run.stderr == ""  # no traceback of the child


# A child whose SIGTERM arrives inside a finalizer (matplotlib runs weakref callbacks all
# through a drawing): the handler's SystemExit raised there is one Python ignores. Here the
# child signals itself inside a __del__ while it writes a file; the caller does its work again.
_ENDED_IN_A_FINALIZER = """
import os, signal, sys, warnings
from pathlib import Path
from rh5opt.util.atomic import atomic_output
from rh5opt.util.forked import fork_usable, run_beside

assert fork_usable()
caller = os.getpid()
target = Path(sys.argv[1])

class Finalized:
    def __del__(self):
        if os.getpid() != caller:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # the handler runs here, inside the finalizer
                pass

def write():
    with atomic_output(target) as tmp:
        tmp.write_text("part")
        Finalized()  # collected at once
        tmp.write_text("whole")
    return "written"

with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    print(run_beside(write, lambda: None, what="the child", redo="written again"))
print(*[str(w.message) for w in caught], sep="\\n")
"""


def test_a_child_ended_inside_a_finalizer_ends_at_once_and_leaves_no_temporary(tmp_path) -> None:
    """A forked child's SIGTERM handled inside a finalizer ends the child there, with its
    temporaries removed and nothing on stderr (Python would print the ignored SystemExit with a
    traceback and let the child work on: seen once in CI beside a full disk's one-line error)."""
    import subprocess
    import sys

    target = tmp_path / "out" / "file.txt"
    run = subprocess.run([sys.executable, "-c", _ENDED_IN_A_FINALIZER, str(target)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""
    assert run.stdout.splitlines() == [
        "written", "the child failed (exit status 143); written again"]
    assert [path.name for path in target.parent.iterdir()] == ["file.txt"]
    assert target.read_text() == "whole"


def test_report_figures_show_inline_in_jupyter_without_pyplot(solved) -> None:
    """``plan.plot(...)`` figures are made without pyplot, which Jupyter's inline backend
    does not display (a notebook showed ``<Figure size ...>``): IPython's display protocol
    gets their PNG, the figure as savefig draws it."""
    import io

    from IPython.core.formatters import PNGFormatter

    from rh5opt.plots import make_figures

    solution, robot, analysis = solved
    figure = make_figures(solution, robot.model, analysis, ["task_space"])["task_space"]
    png = PNGFormatter()(figure)  # what IPython's display shows for the object
    assert png is not None and png[:8] == b"\x89PNG\r\n\x1a\n"
    shown = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    assert np.array_equal(shown, np.asarray(Image.open(io.BytesIO(buffer.getvalue())).convert("RGB")))


def test_iter_figures_draws_the_joint_figures_in_a_grid_it_is_given(solved) -> None:
    """write_figures builds the joint grid once, before the figures are split over two
    processes, and hands it to both: the joint figures are that grid's figure."""
    from rh5opt.plots import JOINT_FIGURES, joint_grid

    solution, robot, analysis = solved
    grid = joint_grid(solution, analysis)
    shown = dict(iter_figures(solution, robot.model, analysis, JOINT_FIGURES, grid=grid))
    assert list(shown) == list(JOINT_FIGURES)
    assert all(figure is grid.figure for figure in shown.values())


# The caller's own work (the figures) runs while the forked child works (the 1 kHz file):
# the child says it started through a pipe and waits for the caller's word that its own work
# ran, through another; what the child's work returns comes back to the caller.
_BESIDE = """
import os, sys
from rh5opt.util.forked import fork_usable, run_beside

assert fork_usable()
caller = os.getpid()
working_r, working_w = os.pipe()
ran_r, ran_w = os.pipe()
order = []

def child():
    os.write(working_w, b"c")
    assert os.read(ran_r, 1) == b"o"
    return {"pid": os.getpid(), "big": "x" * 200000}  # more than a pipe's buffer

def own():
    assert os.read(working_r, 1) == b"c"  # the child works now ...
    order.append("own")
    os.write(ran_w, b"o")                  # ... and waits for this

got = run_beside(child, own, what="test child", redo="redone")
order.append("child in another process" if got["pid"] != caller and len(got["big"]) == 200000
             else "child here")
got = run_beside(lambda: order.append("child, one process") or 7, lambda: order.append("own"),
                 what="test child", redo="redone", processes=1)
order.append(str(got))
print(" | ".join(order))
"""


def test_the_callers_own_work_runs_while_the_forked_child_works_and_its_result_returns() -> None:
    """``run_beside``: with two processes, the caller's work runs while the child's does (the
    handshake would block forever otherwise: the subprocess' timeout) and the child's result
    comes back, larger than a pipe's buffer; in one process the child's work runs first."""
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", _BESIDE], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == ("own | child in another process | child, one process | own | 7")


_WARMED = """
import io, json, os, sys
import matplotlib
from rh5opt.plots.figure_io import new_figure, save_figure, warm_backends

before = {k: repr(v) for k, v in matplotlib.rcParams.items()}
if sys.argv[2] == "warm":
    warm_backends()
    warm_backends()  # once per process: the second call does nothing
figure = new_figure(3.0, 2.0, constrained=False)
ax = figure.add_subplot()
ax.plot([0.0, 1.0, 2.0], [-0.5, 0.25, 1.0], label="a −0.5 curve")
ax.set_ylabel("torque (N·m)")
ax.legend()
save_figure(figure, sys.argv[1], "figure")
print(json.dumps(before == {k: repr(v) for k, v in matplotlib.rcParams.items()}))
"""


def test_warming_the_backends_changes_no_byte_of_a_figure_and_no_setting(tmp_path: Path) -> None:
    """What write_figures does once before it forks (loading the PDF backend's fonts) leaves
    the PNG and the PDF (dated by SOURCE_DATE_EPOCH) exactly as in a process that did not
    warm, and every rcParam as it was. Fresh interpreters: this process has warmed already."""
    import os
    import subprocess
    import sys

    for how in ("cold", "warm"):
        (tmp_path / how).mkdir()
        run = subprocess.run([sys.executable, "-c", _WARMED, str(tmp_path / how), how],
                             capture_output=True, text=True, timeout=120,
                             env={**os.environ, "SOURCE_DATE_EPOCH": "0"})
        assert run.returncode == 0, run.stderr
        assert run.stdout.strip() == "true"
    for fmt in ("png", "pdf"):
        assert (tmp_path / "cold" / f"figure.{fmt}").read_bytes() == \
            (tmp_path / "warm" / f"figure.{fmt}").read_bytes(), fmt


def test_figures_of_the_same_solution_are_copied_from_the_cache_and_any_change_draws_again(
        solved, tmp_path: Path, monkeypatch) -> None:
    """write_figures(cache=True): a second call with the same solution, analysis and model
    copies every file (byte for byte what was drawn) and draws nothing; a solution that
    differs in one bit, or an entry whose file was altered, is drawn again (and the altered
    entry replaced); an argument of a type the key does not know is drawn, never cached."""
    import dataclasses

    import rh5opt.plots as plots
    from rh5opt.plots import figure_cache

    monkeypatch.setenv("RH5OPT_CACHE_DIR", str(tmp_path / "cache"))
    solution, robot, analysis = solved
    first = plots.write_figures(solution, robot.model, analysis, tmp_path / "first", processes=1,
                                cache=True)
    drawn = []
    real = plots.save_figure

    def counted(figure, out_dir, name):
        drawn.append(name)
        return real(figure, out_dir, name)

    monkeypatch.setattr(plots, "save_figure", counted)
    second = plots.write_figures(solution, robot.model, analysis, tmp_path / "second",
                                 processes=1, cache=True)
    assert drawn == [] and [p.name for p in second] == [p.name for p in first]
    for a, b in zip(first, second, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name

    xs = solution.xs.copy()
    xs[3, 7] = np.nextafter(xs[3, 7], np.inf)  # one bit of one state
    moved = dataclasses.replace(solution, xs=xs)
    key = figure_cache.figures_key(solution, robot.model, analysis)
    assert figure_cache.figures_key(moved, robot.model, analysis) not in (None, key)
    plots.write_figures(moved, robot.model, analysis, tmp_path / "moved", processes=1, cache=True)
    assert drawn == list(FIGURE_NAMES)

    entry = tmp_path / "cache" / "figures" / key[:32]
    png = entry / "task_space.png"
    png.write_bytes(png.read_bytes()[:-1] + b"\0")
    drawn.clear()
    plots.write_figures(solution, robot.model, analysis, tmp_path / "third", processes=1, cache=True)
    assert drawn == list(FIGURE_NAMES)
    assert png.read_bytes() == first[0].read_bytes()  # the entry drawn again

    class Opaque:
        pass

    assert figure_cache.figures_key(dataclasses.replace(solution, info={"x": Opaque()}),
                                    robot.model, analysis) is None


def test_the_figure_cache_keeps_the_most_recently_used_entries(tmp_path: Path, monkeypatch) -> None:
    """KEEP entries are kept, the most recently stored; a killed store's folder is removed."""
    from rh5opt.plots import figure_cache

    monkeypatch.setenv("RH5OPT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(figure_cache, "KEEP", 2)
    drawn = tmp_path / "a.png"
    drawn.write_bytes(b"png")
    (tmp_path / "cache" / "figures" / ".killed.part").mkdir(parents=True)  # a store killed midway
    for key in ("1" * 64, "2" * 64, "3" * 64):
        figure_cache.store_figures(key, [drawn])
    assert figure_cache.cached_figures("1" * 64, ["a.png"], tmp_path / "out") is None
    for key in ("2" * 64, "3" * 64):
        (copied,) = figure_cache.cached_figures(key, ["a.png"], tmp_path / key[:1])
        assert copied.read_bytes() == b"png"
    assert sorted(p.name for p in (tmp_path / "cache" / "figures").iterdir()) == ["2" * 32, "3" * 32]


# write_outputs in a fresh process (no other threads, so it forks): the 1 kHz file is written
# by a forked child while the caller writes the figures; a child that fails is warned about
# once and the caller writes the file itself.
_TRAJECTORY_BESIDE = """
import json, os, sys, warnings
from pathlib import Path
import rh5opt.results.trajectory as trajectory
from rh5opt.report import load_result, write_outputs

loaded = load_result(sys.argv[1])
out = Path(sys.argv[2])
caller, real = os.getpid(), trajectory.export_trajectory
where = []

def recorded(solution, robot, folder):
    where.append("child" if os.getpid() != caller else "caller")
    if os.getpid() != caller and folder.name == "failing":
        raise RuntimeError("planted failure in the trajectory child")
    return real(solution, robot, folder)

trajectory.export_trajectory = recorded
report = {}
for name in ("forked", "failing"):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = write_outputs(loaded.solution, loaded.robot, out / name)
    report[name] = {"files": sorted(Path(f).name for f in summary["files"]
                                    if Path(f).suffix in (".csv", ".npz")),
                    "warnings": [str(w.message) for w in caught], "where": list(where)}
    where.clear()
print(json.dumps(report))
"""


def test_write_outputs_writes_the_1khz_file_in_a_forked_child_and_survives_its_failure(
        tmp_path: Path) -> None:
    """Each file is there and listed either way; the failing child is named in one warning
    (its error) and the caller wrote the file; nothing warns when the child succeeds."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "RH5OPT_FALLBACKS"}  # warned, not raised
    run = subprocess.run([sys.executable, "-c", _TRAJECTORY_BESIDE, str(short_result()),
                          str(tmp_path)], capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    expected = ["trajectory_1khz.csv", "trajectory_1khz.npz"]
    assert report["forked"] == {"files": expected, "warnings": [], "where": []}  # the child's list
    failing = report["failing"]
    assert failing["files"] == expected and failing["where"] == ["caller"]
    assert len(failing["warnings"]) == 1 and ("the process writing the 1 kHz trajectory failed "
                                              "(exit status 1: RuntimeError: planted failure in "
                                              "the trajectory child)") in failing["warnings"][0]
    for name in ("forked", "failing"):
        for file in expected:
            assert (tmp_path / name / file).stat().st_size > 1000
    assert (tmp_path / "forked" / "trajectory_1khz.csv").read_bytes() == \
        (tmp_path / "failing" / "trajectory_1khz.csv").read_bytes()
