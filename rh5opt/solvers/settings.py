"""The settings of the DDP-family solvers, each default stated once.

:class:`SolverSettings` is what :func:`rh5opt.solvers.make_solver` reads; the Python
solvers' keyword defaults are its field defaults, and tests/test_solver_defaults.py checks
them equal to the C runtime's ``rh5_settings_default``. The values are Crocoddyl 3.2's,
and two settings of ours beyond them, ``box_qp_while_infeasible`` and ``line_search`` (off
and Crocoddyl's by default, so that every default solve takes Crocoddyl's iterates).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rh5opt.solvers.box_qp import DEFAULT_ALPHAS as QP_ALPHAS, BoxQPSettings

#: Solver kinds: plain DDP, feasibility-driven DDP, box-constrained FDDP.
KINDS = ("ddp", "fddp", "box-fddp")

#: Line-search step lengths, as in Crocoddyl: 1, 1/2, ..., 1/512.
DEFAULT_ALPHAS: tuple[float, ...] = tuple(0.5**n for n in range(10))

#: The line searches after a rejected trial (:attr:`SolverSettings.line_search`); the C
#: runtime's ``rh5_settings.line_search`` is the index in this tuple.
LINE_SEARCHES = ("backtracking", "interpolating")

#: How many step lengths an interpolating line search may skip at once, at most (a factor
#: 1/16 for halvings; the C runtime's ``RH5_INTERPOLATION_SKIP``).
INTERPOLATION_SKIP = 4

#: Iterations of a solve where none are stated: the solvers' ``solve(max_iter=...)`` and a
#: case file's ``[solver] max_iter``.
DEFAULT_MAX_ITER = 500

#: Each kind's default stopping tolerance: Crocoddyl's (box-FDDP measures the gradient of
#: the clamped problem, hence its larger default).
DEFAULT_TH_STOP = {"ddp": 1e-9, "fddp": 1e-9, "box-fddp": 5e-5}


@dataclass(frozen=True)
class SolverSettings:
    """A DDP-family solver and its settings (see :class:`rh5opt.solvers.DDP` for what each
    means). ``th_stop = None`` is the kind's default (:data:`DEFAULT_TH_STOP`).

    ``box_qp_while_infeasible`` (box-FDDP only; default False, Crocoddyl's rule): compute
    the gains of a bounded knot by the box QP also while the iterate is infeasible (has
    gaps). Crocoddyl's box-FDDP uses the unconstrained gains until the first feasible
    iterate and clips the trial controls into the box, which a step the model expected to
    gain by pushing a control past its bound then loses: from a receding-horizon warm start
    (always infeasible: its first knot is the measured state; a jump's torques on their
    bounds) the line search rejected every step in 31 % of J2's MPC updates. With the box
    QP the model knows the bounds (clamped controls get no step, no feedback, no gradient)
    and J2's updates accept a step every time (see
    :class:`~rh5opt.mpc.controller.MPCSettings` for what it costs the MPC). The C runtime's
    ``rh5_settings`` has the same field.

    ``line_search`` (default ``"backtracking"``, Crocoddyl's): what follows a rejected
    trial. Backtracking tries the next step length of ``alphas``. ``"interpolating"`` fits
    the rejected trial's cost change as a quadratic in the step length, ``dV(a) ≈ a d0 + q
    a²`` (``d0`` the model's slope, ``q`` from the trial), and goes on with the first of the
    next :data:`INTERPOLATION_SKIP` step lengths that the acceptance rule takes under that
    fit (else the last of them): backtracking with quadratic interpolation, safeguarded
    (Nocedal & Wright, *Numerical Optimization*, 2nd ed., §3.5), on the same step lengths.
    It tries fewer step lengths where the cost grows much faster than the model says (an
    MPC warm start far from its measured state: J2's slowest updates tried nine of ten) and
    may take a shorter step than backtracking would, so it changes the iterates: never for
    the offline solves (their Crocoddyl parity); a case's ``[mpc] line_search`` sets it for
    the MPC's windows (J2's does; :class:`~rh5opt.case.schema.MPCTable`).
    """

    kind: str = "box-fddp"
    th_stop: float | None = None
    th_grad: float = 1e-12
    th_acceptstep: float = 0.1
    th_acceptnegstep: float = 2.0
    th_stepdec: float = 0.5
    th_stepinc: float = 0.01
    reg_incfactor: float = 10.0
    reg_decfactor: float = 10.0
    reg_min: float = 1e-9
    reg_max: float = 1e9
    alphas: tuple[float, ...] = DEFAULT_ALPHAS
    th_gaptol: float = 0.0
    qp_max_iter: int = BoxQPSettings.max_iter
    qp_th_acceptstep: float = BoxQPSettings.th_acceptstep
    qp_th_grad: float = BoxQPSettings.th_grad
    qp_reg: float = BoxQPSettings.reg
    box_qp_while_infeasible: bool = False
    line_search: str = "backtracking"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            from rh5opt.util.errors import unknown_name_error

            raise unknown_name_error("solver", self.kind, KINDS)
        if not isinstance(self.box_qp_while_infeasible, bool):
            raise TypeError("box_qp_while_infeasible must be True or False, not "
                            f"{self.box_qp_while_infeasible!r}")
        if self.line_search not in LINE_SEARCHES:
            from rh5opt.util.errors import unknown_name_error

            raise unknown_name_error("line search", self.line_search, LINE_SEARCHES)
        object.__setattr__(self, "alphas", tuple(float(a) for a in self.alphas))

    @property
    def stop_tolerance(self) -> float:
        """``th_stop``, or the kind's default."""
        return DEFAULT_TH_STOP[self.kind] if self.th_stop is None else float(self.th_stop)

    def replace(self, **changes) -> SolverSettings:
        """A copy with ``changes`` (unknown names: TypeError naming them)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise TypeError(f"unknown solver settings: {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    def solver_options(self) -> dict:
        """The keyword arguments of the Python solver of this kind."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        kind = out.pop("kind")
        out["th_stop"] = self.stop_tolerance
        if kind == "ddp":
            out.pop("th_acceptnegstep")
        if kind != "box-fddp":
            for name in ("qp_max_iter", "qp_th_acceptstep", "qp_th_grad", "qp_reg",
                         "box_qp_while_infeasible"):
                out.pop(name)
        return out

    def runtime_settings(self) -> dict:
        """The C runtime's ``rh5_settings`` fields (every one stated, none left to its
        defaults), for the whole solve of this kind (FDDP or box-FDDP)."""
        return {"th_stop": self.stop_tolerance, "th_grad": self.th_grad,
                "th_acceptstep": self.th_acceptstep, "th_acceptnegstep": self.th_acceptnegstep,
                "th_stepdec": self.th_stepdec,
                # as the Python solvers: a threshold below the smallest step never fires
                "th_stepinc": max(self.th_stepinc, self.alphas[-1]),
                "reg_incfactor": self.reg_incfactor, "reg_decfactor": self.reg_decfactor,
                "reg_min": self.reg_min, "reg_max": self.reg_max, "alphas": self.alphas,
                "qp_max_iter": self.qp_max_iter, "qp_th_acceptstep": self.qp_th_acceptstep,
                "qp_th_grad": self.qp_th_grad, "qp_reg": self.qp_reg, "qp_alphas": QP_ALPHAS,
                "box_qp_while_infeasible": int(self.box_qp_while_infeasible),
                "line_search": LINE_SEARCHES.index(self.line_search)}
