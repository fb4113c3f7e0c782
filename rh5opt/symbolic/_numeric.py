"""Let every symbolic algorithm also take plain numbers and give numbers back.

The algorithms are written once against CasADi's matrix API, which works on ``SX`` (symbolic
graphs) and ``DM`` (numbers) alike. The decorator below converts numpy inputs to ``DM`` and the
results back to numpy, so ``rnea(model, q, v, a)`` with arrays returns an array, with ``SX`` an
expression.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

# DM counts as "already CasADi": a DM in gives a DM out, so that algorithms can call each
# other internally without round trips through numpy.
_SYMBOLIC = (ca.SX, ca.MX, ca.DM)


def _is_symbolic(x: Any) -> bool:
    if isinstance(x, _SYMBOLIC):
        return True
    if isinstance(x, (list, tuple)):
        return any(_is_symbolic(e) for e in x)
    if isinstance(x, dict):
        return any(_is_symbolic(e) for e in x.values())
    return False


def as_expr(x: Any) -> ca.SX | ca.MX | ca.DM:
    """``x`` as a CasADi column (symbolic expressions pass through)."""
    if isinstance(x, (ca.SX, ca.MX, ca.DM)):
        return x
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    return ca.DM(arr)


def to_numpy(x: Any) -> Any:
    """Convert ``DM`` results (possibly nested in tuples) to numpy; columns become 1-D."""
    if isinstance(x, ca.DM):
        arr = np.array(x.full())
        return arr.ravel() if arr.shape[1] == 1 else arr
    if isinstance(x, tuple):
        return tuple(to_numpy(e) for e in x)
    if isinstance(x, list):
        return [to_numpy(e) for e in x]
    return x


def numeric_or_symbolic(n_arrays: int) -> Callable:
    """Decorate ``f(model, *arrays, **options)``: the first ``n_arrays`` positional arguments
    after the model are state-like inputs; when none is symbolic the call runs on ``DM`` and
    returns numpy."""

    def decorate(f: Callable) -> Callable:
        @functools.wraps(f)
        def wrapper(model, *args, **kwargs):
            arrays, rest = list(args[:n_arrays]), args[n_arrays:]
            symbolic = any(_is_symbolic(a) for a in arrays) or any(
                _is_symbolic(v) for v in kwargs.values()
            )
            converted = [None if a is None else as_expr(a) for a in arrays]
            result = f(model, *converted, *rest, **kwargs)
            return result if symbolic else to_numpy(result)

        return wrapper

    return decorate
