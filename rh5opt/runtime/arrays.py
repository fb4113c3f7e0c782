"""Arrays as the runtime's C functions take them: data addresses and packed control bounds."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def address(a: np.ndarray) -> int:
    """The data pointer of ``a`` (which the caller keeps alive while C uses it)."""
    return a.ctypes.data


@dataclass(frozen=True)
class PackedBounds:
    """Control bounds as the C code reads them: a ``uint8`` flag per knot and the bounds of
    the flagged knots packed in knot order (``sum(nus)`` values, at least one; zero
    elsewhere). The object keeps the arrays alive while C reads them."""

    flags: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    @property
    def addresses(self) -> tuple[int, int, int]:
        """The data pointers of ``flags``, ``lb`` and ``ub``."""
        return address(self.flags), address(self.lb), address(self.ub)


def pack_bounds(
    nus: Sequence[int],
    bounded: Sequence[bool],
    u_lb: Sequence[np.ndarray | None],
    u_ub: Sequence[np.ndarray | None],
) -> PackedBounds:
    """The bounds of knot ``t`` (``u_lb[t]``, ``u_ub[t]``, read iff ``bounded[t]``) packed for
    the C code; ``nus`` the control size of each of the ``T`` knots."""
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
    return PackedBounds(flags, lb, ub)
