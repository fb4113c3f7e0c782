"""Time the backward pass, native vs python (and Crocoddyl's, if installed).

Run ``python -m rh5opt.peers.kernel_benchmark`` (options: ``--T``, ``--ndx``, ``--nu``,
``--repeats``). The problem is random and linear-quadratic with the sizes of RH5 walking
(default T 113, ndx 42, nu 15, every 20th knot an impulse with nu 0); only sizes matter
for the cost of a backward pass, except for box-FDDP, where the bounds are chosen so that
the box QPs of most knots clamp some controls. Times are the minimum over repeats of the
CPU time of the calling thread (``time.thread_time``), which ignores other processes on a
busy machine; the compile time is wall-clock, into an empty temporary cache directory.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from rh5opt.solvers.problem import KnotDerivatives


class RandomKnots:
    """A random time-varying linear-quadratic chain of knots (the KnotProblem protocol)."""

    def __init__(self, T: int, ndx: int, nus: list[int], seed: int = 0,
                 bound: float | None = None) -> None:
        rng = np.random.default_rng(seed)
        self.T, self.nx, self.ndx, self.nus = T, ndx, ndx, list(nus)
        self.x0 = rng.standard_normal(ndx)
        self.Fz = [np.hstack([np.eye(ndx) + 0.05 * rng.standard_normal((ndx, ndx)),
                              0.1 * rng.standard_normal((ndx, n))]) for n in self.nus]
        self.c = [0.01 * rng.standard_normal(ndx) for _ in range(T)]
        self.H, self.h = [], []
        for n in self.nus + [0]:
            M = rng.standard_normal((ndx + n, ndx + n))
            self.H.append(M @ M.T / (ndx + n) + np.eye(ndx + n))
            self.h.append(rng.standard_normal(ndx + n))
        if bound is None:
            self.u_lb = self.u_ub = None
        else:
            self.u_lb = [-bound * np.ones(n) for n in self.nus]
            self.u_ub = [bound * np.ones(n) for n in self.nus]

    def integrate(self, x, dx):
        return x + dx

    def difference(self, x0, x1):
        return x1 - x0

    def _z(self, k, x, u):
        return x if k == self.T else np.concatenate([x, u])

    def calc_knot(self, k, x, u):
        z = self._z(k, x, u)
        cost = 0.5 * z @ self.H[k] @ z + self.h[k] @ z
        return (None if k == self.T else self.Fz[k] @ z + self.c[k]), cost

    def calc_all(self, xs, us):
        out = [self.calc_knot(k, xs[k], us[k] if k < self.T else None) for k in range(self.T + 1)]
        return [o[0] for o in out[:-1]], np.array([o[1] for o in out])

    def calc_diff_all(self, xs, us):
        xnext, cost = self.calc_all(xs, us)
        Lz = [self.H[k] @ self._z(k, xs[k], us[k] if k < self.T else None) + self.h[k]
              for k in range(self.T + 1)]
        return KnotDerivatives(xnext=xnext, cost=cost, Fz=self.Fz, Lz=Lz, Lzz=self.H)


def _best(f, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.thread_time()
        f()
        best = min(best, time.thread_time() - t0)
    return best


def time_backward(solver_cls, problem, implementation: str, feasible: bool, repeats: int) -> float:
    """Seconds per backward pass (all knots) at a random trajectory: of the Python
    reference ``solver_cls`` (``implementation="python"``) or of the runtime's kernel
    (``"native"``, :class:`~rh5opt.runtime.backward.NativeBackwardPass`) on the same
    linearization, with the settings ``solver_cls`` would give it."""
    from rh5opt.solvers import BoxFDDP, FDDP
    from rh5opt.solvers.box_qp import BoxQPSettings
    from rh5opt.solvers.problem import bounded_knots

    rng = np.random.default_rng(1)
    solver = solver_cls(problem)
    solver.xs = [rng.standard_normal(problem.nx) for _ in range(problem.T + 1)]
    solver.us = [np.zeros(n) for n in problem.nus]
    solver.is_feasible = feasible
    solver.preg = solver.dreg = 1e-9
    solver.calc_diff()
    if implementation == "python":
        solver.backward_pass()
        return _best(solver.backward_pass, repeats)
    from rh5opt.runtime.arrays import pack_bounds
    from rh5opt.runtime.backward import NativeBackwardPass

    ndx, nus = problem.ndx, list(problem.nus)
    kernel = NativeBackwardPass(problem.T, ndx, nus, [np.zeros((ndx + n, ndx + n)) for n in nus],
                                [np.zeros(ndx + n) for n in nus])
    settings: dict = {"gap_terms": issubclass(solver_cls, FDDP)}
    if issubclass(solver_cls, BoxFDDP):
        kernel.set_bounds(pack_bounds(nus, bounded_knots(problem.u_lb, problem.u_ub, problem.T),
                                      problem.u_lb, problem.u_ub))
        settings["box"] = dict(vars(BoxQPSettings()))  # the kernel's box dict: its fields

    def run():
        kernel.run(solver.derivs, solver.fs, solver.us, solver.preg, not feasible, **settings)

    run()
    return _best(run, repeats)


def clamped_fraction(problem) -> float:
    """Fraction of the controls that box-FDDP's QPs clamp at the benchmark's trajectory
    (us = 0, bounds +-bound: the unconstrained steps of this random problem are O(1))."""
    from rh5opt.solvers import BoxFDDP

    rng = np.random.default_rng(1)
    solver = BoxFDDP(problem)
    solver.xs = [rng.standard_normal(problem.nx) for _ in range(problem.T + 1)]
    solver.us = [np.zeros(n) for n in problem.nus]
    solver.is_feasible, solver.preg = True, 1e-9
    solver.calc_diff()
    solver.backward_pass()
    controls = [solver.Qu[t] for t in range(problem.T) if problem.nus[t]]
    return float(np.mean(np.concatenate(controls) == 0.0))


def compile_seconds() -> float:
    """Wall-clock time of compiling the kernels in a fresh process and cache directory."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "RH5OPT_CACHE_DIR": cache}
        env.pop("RH5OPT_NO_COMPILE", None)
        code = ("from rh5opt.runtime import load_library; "
                "print(load_library().compiled_seconds)")
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, check=True)
        return float(done.stdout.split()[-1])


def crocoddyl_backward(T: int, ndx: int, nu: int, repeats: int) -> dict[str, float]:
    """Seconds per backwardPass of Crocoddyl's solvers on its LQR model of the same sizes."""
    try:
        import crocoddyl
    except ImportError:
        return {}
    model = crocoddyl.ActionModelLQR(ndx, nu, False)
    problem = crocoddyl.ShootingProblem(np.zeros(ndx), [model] * T, model)
    problem.nthreads = 1
    out = {}
    for name in ("SolverFDDP", "SolverBoxFDDP"):
        solver = getattr(crocoddyl, name)(problem)
        solver.setCandidate([np.ones(ndx)] * (T + 1), [np.ones(nu)] * T, False)
        solver.calcDiff()
        out[name] = _best(solver.backwardPass, repeats)
    return out


def main(argv: list[str] | None = None) -> None:
    from rh5opt.solvers import FDDP, BoxFDDP
    from rh5opt.runtime import load_library

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--T", type=int, default=113)
    parser.add_argument("--ndx", type=int, default=42)
    parser.add_argument("--nu", type=int, default=15)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args(argv)
    T, ndx, nu, reps = args.T, args.ndx, args.nu, args.repeats
    nus = [0 if k % 20 == 10 else nu for k in range(T)]
    lib = load_library()
    print(f"native library: {lib.path.name} ({' '.join(lib.flags)}; {lib.compiler})")
    print(f"compile time (fresh cache): {compile_seconds():.2f} s")
    print(f"T = {T}, ndx = {ndx}, nu = {nu} ({nus.count(0)} knots with nu = 0); "
          f"microseconds per knot")
    free = RandomKnots(T, ndx, nus)
    cases = [
        ("FDDP, infeasible (gap terms)", FDDP, free, False),
        ("FDDP, feasible", FDDP, free, True),
        ("BoxFDDP, infeasible (plain gains)", BoxFDDP, RandomKnots(T, ndx, nus, bound=1.0), False),
    ]
    for bound in (1.0, 0.5, 0.2):
        boxed = RandomKnots(T, ndx, nus, bound=bound)
        cases.append((f"BoxFDDP, feasible, {100 * clamped_fraction(boxed):.0f} % of u clamped",
                      BoxFDDP, boxed, True))
    for label, cls, problem, feasible in cases:
        times = {b: time_backward(cls, problem, b, feasible, reps) for b in ("python", "native")}
        print(f"  {label:40s} python {1e6 * times['python'] / T:6.1f}   native "
              f"{1e6 * times['native'] / T:6.1f}   ({times['python'] / times['native']:.1f}x)")
    for name, seconds in crocoddyl_backward(T, ndx, nu, reps).items():
        print(f"  {'Crocoddyl ' + name + ' (LQR, no bounds)':40s} "
              f"{'':13s}{1e6 * seconds / T:6.1f}")


if __name__ == "__main__":
    main()
