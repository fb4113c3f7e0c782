"""JSON output files: one conversion of rh5opt's values to JSON and one atomic writer.

Every ``*.json`` rh5opt writes (``summary.json``, ``analysis.json``, ``sim.json``,
``mpc.json``) goes through :func:`json_safe` — numpy arrays and scalars become Python lists and
numbers, tuples lists, and non-finite floats ``null`` (JSON has no NaN or infinity, and
``allow_nan=False`` makes a missed one an error instead of invalid JSON) — and is written
atomically by :func:`write_json_atomic`, 2-space indented, ending in a newline.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from rh5opt.util.atomic import write_text_atomic


def json_safe(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as Python values, tuples as lists, keys as
    strings and non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy arrays, scalars
        return json_safe(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def json_text(value: Any, *, ensure_ascii: bool = False) -> str:
    """The JSON text of ``json_safe(value)``, indented by 2, with a final newline."""
    return json.dumps(json_safe(value), indent=2, ensure_ascii=ensure_ascii, allow_nan=False) + "\n"


def write_json_atomic(path: str | os.PathLike[str], value: Any, *, ensure_ascii: bool = False) -> Path:
    """Write ``value`` as JSON to ``path`` atomically; the path written."""
    return write_text_atomic(path, json_text(value, ensure_ascii=ensure_ascii))


def write_folder_summary(folder: Path, name: str, summary: dict, files: list[Path]) -> tuple[dict, Path]:
    """Write ``summary`` as ``folder/name`` with its ``"files"`` entry listing ``files`` and
    itself (paths relative to ``folder``, sorted). The summary is written last, so a folder
    whose summary exists holds every file it lists. Returns the summary as written (with
    ``files``) and its path."""
    listed = {**summary, "files": sorted(str(Path(p).relative_to(folder)) for p in [*files, folder / name])}
    return listed, write_json_atomic(folder / name, listed)
