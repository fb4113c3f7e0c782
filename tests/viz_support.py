"""A small solved result shared by the visualization tests (animate, view, compare, figures).

The short walk of ``tests/data/walk-short.toml`` (one 0.10 m right step, 21 knots, 0.6 s)
is solved once per test session into a temporary directory, without the report's outputs
(``solution.npz`` and ``summary.json`` are what the visualizations read).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

from rh5opt.cli import main

SHORT = Path(__file__).parent / "data" / "walk-short.toml"
_SOLVED: dict[str, Path] = {}


def short_result() -> Path:
    """The result directory of the short walk (solved on first use)."""
    if "short" not in _SOLVED:
        root = Path(tempfile.mkdtemp(prefix="rh5opt-viz-"))
        atexit.register(shutil.rmtree, root, True)
        out = root / "walk-short"
        code = main(["solve", str(SHORT), "--out", str(out), "--quiet", "--no-outputs"])
        assert code == 0, "the short walk did not converge"
        _SOLVED["short"] = out
    return _SOLVED["short"]
