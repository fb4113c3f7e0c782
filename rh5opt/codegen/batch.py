"""Evaluate all knots of one structure in a single call: ``batched(f, n)`` maps ``f``.

CasADi's map concatenates horizontally: an input of shape ``(r, c)`` of ``f`` becomes an
input of shape ``(r, n*c)`` of the map, knot ``k`` occupying columns ``k*c:(k+1)*c``; the
outputs likewise. Compile the map (``compile_function(batched(f, n))``), not ``f`` alone:
then the loop over the knots runs in the generated C code too, with POSIX threads when
``parallelization="thread"``.
"""

from __future__ import annotations

import casadi

from rh5opt.util.errors import unknown_name_error

PARALLELIZATIONS = ("serial", "thread")


def batched(
    f: casadi.Function, n: int, parallelization: str = "serial", threads: int = 2
) -> casadi.Function:
    """``f`` mapped over ``n`` knots, named ``<f>_x<n>`` (``<f>_x<n>_t<threads>`` for threads).

    ``parallelization="thread"`` splits the knots into ``threads`` contiguous chunks
    evaluated concurrently; the results are identical to ``"serial"``. The compiled code
    starts and joins POSIX threads on every call, which cost 0.1-0.15 ms per call on the
    (busy) 2-core test machine, more than it saved on a 113-knot map of a
    9 873-instruction Jacobian (0.27 ms serial, 0.39-0.44 ms threaded); interpreted,
    threads paid when a core was free (4.2 -> 2.5 ms). So "serial" is the default; use
    threads for heavy maps on idle cores, and measure. The returned function keeps the
    input and output names of ``f``.
    """
    if parallelization not in PARALLELIZATIONS:
        raise unknown_name_error("parallelization", parallelization, PARALLELIZATIONS)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"number of knots n={n!r} must be a positive integer")
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads={threads!r} must be a positive integer")
    if parallelization == "thread":
        mapped = f.map(n, "thread", threads)
        name = f"{f.name()}_x{n}_t{threads}"
    else:
        mapped = f.map(n, "serial")
        name = f"{f.name()}_x{n}"
    # Wrapping gives the map a predictable name (CasADi's, e.g. "threadmap2_map57_f" or
    # "helper", depend on n and threads) at the cost of one MX call node.
    symbols = mapped.mx_in()
    return casadi.Function(name, symbols, mapped.call(symbols), f.name_in(), f.name_out())
