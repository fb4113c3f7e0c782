"""One way to get a solver: :func:`make_solver` from a :class:`SolverSettings`.

It gives the C solve (:class:`~rh5opt.solvers.native.NativeFDDP`) where the problem offers
a native view (``problem.native()``, as rh5opt's compiled problems and their windows do)
and the settings are ones the C solver has (FDDP or box-FDDP, ``th_gaptol = 0``), else the
Python reference (:class:`~rh5opt.solvers.ddp.DDP`, :class:`~rh5opt.solvers.fddp.FDDP`,
:class:`~rh5opt.solvers.fddp.BoxFDDP`). Both have the same ``solve()`` and result, and
take the same iterates (to rounding). A problem whose native view cannot be built says why
(and what it costs) once, as a :class:`~rh5opt.runtime.library.NativeFallbackWarning`.
"""

from __future__ import annotations

from collections.abc import Sequence

from rh5opt.util.errors import unknown_name_error
from rh5opt.runtime.library import NativeUnavailable
from rh5opt.solvers.ddp import Callback
from rh5opt.solvers.fddp import PYTHON_SOLVERS, python_solver
from rh5opt.solvers.settings import SolverSettings

#: Values of :func:`make_solver`'s ``implementation``.
IMPLEMENTATIONS = ("c", "python")


def c_solver_supports(settings: SolverSettings) -> bool:
    """Whether the C solver implements ``settings`` (FDDP / box-FDDP without th_gaptol)."""
    return settings.kind in ("fddp", "box-fddp") and settings.th_gaptol == 0.0


def make_solver(problem, settings: SolverSettings | None = None, *,
                callbacks: Sequence[Callback] = (), implementation: str | None = None,
                **changes):
    """The solver of ``settings`` (with ``changes``, e.g. ``th_stop=1e-6``) on ``problem``.

    ``implementation``: None (C where it can run, see the module docstring), ``"c"``
    (NativeUnavailable if it cannot) or ``"python"`` (the reference).
    """
    settings = (SolverSettings() if settings is None else settings).replace(**changes)
    if implementation not in (None, *IMPLEMENTATIONS):
        raise unknown_name_error("solver implementation", implementation, IMPLEMENTATIONS)
    if implementation == "python":
        return python_solver(problem, settings, callbacks=callbacks)
    if implementation == "c" or c_solver_supports(settings):
        from rh5opt.solvers.native import NativeFDDP

        try:  # it asks the problem for its native view, once
            return NativeFDDP(problem, settings, callbacks=callbacks)
        except NativeUnavailable:
            if implementation == "c":
                raise
    return python_solver(problem, settings, callbacks=callbacks)


__all__ = ["IMPLEMENTATIONS", "NativeUnavailable", "PYTHON_SOLVERS", "SolverSettings",
           "c_solver_supports", "make_solver", "python_solver"]
