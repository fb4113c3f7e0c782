"""Grids over case keys: ``--vary KEY=VALUES`` and ``--set KEY=VALUE``.

``KEY`` is a key path of the case (:func:`rh5opt.case.schema.parse_key_path`:
``phases[1].height``, ``robot.foot_size[0]``, ``solver.max_iter``). Several keys joined by
commas take the same values together (``phases[1].length,phases[3].com[0]=0.1:0.5:0.1``
moves the landing CoM target with the jump length): one axis of the grid.

``VALUES`` is

- a range ``start:stop:step``, both ends included (``0.05:0.30:0.05`` is 0.05, 0.10, ...,
  0.30; integers stay integers: ``20:40:10``); a stop that the steps do not reach exactly
  is not passed (``0:1:0.3`` is 0, 0.3, 0.6, 0.9);
- a comma list ``0.1,0.2`` of TOML values (numbers, ``true``/``false``, quoted or bare
  strings, lists such as ``[0.1,0,0]``);
- or one value.

The grid is the Cartesian product of the axes, the first axis varying slowest.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rh5opt.case.schema import parse_key_path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Range values are rounded to this many significant digits, so that 0.05 + 2·0.05 is 0.15
#: and not 0.15000000000000002 (a point's identity, and its label, are its values).
RANGE_DIGITS = 12
#: A range's stop counts as reached when within this fraction of a step.
_STOP_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Axis:
    """One axis of a grid: key paths that take ``values`` together."""

    keys: tuple[str, ...]
    values: tuple[Any, ...]

    @property
    def name(self) -> str:
        return ",".join(self.keys)


def _split_top_level(text: str) -> list[str]:
    """Split at commas outside brackets and quotes."""
    items, depth, quote, current = [], 0, "", []
    for ch in text:
        if quote:
            current.append(ch)
            if ch == quote:
                quote = ""
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append("".join(current))
            current = []
            continue
        current.append(ch)
    items.append("".join(current))
    return [item.strip() for item in items]


def parse_value(text: str) -> Any:
    """A TOML value (``0.1``, ``20``, ``true``, ``"x"``, ``[0.1, 0, 0]``); else the bare string."""
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def parse_range(text: str, key: str) -> list[Any]:
    """``start:stop:step`` → its values, both ends included."""
    parts = [parse_value(p) for p in text.split(":")]
    if len(parts) != 3 or not all(_is_number(p) and math.isfinite(p) for p in parts):
        raise ValueError(f"--vary {key}: a range is start:stop:step with three finite numbers, "
                         f"not {text!r}")
    start, stop, step = parts
    if step == 0:
        raise ValueError(f"--vary {key}: the range {text} has step 0")
    n = math.floor((stop - start) / step * (1 + _STOP_TOLERANCE) + _STOP_TOLERANCE) + 1
    if n < 1:
        raise ValueError(f"--vary {key}: the range {text} is empty (from {start} the step "
                         f"{step} never reaches {stop}); did you swap start and stop?")
    if all(isinstance(p, int) for p in parts):
        return [start + i * step for i in range(n)]
    return [float(f"{start + i * step:.{RANGE_DIGITS}g}") for i in range(n)]


def parse_values(text: str, key: str) -> list[Any]:
    """``VALUES`` of ``--vary``: a range, a comma list or one value."""
    text = text.strip()
    if not text:
        raise ValueError(f"--vary {key}: no values given (write e.g. {key}=0.1,0.2 or "
                         f"{key}=0.05:0.30:0.05)")
    if ":" in text and not text.startswith(("[", "\"", "'")):
        return parse_range(text, key)
    values = [parse_value(item) for item in _split_top_level(text)]
    if any(isinstance(v, str) and not v for v in values):
        raise ValueError(f"--vary {key}: an empty value in {text!r}")
    return values


def _split_assignment(item: str, option: str) -> tuple[tuple[str, ...], str]:
    key, sep, values = item.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"{option} expects KEY=VALUES (e.g. phases[1].height=0.05:0.30:0.05), "
                         f"not {item!r}")
    keys = tuple(k.strip() for k in key.split(","))
    for k in keys:
        parse_key_path(k)   # malformed paths fail here, unknown keys when applied to the case
    if len(set(keys)) != len(keys):
        raise ValueError(f"{option} {key}: a key is named twice")
    return keys, values


def parse_vary(item: str) -> Axis:
    """One ``--vary KEY[,KEY...]=VALUES`` argument."""
    keys, text = _split_assignment(item, "--vary")
    values = parse_values(text, ",".join(keys))
    if len(set(map(repr, values))) != len(values):
        raise ValueError(f"--vary {','.join(keys)}: a value is listed twice in {text!r}")
    return Axis(keys, tuple(values))


def parse_set(item: str) -> tuple[str, Any]:
    """One ``--set KEY=VALUE`` argument: a fixed edit of every point."""
    keys, text = _split_assignment(item, "--set")
    if len(keys) != 1:
        raise ValueError(f"--set takes one key per argument, not {','.join(keys)}")
    if not text.strip():
        raise ValueError(f"--set {keys[0]}: no value given")
    return keys[0], parse_value(text)


def check_axes(axes: Sequence[Axis], fixed: dict[str, Any] | None = None) -> None:
    """Raise if a key is varied twice, or both varied and set."""
    seen: dict[str, str] = {}
    for axis in axes:
        for key in axis.keys:
            if key in seen:
                raise ValueError(f"--vary: key {key!r} is varied twice")
            seen[key] = axis.name
    for key in fixed or {}:
        if key in seen:
            raise ValueError(f"key {key!r} is both varied (--vary) and fixed (--set)")


def grid(axes: Sequence[Axis]) -> list[dict[str, Any]]:
    """The points of the grid: for each, the value of every key (first axis slowest)."""
    check_axes(axes)
    points = []
    for combo in itertools.product(*(axis.values for axis in axes)):
        point: dict[str, Any] = {}
        for axis, value in zip(axes, combo, strict=True):
            for key in axis.keys:
                point[key] = value
        points.append(point)
    return points
