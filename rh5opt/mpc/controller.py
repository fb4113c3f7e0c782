"""The receding-horizon controller: updates at ``rate`` Hz, the feedback law in between.

At each update the measured state (the simulated robot mapped to the plan's model: base,
then the planned joints) first moves the upcoming touchdown if a push calls for it
(:mod:`rh5opt.mpc.footholds`), then starts a box-FDDP solve over the horizon of
:mod:`rh5opt.mpc.horizon` from the plan knot nearest in time, warm-started from the last
solve shifted to the new window (the plan where the last solve did not reach), with at
most ``max_iter`` iterations, the case's ``th_stop`` and the smallest regularization
(and the solver settings of ``MPCSettings.solver_options``, e.g. box-FDDP's
``box_qp_while_infeasible``, off by default: see :class:`MPCSettings`). The solve's trajectory and the gains of its last backward pass make the next
:class:`~rh5opt.mpc.policy.Policy`, which takes effect after the solve's delay
(:class:`~rh5opt.mpc.policy.DelayRule`). A solve that fails (non-finite values) leaves
the previous policy in force and is counted.

The first solve is made before the simulation starts, from the initial state (the robot
stands still until then), and takes effect at once. The window is solved by the solver
:func:`rh5opt.solvers.make_solver` gives for it: in one C call
(:class:`~rh5opt.solvers.NativeFDDP`, one solver per run, re-initialized in its own
workspace when the window's sequence of structures changes); where the C view cannot be
built, by box-FDDP's Python reference, one solver object kept per pattern of control sizes
along the horizon (impulse knots have none).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rh5opt.case.schema import MPC_FEEDBACK
from rh5opt.compiled import CompiledProblem
from rh5opt.mpc.horizon import HorizonProblem, MPCPlan
from rh5opt.mpc.policy import DelayRule, Policy, next_tick
from rh5opt.mpc.timing import Timing
from rh5opt.solvers import SolverSettings, make_solver


@dataclass
class Update:
    """One update: when it was measured and took effect, its window and its solve.

    ``solver`` is which solver ran the window: ``"c"`` (the whole solve in one C call,
    :class:`~rh5opt.solvers.NativeFDDP`) or ``"python"`` (box-FDDP's Python reference,
    where the C path is off, unavailable, or failed on this window and the reference redid
    it). ``accepted``: how many of its iterations accepted a line-search step (0: every
    step was rejected, and the policy's trajectory is the warm start itself); None where
    the solver does not say.

    ``split``: where the update's wall time went, seconds, summed over its iterations (None
    where the solver does not say): ``derivatives`` (the knots' calc_diff), ``backward``
    (the Riccati passes with their retries), ``forward`` (the line search's rollouts),
    ``solver_other`` (the rest of the solver call: copying the warm start and parameters
    in, the results out) and ``overhead`` (the rest of the update outside the solver: the
    window's move, the warm start, the footholds, the policy). The five sum to
    ``solve_time_s``.

    ``prepare_s``: wall time of the preparation of the next window that followed this update
    (:meth:`MPCController.prepare_next`), outside ``solve_time_s``; None where none was made.
    ``prepared_knots``: how many of this update's knots took their derivatives from the
    preparation before it (None: not the C solver); ``prepared_backward``: whether its
    backward pass over knots 1..N did too (the update then computed knot 0's step alone).
    """

    measured_at: float
    active_from: float
    k0: int
    knots: int
    iterations: int
    solve_time_s: float
    solve_cpu_s: float
    status: str
    cost: float
    stop: float
    applied: bool
    solver: str
    accepted: int | None = None
    split: dict | None = None
    prepare_s: float | None = None
    prepared_knots: int | None = None
    prepared_backward: bool | None = None

    def to_dict(self) -> dict:
        return {"t": self.measured_at, "active_from": self.active_from, "k0": self.k0,
                "knots": self.knots, "iterations": self.iterations,
                "solve_time_ms": 1e3 * self.solve_time_s, "solve_cpu_ms": 1e3 * self.solve_cpu_s,
                "status": self.status,
                "cost": self.cost, "stop": self.stop, "applied": self.applied,
                "solver": self.solver, "accepted": self.accepted,
                "split_ms": (None if self.split is None
                             else {k: 1e3 * v for k, v in self.split.items()}),
                "prepare_ms": None if self.prepare_s is None else 1e3 * self.prepare_s,
                "prepared_knots": self.prepared_knots,
                "prepared_backward": self.prepared_backward}


def update_split(result, solver_s: float, update_s: float) -> dict:
    """:attr:`Update.split` of a solve ``result`` (its log's per-pass times) that took
    ``solver_s`` of the update's ``update_s`` seconds of wall time."""
    passes = {"derivatives": sum(r.t_calc_diff for r in result.log),
              "backward": sum(r.t_backward for r in result.log),
              "forward": sum(r.t_forward for r in result.log)}
    return {**passes, "solver_other": solver_s - sum(passes.values()),
            "overhead": update_s - solver_s}


@dataclass
class MPCSettings:
    """``horizon_s`` seconds of knots, ``rate`` updates per second, ``max_iter``
    iterations per solve, ``delay`` (see :class:`~rh5opt.mpc.policy.DelayRule`);
    ``solver_options``: changes to the window solves' box-FDDP settings
    (:class:`~rh5opt.solvers.SolverSettings` fields).

    ``{"box_qp_while_infeasible": True}`` (``rh5opt mpc --box-qp-while-infeasible``) gives
    the gains of bounded knots by the box QP from the first iteration, though the warm
    start is infeasible. Measured (MuJoCo, one iteration, 0.6 s horizon, delay fixed at one
    update period): J2's updates that reject every line-search step fall from 31 of 100 to
    0 (J2 lands and stays up; its base height in flight strays 35 mm from the plan's
    instead of 18 mm); but on the short walk of tests/test_mpc.py a sideways push toward
    the swing foot (0.1 s from 0.22 s, capture-point footholds) that the default rule
    survives at 500, 600 and 700 N falls at 600 and 700 N with it. Hence it is off by
    default.

    ``threads`` (1 or 2): the C window solve differentiates its knots in that many lanes
    (:mod:`rh5opt.runtime` built with ``RH5_THREADS``; the second lane is a thread started
    per derivative pass), which gives the same iterates bit for bit; the Python reference
    ignores it.

    ``coarse`` (a :class:`~rh5opt.mpc.coarse.CoarseSetting`, off by default: it changes the
    updates): the windows hold ``fine`` plan knots, then knots of ``span`` plan knots each
    (:mod:`rh5opt.mpc.coarse`); with the plan's footholds and timing only.

    ``prepare`` (on by default; ``rh5opt mpc --no-prepare`` turns it off): after each update
    of the C solver, the next window is placed where the next update will find it and its
    knots 1..N are differentiated from the shifted warm start
    (:meth:`MPCController.prepare_next`, the preparation phase of a real-time iteration);
    the next update then differentiates knot 0 (the measured state) and any knot whose
    inputs changed. The policies are the same bits as without; the update's solve time, the
    feedback delay, loses the derivatives of the prepared knots, and the preparation's time
    is reported apart (:attr:`Update.prepare_s`; the loop's real-time factor counts both).
    The exported library does the same (``rh5_mpc_prepare``, :mod:`rh5opt.mpc.exported`); not
    with the coarse horizon or the Python reference.

    ``feedback`` (the case's ``[mpc] feedback``, :class:`~rh5opt.case.schema.MPCTable`): the
    1 kHz law between updates, ``"riccati"`` (default) ``u = u* − K (x ⊖ x*)`` with the
    window solve's gains, or ``"pd"``: ``u = u* − kp (q − q*) − kd (v − v*)`` on the joints
    (the joint entries of ``x ⊖ x*``; the base's are not fed back), ``pd_gains = (kp, kd)``
    per planned joint. The exported library applies either (``RH5_MPC_FEEDBACK_PD``).
    """

    horizon_s: float
    rate: float
    max_iter: int
    delay: float | str = "measured"
    th_stop: float = 1e-7
    solver_options: dict = field(default_factory=dict)
    native: bool = True  # solve windows in C (rh5opt.solvers.NativeFDDP) where it can be built
    threads: int = 1  # lanes of the C solve's derivatives (2: a second core; same iterates)
    coarse: object = None  # a rh5opt.mpc.coarse.CoarseSetting: a coarser tail (None: off)
    prepare: bool = True  # differentiate the next window between updates (same iterates)
    feedback: str = "riccati"  # the 1 kHz law: the window's gains, or "pd" (pd_gains)
    pd_gains: tuple | None = None  # (kp, kd) per planned joint, with feedback "pd"

    def __post_init__(self) -> None:
        if self.feedback not in MPC_FEEDBACK:
            raise ValueError(f"feedback must be one of {', '.join(map(repr, MPC_FEEDBACK))}, "
                             f"not {self.feedback!r}")
        if self.feedback == "pd":
            if self.pd_gains is None or len(self.pd_gains) != 2:
                raise ValueError("feedback 'pd' needs pd_gains = (kp, kd), one entry per joint")
            kp, kd = (np.asarray(g, dtype=float) for g in self.pd_gains)
            if kp.shape != kd.shape or kp.ndim != 1 or not (np.all(np.isfinite(kp))
                                                           and np.all(np.isfinite(kd))):
                raise ValueError("pd_gains must be two finite vectors of the same length")
            self.pd_gains = (kp, kd)

    def solver_settings(self) -> SolverSettings:
        """The box-FDDP settings of every window solve: the solvers' defaults but
        ``th_stop``, then ``solver_options``."""
        return SolverSettings(kind="box-fddp", th_stop=self.th_stop).replace(**self.solver_options)


class JointMap:
    """The simulated whole robot's joints and the plan's model: ``planned_q``/``planned_v``/
    ``planned_tau`` index the planned joints among the robot's ``n_joints`` (configuration,
    velocity, torque); ``nq`` is the plan model's configuration size."""

    def __init__(self, planned_q, planned_v, planned_tau, n_joints: int, nq: int) -> None:
        self.q_index = np.concatenate([np.arange(7), 7 + np.asarray(planned_q, dtype=int)])
        self.v_index = np.concatenate([np.arange(6), 6 + np.asarray(planned_v, dtype=int)])
        self.tau_index = np.asarray(planned_tau, dtype=int)
        self.nq = int(nq)
        self._tau = np.zeros(n_joints)

    def plan_state(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The simulated robot's state in the plan's model: (base, planned joints)."""
        return np.concatenate([q[self.q_index], v[self.v_index]])

    def torques(self, u: np.ndarray, x_ref: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """The robot's torques (``u`` on the planned joints; the others keep what they were
        given before: zero) and, in place, ``v_ref`` of the planned joints from the plan
        state ``x_ref``. The returned array is reused by the next call."""
        self._tau[self.tau_index] = u
        v_ref[self.tau_index] = x_ref[self.nq + 6:]
        return self._tau


def _owned(result, solver, solver_name: str) -> tuple[list, list, list]:
    """``(xs, us, K)`` of a window solve for a policy to keep: the C solve's as they are
    (rows of arrays each solve makes anew), the Python reference's copied (its lists may be
    the solver's own)."""
    xs, us, K = result.xs, result.us, solver.K
    if solver_name == "c":
        return list(xs), list(us), list(K)
    return [np.array(x) for x in xs], [np.array(u) for u in us], [np.array(k) for k in K]


class MPCController:
    """Updates and feedback law for one run (see the module docstring)."""

    def __init__(self, evaluator: CompiledProblem, plan: MPCPlan, settings: MPCSettings,
                 planned_q: np.ndarray, planned_v: np.ndarray, planned_tau: np.ndarray,
                 n_joints: int, sim_step: float, footholds=None) -> None:
        """``planned_q``/``planned_v``: indices of the plan's joints in the simulated
        robot's q and v (after the base); ``planned_tau``: their places in its joint
        torque vector of ``n_joints``. ``footholds``: a
        :class:`~rh5opt.mpc.footholds.FootholdAdaptation` run before each solve, or None."""
        self.evaluator = evaluator
        self.plan = plan
        self.settings = settings
        self.coarse = None
        if settings.coarse is not None:
            from rh5opt.mpc.coarse import CoarsePlan

            if footholds is not None:
                raise ValueError("the coarse horizon follows the plan's footholds and timing: "
                                 "use footholds='plan' (no capture-point rule, no re-timing)")
            self.coarse = CoarsePlan(plan, settings.coarse, th_stop=settings.th_stop)
            self.horizon = HorizonProblem(self.coarse.evaluator, self.coarse.plan,
                                          threads=settings.threads)
        else:
            self.horizon = HorizonProblem(evaluator, plan, threads=settings.threads)
        self.footholds = footholds
        # the sequence of plan knots executed: the footholds' (re-timed with a timing rule)
        self.timing = footholds.timing if footholds is not None else Timing(plan)
        self.delay = DelayRule(settings.delay, sim_step)
        self.sim_step = float(sim_step)
        self.joints = JointMap(planned_q, planned_v, planned_tau, n_joints,
                               plan.problem.robot.model.nq)
        self._solvers: dict[tuple, object] = {}  # Python reference solvers, by window shape
        self.c_solver = None  # the run's C solver (NativeFDDP) once the first solve made it
        self._c_tried = False
        self._previous: tuple | None = None
        self.updates: list[Update] = []
        self.failed = 0
        self.policy: Policy | None = None
        self.pending: Policy | None = None
        self.next_update = 0.0

    # -- state ---------------------------------------------------------------------------
    def plan_state(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The simulated robot's state in the plan's model: (base, planned joints)."""
        return self.joints.plan_state(q, v)

    # -- updates -------------------------------------------------------------------------
    def _solver(self):
        """The solver of the current window: the run's C solver where it can be had, else
        the Python reference of the window's shape."""
        settings = self.settings.solver_settings()
        if not self._c_tried:
            self._c_tried = True
            if self.settings.native:
                solver = make_solver(self.horizon, settings)
                if solver.implementation == "c":
                    self.c_solver = solver
        if self.c_solver is not None:
            return self.c_solver
        key = (self.horizon.T, tuple(self.horizon.nus))
        solver = self._solvers.get(key)
        if solver is None:
            solver = make_solver(self.horizon, settings, implementation="python")
            self._solvers[key] = solver
        return solver

    def solve_at(self, t: float, x: np.ndarray) -> tuple[Policy | None, Update]:
        """Solve the horizon measured at ``t`` in state ``x``; the policy (None if the
        solve failed) and its record. The policy's ``active_from`` is left to the caller."""
        if self.coarse is not None:
            return self._solve_coarse(t, x)
        timing = self.timing
        cpu = time.process_time()  # a system call: outside the wall time measured
        start = time.perf_counter()
        if self.footholds is not None:  # may re-time the step (then the window follows)
            self.footholds.adapt(t, x)
        pos, n, rows, end, xs, us = self._place_window(t, x)
        k0 = rows[0]
        solver, result, t_solver, solver_name, ok = self._window_solve(xs, us)
        status, iterations, cost, stop = (result.status, result.iterations, float(result.cost),
                                          float(result.stop))
        policy = None
        if ok:
            times = timing.times[pos:pos + n + 1]
            policy = Policy(k0, times, timing.dts(pos, n), *_owned(result, solver, solver_name), t)
            self._previous = (pos, policy.xs, policy.us, timing.version, [*rows, end])
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        accepted = sum(1 for r in result.log if r.accepted)
        record = Update(t, t, k0, n, iterations, elapsed, cpu, status, cost, stop, ok, solver_name,
                        accepted, update_split(result, t_solver, elapsed),
                        prepared_knots=getattr(solver, "derivatives_reused", None),
                        prepared_backward=getattr(solver, "backward_reused", None))
        return policy, record

    def _place_window(self, t: float, x: np.ndarray):
        """Move the horizon to the window of the update at ``t`` from state ``x`` (the
        footholds in force written into its knots) and make its warm start from the last
        solve: ``(pos, n, rows, end, xs, us)``, the window's position in the executed
        sequence, its knots with dynamics, their plan knots, the plan knot after them and the
        warm start."""
        timing = self.timing
        pos = timing.nearest(t)
        n = timing.knots_for(pos, self.settings.horizon_s)
        rows, end = timing.window(pos, n)
        if self.footholds is not None:
            self.footholds.apply(rows, end)
        self.horizon.set_rows(rows, end, x)
        previous = self._previous
        if previous is not None and previous[3] != timing.version:  # re-timed since: by plan knot
            _, xs_prev, us_prev, _, rows_prev = previous
            previous = {}
            for j, r in enumerate(rows_prev):
                previous.setdefault(r, (xs_prev[j], us_prev[j] if j < len(us_prev) else None))
        elif previous is not None:
            previous = previous[:3]
        xs, us = self.horizon.guess(previous, start=pos)
        return pos, n, rows, end, xs, us

    def prepare_next(self, t: float, x: np.ndarray) -> float | None:
        """The preparation phase (see :class:`MPCSettings`, ``prepare``): place the window
        of an update at ``t`` (the next one's time) as :meth:`solve_at` will, with the
        footholds and timing in force (the update first lets the measured state move them),
        and differentiate its knots 1..N at the warm start the update will make; ``x``
        stands in for the state to be measured (knot 0 is differentiated by the update).
        Returns the wall time it took, or None where nothing was prepared (off, the coarse
        horizon, no C solver, or no window at ``t``). The update itself needs nothing of
        this: a knot whose inputs differ by then is differentiated as usual."""
        if not self.settings.prepare or self.coarse is not None or self.c_solver is None:
            return None
        start = time.perf_counter()
        try:
            *_, xs, us = self._place_window(t, x)
        except ValueError:  # past the plan's knots: the update will say so
            return None
        self.c_solver.prepare(xs, us)
        return time.perf_counter() - start

    def _window_solve(self, xs, us):
        """One window solve from the warm start ``(xs, us)``: ``(solver, result, seconds in
        the solver call, "c" or "python", whether its controls are finite)``. A C solve redone
        by the reference (a KKT or function failure) reports no C time: "python"."""
        solver = self._solver()
        t_solver = time.perf_counter()
        result = solver.solve(xs, us, max_iter=self.settings.max_iter, is_feasible=False,
                              init_reg=solver.reg_min)
        t_solver = time.perf_counter() - t_solver
        solver_name = "c" if "native_solve" in result.timings else "python"
        ok = result.status != "nan" and (not result.us or bool(
            np.isfinite(np.concatenate(result.us)).all()))  # one test, not one per knot
        return solver, result, t_solver, solver_name, ok

    def _solve_coarse(self, t: float, x: np.ndarray) -> tuple[Policy | None, Update]:
        """:meth:`solve_at` on the coarse windows (:mod:`rh5opt.mpc.coarse`): the window
        from the plan knot nearest ``t``; the warm start by the plan knot where each row
        starts (the last solve's state and control there where it had that knot)."""
        coarse = self.coarse
        cpu = time.process_time()  # a system call: outside the wall time measured
        start = time.perf_counter()
        k0 = self.plan.nearest_knot(t)
        rows, end = coarse.window(k0, self.settings.horizon_s)
        self.horizon.set_rows(rows, end, x)
        previous = None
        if self._previous is not None:
            by_start = self._previous
            previous = {}
            for r in [*rows, end]:
                got = by_start.get(coarse.start_of(r))
                if got is not None:
                    previous[r] = got
        xs, us = self.horizon.guess(previous)
        solver, result, t_solver, solver_name, ok = self._window_solve(xs, us)
        status = result.status
        policy, n = None, len(rows)
        if ok:
            policy = Policy(k0, coarse.times(rows, end), coarse.dts(rows),
                            [np.array(v) for v in result.xs], [np.array(u) for u in result.us],
                            [np.array(K) for K in solver.K], t)
            self._previous = {coarse.start_of(r): (policy.xs[j], policy.us[j] if j < n else None)
                              for j, r in enumerate([*rows, end])}
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        accepted = sum(1 for r in result.log if r.accepted)
        record = Update(t, t, k0, n, result.iterations, elapsed, cpu, status, float(result.cost),
                        float(result.stop), ok, solver_name, accepted,
                        update_split(result, t_solver, elapsed))
        return policy, record

    def max_knots(self) -> int:
        """The most knots with dynamics a horizon of the plan holds."""
        if self.coarse is not None:
            return self.coarse.max_knots(self.settings.horizon_s)
        most = 0
        for k in range(self.plan.T):
            try:
                most = max(most, self.plan.knots_for(k, self.settings.horizon_s))
            except ValueError:
                break
        return most

    def start(self, t0: float, x0: np.ndarray) -> None:
        """Build the horizon's maps, then the first solve, before the clock starts: in
        force at once."""
        self.horizon.prepare(self.max_knots())
        policy, record = self.solve_at(t0, x0)
        if policy is None:
            raise RuntimeError(f"the first MPC solve failed ({record.status})")
        self.policy = policy
        self.updates.append(record)
        self.next_update = next_tick(t0 + 1.0 / self.settings.rate - 1e-9, self.settings.rate)
        record.prepare_s = self.prepare_next(self.next_update, x0)

    def torques(self, k: int, t: float, q: np.ndarray, v: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """The joint torques of the simulator step starting at ``t`` (``run_loop``'s
        ``command``): first any update due, then the law of the policy in force; the
        planned joints' entries of ``v_ref`` become the policy's reference velocity (the
        target of the joint damping, see :mod:`rh5opt.mpc.run`)."""
        if self.pending is not None and t >= self.pending.active_from - 1e-9:
            self.policy, self.pending = self.pending, None
        x = self.plan_state(q, v)
        if self.pending is None and t >= self.next_update - 1e-9:
            policy, record = self.solve_at(t, x)
            active = self.delay.effective(t, record.solve_time_s)
            record.active_from = active
            self.updates.append(record)
            if policy is None:
                self.failed += 1
            else:
                policy.active_from = active
                self.pending = policy
            self.next_update = next_tick(max(active, t + 1e-9), self.settings.rate)
            record.prepare_s = self.prepare_next(self.next_update, x)
        ev = self.evaluator
        i, x_ref = self.policy.reference(t, ev.integrate, ev.difference)
        dx = ev.difference(x_ref, x)
        if self.settings.feedback == "pd":
            u = self.policy.pd_control(i, dx, *self.settings.pd_gains)
        else:
            u = self.policy.us[i] - self.policy.K[i] @ dx
        return self.joints.torques(u, x_ref, v_ref)
