"""The figures read at a glance: phases shaded, impacts labelled, task-space panels scaled to
their motion, targets beside what was reached, the worst CoP marked, one legend entry per
kind, non-converged solves marked in every title; and `rh5opt compare`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rh5opt.analysis import analyze
from rh5opt.analysis.kinematics import split_states
from rh5opt.cli import main
from rh5opt.plots.phases import IMPACT_LINES_GID, PHASE_SHADING_GID, impacts, phase_spans, time_limits
from rh5opt.plots.timeseries import contact_wrench_figure, joint_figures, task_space_figure
from rh5opt.plots.topview import stability_top_view
from rh5opt.viz.compare import compare
from rh5opt.report import load_result

from .viz_support import short_result


@pytest.fixture(scope="module")
def solved():
    loaded = load_result(short_result())
    return loaded.solution, loaded.robot, analyze(loaded.solution, loaded.robot)


def _all_figures(solution, robot, analysis) -> dict:
    qs, vs = split_states(robot.model, solution.xs)
    soles = analysis.kinematics.soles
    figures = {"task_space": task_space_figure(solution, analysis.kinematics, analysis.tracking)}
    figures.update(joint_figures(solution, qs, vs, analysis.joint_limits, soles))
    figures["contact_wrenches"] = contact_wrench_figure(solution, soles)
    figures["stability_top_view"] = stability_top_view(solution, analysis.kinematics, analysis.stability)
    return figures


def test_phases_and_impacts_of_the_short_walk(solved) -> None:
    solution, robot, _ = solved
    spans = phase_spans(solution)
    # double support (4 knots), right step = left stance (12), double support (4 + terminal)
    assert [(s.kind, s.stance) for s in spans] == [("double support", (0, 1)), ("single support", (0,)),
                                                   ("double support", (0, 1))]
    assert spans[0].start == 0.0 and spans[1].start == pytest.approx(4 * 0.03)
    assert spans[1].end == pytest.approx(16 * 0.03) and spans[-1].end == pytest.approx(solution.duration)
    assert impacts(solution, robot.soles) == [(pytest.approx(16 * 0.03), "touchdown right")]


def test_task_space_panels_are_scaled_to_the_motion_and_show_the_targets(solved) -> None:
    solution, _, analysis = solved
    figure = task_space_figure(solution, analysis.kinematics, analysis.tracking)
    x, y, feet, com = figure.axes[:4]
    kin = analysis.kinematics
    lo, hi = feet.get_ylim()  # the 0.03 m foot lift fills its panel, the CoM is not in it
    assert hi - lo < 0.1 and hi > kin.sole_positions[:, 1, 2].max() and lo < 0.0
    lo, hi = com.get_ylim()  # the CoM bob fills its own panel
    assert hi - lo < 0.2 and lo < kin.com[:, 2].min() < kin.com[:, 2].max() < hi
    # the swing foot's target is drawn beside the reached height, NaN outside the swing
    target = solution.sole_targets[:, 1, 2]
    drawn = [np.asarray(line.get_ydata(), float) for line in feet.get_lines() if len(line.get_ydata()) == solution.n_knots]
    assert any(np.array_equal(d, target, equal_nan=True) for d in drawn)
    assert any(np.allclose(d, kin.sole_positions[:, 1, 2]) for d in drawn)
    (swing,) = analysis.tracking.swings
    notes = [t.get_text() for t in feet.texts]
    assert notes == [f"apex {swing.apex_reached_m * 1000:.0f} mm\n(asked {swing.apex_asked_m * 1000:.0f} mm)"]
    assert swing.apex_asked_m == pytest.approx(0.03, abs=1e-12) and 0.0 < swing.apex_reached_m < 0.03
    # phases shaded in every panel, the impact labelled on the top one
    for ax in figure.axes[:4]:
        (shading,) = [c for c in ax.collections if c.get_gid() == PHASE_SHADING_GID]
        starts = [path.vertices[:, 0].min() for path in shading.get_paths()]
        assert len(starts) == len(phase_spans(solution)) >= 3 and min(starts) >= 0.0
        (lines,) = [c for c in ax.collections if c.get_gid() == IMPACT_LINES_GID]
        assert [seg[0, 0] for seg in lines.get_segments()] == [t for t, _ in impacts(solution, kin.soles)]
    assert "touchdown right" in [t.get_text() for t in x.texts]
    labels = [t.get_text() for t in x.get_legend().get_texts()]
    assert len(labels) == len(set(labels)) and "target (dashed)" in labels and "double support" in labels


def test_joint_panels_share_one_time_axis_and_show_phases_and_limits(solved) -> None:
    solution, robot, analysis = solved
    qs, vs = split_states(robot.model, solution.xs)
    limits = analysis.joint_limits
    figure = joint_figures(solution, qs, vs, limits, analysis.kinematics.soles)["joint_positions"]
    names = list(limits.names)
    assert [ax.get_title() for ax in figure.axes] == names  # one panel per joint, no empty ones
    columns = 4
    for j, ax in enumerate(figure.axes):
        assert ax.get_xlim() == pytest.approx(time_limits(solution))
        assert [c.get_gid() for c in ax.collections] == [PHASE_SHADING_GID, IMPACT_LINES_GID]
        bottom = j >= len(names) - columns
        assert ax.get_xlabel() == ("time (s)" if bottom else "")
        dashed = sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--")
        bounds = [b[j] for b in (limits.lower_position, limits.upper_position) if np.isfinite(b[j])]
        assert dashed == pytest.approx(sorted(bounds))
        (curve,) = [line for line in ax.get_lines() if line.get_linestyle() == "-"]
        assert np.allclose(curve.get_ydata(), qs[:, limits.q_index[j]])
    inner = figure.axes[0].xaxis.get_major_ticks()[0]
    assert not inner.label1.get_visible() and figure.axes[-1].xaxis.get_major_ticks()[0].label1.get_visible()


def test_top_view_marks_the_worst_cop_with_one_legend_entry_per_kind(solved) -> None:
    solution, _, analysis = solved
    figure = stability_top_view(solution, analysis.kinematics, analysis.stability)
    (ax,) = figure.axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) == len(set(labels)), labels
    worst = analysis.stability.worst_cop
    word = "margin" if worst.margin_m >= 0 else "outside by"
    assert f"worst CoP: {word} {abs(worst.margin_m) * 1000:.1f} mm" in labels
    i = analysis.kinematics.soles.index(worst.foot)
    ring = [line for line in ax.get_lines() if line.get_label().startswith("worst CoP")][0]
    assert np.allclose(np.ravel(ring.get_xydata()), analysis.stability.cop_world[worst.knot, i, :2])


def test_every_figure_of_a_solve_that_did_not_converge_says_so(solved) -> None:
    solution, robot, analysis = solved
    for name, figure in _all_figures(solution, robot, analysis).items():
        assert "NOT CONVERGED" not in figure.get_suptitle(), name
    failed = replace(solution, converged=False, status="max_iter")
    for name, figure in _all_figures(failed, robot, analysis).items():
        assert figure.get_suptitle().endswith("NOT CONVERGED (max_iter)"), name


def test_compare_two_results(tmp_path: Path, capsys) -> None:
    first = short_result()
    second = tmp_path / "second"
    second.mkdir()
    solution = load_result(first).solution
    replace(solution, converged=False, status="max_iter", cost=solution.cost * 2).save(second / "solution.npz")
    out = tmp_path / "both.png"
    assert main(["compare", str(first), str(second), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert out.is_file() and out.stat().st_size > 10_000
    assert "converged" in printed and "NO (max_iter)" in printed and "step apex reached/asked (mm)" in printed
    result = compare(first, second, tmp_path / "both.svg")
    rows = dict(result.rows)
    assert rows["cost"] == (f"{solution.cost:.6g}", f"{solution.cost * 2:.6g}")
    assert result.path.read_text().lstrip().startswith("<?xml")
    assert main(["compare", str(first), str(tmp_path / "nothing")]) == 2
    assert "no result directory or solution file" in capsys.readouterr().err
    assert main(["compare", str(first), str(second), "--out", str(tmp_path / "x.jpeg")]) == 2
    assert "'.jpeg' is not one of .png, .pdf, .svg" in capsys.readouterr().err


def test_figures_with_fixed_margins_keep_their_labels_apart_and_inside(solved) -> None:
    """The report's figures have fixed margins (no layout engine): every panel's labels,
    tick labels and title stay inside the figure, off the other panels, and below the title."""
    solution, robot, analysis = solved
    for name, figure in _all_figures(solution, robot, analysis).items():
        figure.canvas.draw()
        renderer = figure.canvas.get_renderer()
        page = figure.bbox
        (title,) = [t.get_window_extent(renderer) for t in figure.texts if t.get_text() == figure.get_suptitle()]
        assert page.x0 <= title.x0 and title.x1 <= page.x1 and title.y1 <= page.y1, name
        for ax in figure.axes:
            tight = ax.get_tightbbox(renderer)
            assert page.x0 - 1 <= tight.x0 and tight.x1 <= page.x1 + 1, (name, ax.get_title())
            assert page.y0 - 1 <= tight.y0 and tight.y1 <= title.y0 + 1, (name, ax.get_title())
            for other in figure.axes:
                if other is not ax:
                    assert not tight.overlaps(other.bbox), (name, ax.get_title(), other.get_title())
