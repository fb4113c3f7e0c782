"""Arrays as the runtime's C functions take them: data addresses and packed control bounds."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def address(a: np.ndarray) -> int:
    """The data pointer of ``a`` (which the caller keeps alive while C uses it)."""
    return a.ctypes.data


def pack_bounds(
    nus: Sequence[int],
    bounded: Sequence[bool],
    u_lb: Sequence[np.ndarray | None],
    u_ub: Sequence[np.ndarray | None],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(flags, lb, ub)`` as the C code reads them: a ``uint8`` flag per knot and the bounds of
    the flagged knots packed in knot order (``sum(nus)`` values, at least one; zero elsewhere)."""
    T = len(nus)
    if not (len(bounded) == len(u_lb) == len(u_ub) == T):
        raise ValueError(f"bounded, u_lb and u_ub need T = {T} entries")
    flags = np.array([bool(b) for b in bounded], dtype=np.uint8)
    size = max(int(sum(nus)), 1)
    lb, ub = np.zeros(size), np.zeros(size)
    o = 0
    for t, n in enumerate(nus):
        if flags[t]:
            lb[o:o + n] = u_lb[t]
            ub[o:o + n] = u_ub[t]
        o += n
    return flags, lb, ub
