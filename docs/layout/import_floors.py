"""The import graph of rh5opt/ by package, in floors: ``python docs/layout/import_floors.py``.

A room is a subpackage of rh5opt (``rh5opt/solvers/``) or a top-level module
(``rh5opt/pipeline.py``); an arrow is any ``import rh5opt.X`` / ``from rh5opt.X import``
anywhere in a room's files (function-level imports count: they run too). Floor 1 holds the
rooms that import no other room; a room's floor is one above the highest room it imports.
Rooms in a circle (importing each other) are printed as such and get no floor.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "rh5opt"


def room_of(module: str) -> str | None:
    """``rh5opt.solvers.ddp`` -> ``solvers/``; ``rh5opt.pipeline`` -> ``pipeline.py``."""
    parts = module.split(".")
    if parts[0] != "rh5opt" or len(parts) < 2:
        return None
    return f"{parts[1]}/" if (PACKAGE / parts[1]).is_dir() else f"{parts[1]}.py"


def arrows() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE).parts
        room = f"{relative[0]}/" if len(relative) > 1 else relative[0]
        if room == "__init__.py":
            continue  # the package's face: it only hands names on
        targets = graph.setdefault(room, set())
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the file's own package upwards
                    package = ["rh5opt", *relative[:-1]]
                    package = package[:len(package) - node.level + 1]
                    base = ".".join(package + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for name in names:
                target = room_of(name)
                if target is not None and target != room and target != "__init__.py":
                    targets.add(target)
    return graph


def floors(graph: dict[str, set[str]]) -> tuple[dict[str, int], list[set[str]]]:
    """Each room's floor, and the circles (sets of rooms that reach each other). A circle is
    one block on the floors: its rooms share the floor above everything any of them imports."""
    reach = {r: set() for r in graph}
    for r in graph:
        todo = list(graph[r])
        while todo:
            t = todo.pop()
            if t not in reach[r]:
                reach[r].add(t)
                todo.extend(graph.get(t, ()))
    block = {r: frozenset({r, *(t for t in reach[r] if r in reach.get(t, ()))}) for r in graph}
    circles = sorted({b for b in block.values() if len(b) > 1}, key=sorted)
    floor_of_block: dict[frozenset, int] = {}

    def of(b: frozenset) -> int:
        if b not in floor_of_block:
            below = {block.get(t, frozenset({t})) for r in b for t in graph.get(r, ())} - {b}
            floor_of_block[b] = 1 + max((of(c) for c in below), default=0)
        return floor_of_block[b]

    return {r: of(block[r]) for r in graph}, [set(c) for c in circles]


def main() -> int:
    graph = arrows()
    floor, circles = floors(graph)
    for level in range(max(floor.values()), 0, -1):
        print(f"floor {level:2d}: " + ", ".join(sorted(r for r, f in floor.items() if f == level)))
    for circle in circles:
        print("circle: " + ", ".join(sorted(circle)))
    print(f"{len(graph)} rooms, {sum(len(t) for t in graph.values())} arrows, "
          f"{max(floor.values())} floors, {len(circles)} circles")
    return 1 if circles else 0


if __name__ == "__main__":
    sys.exit(main())
