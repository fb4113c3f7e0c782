"""The package's layers: no two parts of rh5opt import each other, directly or round about
(docs/layout/import_floors.py draws the floors; at f4428d9 it found two circles)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "layout" / "import_floors.py"


def _floors_module():
    spec = importlib.util.spec_from_file_location("import_floors", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_no_part_of_rh5opt_imports_another_that_imports_it_back() -> None:
    floors = _floors_module()
    graph = floors.arrows()
    assert {"solvers/", "runtime/", "knots/", "cli/"} <= set(graph)  # the scan saw the parts
    floor, circles = floors.floors(graph)
    assert circles == [], circles
    for room, targets in graph.items():  # every import runs down the floors
        assert all(floor[t] < floor[room] for t in targets if t in floor), room


def test_the_scan_finds_a_circle_when_there_is_one() -> None:
    floors = _floors_module()
    floor, circles = floors.floors({"a/": {"b/"}, "b/": {"c.py"}, "c.py": {"a/"}, "d/": {"a/"}})
    assert circles == [{"a/", "b/", "c.py"}]
    assert floor["d/"] == floor["a/"] + 1
