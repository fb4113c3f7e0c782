"""``rh5opt compare DIR1 DIR2``: two results in one figure and one table.

:func:`compare` loads both results (directories holding ``solution.npz``, solution files or
:class:`~rh5opt.results.solution.Solution` objects), analyses them, draws
:func:`rh5opt.plots.compare.comparison_figure` into ``out`` (PNG, PDF or SVG by its
extension, written atomically) and returns the key numbers of each side (cost, iterations,
convergence, duration, stability class, worst CoP, step apex reached against asked,
largest swing-foot tracking error) as :class:`Comparison` rows.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rh5opt.util.atomic import atomic_output
from rh5opt.results.solution import Solution

FORMATS = (".png", ".pdf", ".svg")


@dataclass(frozen=True)
class Comparison:
    """What :func:`compare` wrote and the numbers it compared."""

    path: Path
    labels: tuple[str, ...]
    rows: list[tuple[str, tuple[str, ...]]]

    def table_lines(self) -> list[str]:
        """The rows as an aligned text table."""
        header = ("", *self.labels)
        table = [header, *[(name, *values) for name, values in self.rows]]
        widths = [max(len(r[c]) for r in table) for c in range(len(header))]
        return ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in table]


def _label(source: Any, solution: Solution, fallback: str) -> str:
    if isinstance(source, Solution):
        return solution.case or fallback
    path = Path(source)
    return path.name if path.is_dir() else (path.parent.name or fallback)


def _rows(sides) -> list[tuple[str, tuple[str, ...]]]:
    def each(fn) -> tuple[str, ...]:
        return tuple(fn(s) for s in sides)

    def apex(side) -> str:
        swings = side.analysis.tracking.swings if side.analysis.tracking is not None else []
        if not swings:
            return "-"
        return ", ".join(f"{s.apex_reached_m * 1000:.0f}/{s.apex_asked_m * 1000:.0f}" for s in swings)

    def tracking(side) -> str:
        report = side.analysis.tracking
        if report is None or not report.recorded:
            return "not recorded"
        errors = [t.max_error_m for name, t in report.targets.items() if name != "com"]
        return f"{max(errors) * 1000:.1f}" if errors else "-"

    def worst(side) -> str:
        extreme = side.analysis.stability.worst_cop
        return "-" if extreme is None else f"{extreme.margin_m * 1000:+.1f}"

    return [
        ("case", each(lambda s: s.solution.case)),
        ("converged", each(lambda s: "yes" if s.solution.converged else f"NO ({s.solution.status})")),
        ("cost", each(lambda s: f"{s.solution.cost:.6g}")),
        ("iterations", each(lambda s: str(s.solution.iterations))),
        ("duration (s)", each(lambda s: f"{s.solution.duration:.2f}")),
        ("stability", each(lambda s: s.analysis.stability.classification)),
        ("worst CoP margin (mm)", each(worst)),
        ("step apex reached/asked (mm)", each(apex)),
        ("max sole tracking error (mm)", each(tracking)),
    ]


def compare(
    first: Solution | str | os.PathLike[str],
    second: Solution | str | os.PathLike[str],
    out: str | os.PathLike[str] = "compare.png",
    *,
    labels: tuple[str, str] | None = None,
) -> Comparison:
    """Draw the comparison figure of two results into ``out`` and return the compared numbers."""
    from rh5opt.analysis import analyze
    from rh5opt.plots.compare import Compared, comparison_figure
    from rh5opt.report import load_result

    suffix = Path(out).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(
            f"cannot write the comparison figure to {str(out)!r}: the extension {suffix or '(none)'!r} is not one "
            f"of {', '.join(FORMATS)}"
        )
    sides = []
    for n, source in enumerate((first, second)):
        loaded = load_result(source)
        label = labels[n] if labels else _label(source, loaded.solution, f"result {n + 1}")
        sides.append(Compared(label, loaded.solution, analyze(loaded.solution, loaded.robot)))
    if sides[0].label == sides[1].label:
        sides = [Compared(f"{s.label} ({n + 1})", s.solution, s.analysis) for n, s in enumerate(sides)]
    figure = comparison_figure(sides)
    with atomic_output(out) as tmp:
        figure.savefig(tmp, format=suffix[1:], dpi=130)
    return Comparison(Path(out), tuple(s.label for s in sides), _rows(sides))
