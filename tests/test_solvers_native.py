"""The native (compiled C) backward pass against the numpy reference of rh5opt.solvers.

The oracle is the Python solvers (numpy throughout), which tests/test_solvers.py checks
against KKT solutions and Crocoddyl 3.2; the kernel runs inside their loop through the
harness of tests/kernel_solvers.py. Both run the same algorithm; only the rounding
differs (BLAS/LAPACK vs hand-written loops), so:

- one backward pass on the same data: value function, gains, Q-function and expected
  improvement agree to 1e-12 relative (normalized by the largest entry of each quantity);
  failures (Cholesky, box QP, non-finite value function) happen at the same knot;
- the box QP alone: same free/clamped sets and iteration counts, minimizer to 1e-12;
- whole solves on the problems of tests/test_solvers.py: the same iterations, step
  lengths, regularization and status, and costs to 1e-11 relative at every iteration.
  The exception is plain DDP on the talos arm from an infeasible guess, which amplifies
  rounding: there perturbing the guess by 1e-15 relative moves the costs by 1.4e-10 and
  Crocoddyl's costs differ from the Python path's by 2e-9, so native and python agree to
  1e-8 (the Crocoddyl tolerance of tests/test_solvers.py), with identical step lengths.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from rh5opt.util import fallbacks
from rh5opt.codegen.compiler import find_compiler
from rh5opt.solvers import DDP, FDDP, BoxFDDP, KnotDerivatives, make_solver, solve_box_qp
from rh5opt.solvers.box_qp import BoxQPFailure, solve_box_qp_native
from rh5opt.solvers.crocoddyl_adapter import CrocoddylProblem
from rh5opt.solvers.ddp import BackwardFailure
from rh5opt.runtime import NativeFallbackWarning, NativeUnavailable, load_library
from rh5opt.runtime import library as library_module
from rh5opt.runtime.library import ABI_VERSION, source_text

from .kernel_solvers import kernel_solver, linearized
from .test_solvers import LQProblem, arm_reaching_problem, unicycle_problem

PASS_RTOL = 1e-12  # one backward pass, native vs python
SOLVE_RTOL = 1e-11  # per-iteration cost of whole solves

MIXED_NUS = [3, 0, 5, 5, 1, 0, 4, 2, 5, 3, 0, 6]  # nu = 0 knots are impulses


def _rel(a, b) -> float:
    """max |a - b| / max |b| over lists of arrays (0 if both are all zero)."""
    a = np.concatenate([np.ravel(x) for x in a]) if len(a) else np.zeros(0)
    b = np.concatenate([np.ravel(x) for x in b]) if len(b) else np.zeros(0)
    scale = np.abs(b).max(initial=0.0)
    diff = np.abs(a - b).max(initial=0.0)
    return diff / scale if scale > 0 else diff


def _bounded_lq(seed: int, half_width: float, nus=MIXED_NUS) -> LQProblem:
    """A random LQ problem with box bounds on all knots but two (one unbounded, one with
    only infinite bounds, which box-FDDP treats as unbounded too)."""
    lq = LQProblem(T=len(nus), nx=6, seed=seed, nus=nus)
    rng = np.random.default_rng(seed + 100)
    lq.u_lb = [-half_width * rng.uniform(0.5, 1.5, n) for n in lq.nus]
    lq.u_ub = [half_width * rng.uniform(0.5, 1.5, n) for n in lq.nus]
    lq.u_lb[3] = lq.u_ub[3] = None
    lq.u_lb[8], lq.u_ub[8] = np.full(5, -np.inf), np.full(5, np.inf)
    return lq


def _pair(problem, solver_cls, *, feasible: bool, preg: float, seed: int = 7, **settings):
    """The reference solver and the same solver on the C kernel, linearized at the same
    random trajectory."""
    rng = np.random.default_rng(seed)
    xs = [rng.standard_normal(problem.nx) for _ in range(problem.T + 1)]
    us = [0.3 * rng.standard_normal(n) for n in problem.nus]
    return [linearized(cls(problem, **settings), xs, us, feasible=feasible, preg=preg)
            for cls in (solver_cls, kernel_solver(solver_cls))]


def _assert_same_pass(py, nat) -> None:
    ctrl = [t for t, n in enumerate(py.nus) if n]
    quantities = {
        "Vx": (nat.Vx, py.Vx),
        "Vxx": (nat.Vxx, py.Vxx),
        "k": ([nat.k[t] for t in ctrl], [py.k[t] for t in ctrl]),
        "K": ([nat.K[t] for t in ctrl], [py.K[t] for t in ctrl]),
        "Quuk": ([nat.Quuk[t] for t in ctrl], [py.Quuk[t] for t in ctrl]),
        "Qu": ([nat.Qu[t] for t in ctrl], [py.Qu[t] for t in ctrl]),
        "Quu": ([nat.Quu[t] for t in ctrl], [py.Quu[t] for t in ctrl]),
        "Qxu": ([nat.Qxu[t] for t in ctrl], [py.Qxu[t] for t in ctrl]),
        "Q": ([w.Q for w in nat._work], [w.Q for w in py._work]),
    }
    for name, (a, b) in quantities.items():
        assert _rel(a, b) < PASS_RTOL, (name, _rel(a, b))
    d_py, d_nat = py._prepare_expected_improvement(), nat._prepare_expected_improvement()
    np.testing.assert_allclose(d_nat, d_py, rtol=PASS_RTOL, atol=0.0)


# ----------------------------------------------------------------- one backward pass
@pytest.mark.parametrize("feasible", [False, True])
@pytest.mark.parametrize("solver_cls", [DDP, FDDP])
def test_backward_pass_matches_python_with_mixed_control_sizes(solver_cls, feasible):
    lq = LQProblem(T=len(MIXED_NUS), nx=7, seed=3, nus=MIXED_NUS)
    py, nat = _pair(lq, solver_cls, feasible=feasible, preg=1e-6)
    py.backward_pass()
    nat.backward_pass()
    _assert_same_pass(py, nat)
    # A half step: its model has FDDP's trial-dependent gap term (native: rh5_gap_model).
    for alpha in (0.5, 1.0):
        costs = [s._forward_pass(alpha) for s in (py, nat)]
        assert costs[1] == pytest.approx(costs[0], rel=PASS_RTOL)
        assert _rel(nat.xs_try, py.xs_try) < PASS_RTOL
        np.testing.assert_allclose(nat._expected_improvement(), py._expected_improvement(),
                                   rtol=PASS_RTOL, atol=0.0)


@pytest.mark.parametrize("nx, nus", [(1, [0]), (1, [1, 3]), (2, [0, 0, 1]), (9, [9, 0, 17]),
                                     (16, [8, 16, 1]), (23, [5, 31, 0, 2])])
def test_backward_pass_matches_python_at_tile_edge_sizes(nx, nus):
    """Sizes below, at and across the register tiles of the C kernels (4 or 8 rows, 8
    columns), with and without the box QP."""
    lq = LQProblem(T=len(nus), nx=nx, seed=len(nus) + nx, nus=nus)
    for solver_cls in (FDDP, BoxFDDP):
        if solver_cls is BoxFDDP:
            lq.u_lb = [-0.2 * np.ones(n) for n in nus]
            lq.u_ub = [0.2 * np.ones(n) for n in nus]
        for feasible in (False, True):
            py, nat = _pair(lq, solver_cls, feasible=feasible, preg=1e-7)
            py.backward_pass()
            nat.backward_pass()
            _assert_same_pass(py, nat)


@pytest.mark.parametrize("feasible", [False, True])
@pytest.mark.parametrize("half_width, active", [(0.05, True), (100.0, False)])
def test_box_fddp_backward_pass_matches_python(half_width, active, feasible):
    """Tight bounds make the box QPs clamp controls (feasible iterate only: before, box-FDDP
    uses the plain gains); wide ones take the QP's interior shortcut. Two passes in a row:
    the second warm-starts each QP with the first's k, as Crocoddyl."""
    lq = _bounded_lq(seed=5, half_width=half_width)
    py, nat = _pair(lq, BoxFDDP, feasible=feasible, preg=1e-8)
    for _ in range(2):
        py.backward_pass()
        nat.backward_pass()
        _assert_same_pass(py, nat)
    clamped = sum(int(np.count_nonzero(py.Qu[t] == 0.0)) for t in range(lq.T) if lq.nus[t])
    assert (clamped > 0) == (active and feasible)  # the case does exercise what it says


class _OddLayouts(LQProblem):
    """The LQ derivatives in the layouts a code generator may return: Fortran-ordered Fz and
    Lzz (CasADi stores matrices column by column), strided Lz views, one plain list."""

    def calc_diff_all(self, xs, us):
        D = super().calc_diff_all(xs, us)
        Fz = [np.asfortranarray(F) for F in D.Fz]
        Lzz = [np.asfortranarray(H) if k % 2 else H for k, H in enumerate(D.Lzz)]
        Lz = [np.repeat(g, 2)[::2] for g in D.Lz]
        Lz[4] = Lz[4].tolist()
        Fz[2] = np.repeat(D.Fz[2], 2, axis=1)[:, ::2]  # every other column of a buffer
        return KnotDerivatives(xnext=D.xnext, cost=D.cost, Fz=Fz, Lz=Lz, Lzz=Lzz)


@pytest.mark.parametrize("python_gather", [False, True])
def test_native_reads_fortran_ordered_and_strided_derivatives(python_gather):
    """Also with the arrays' pointers read in Python (the library built without Python's
    headers) instead of through the buffer protocol in C."""
    reference = LQProblem(T=len(MIXED_NUS), nx=5, seed=11, nus=MIXED_NUS)
    odd = _OddLayouts(T=len(MIXED_NUS), nx=5, seed=11, nus=MIXED_NUS)
    py, _ = _pair(reference, FDDP, feasible=False, preg=1e-9)
    _, nat = _pair(odd, FDDP, feasible=False, preg=1e-9)
    if python_gather:
        nat.use_library(dataclasses.replace(load_library(), gather=None))
    assert not nat.derivs.Fz[0].flags.c_contiguous and nat.derivs.Lz[0].strides == (16,)
    py.backward_pass()
    nat.backward_pass()
    _assert_same_pass(py, nat)


def test_portable_build_without_python_headers(tmp_path):
    """The last resort of the loader: plain -O3 (SSE2 on x86-64, 2-double vectors) and no
    Python headers (pointers read in Python). Built here into a fresh cache directory."""
    cc, reason = find_compiler()
    assert cc is not None, reason
    (variant,) = [v for v in library_module._variants(cc, source_text(), tmp_path)
                  if v.flags == library_module.FLAG_CHOICES[-1] and not v.with_python]
    seconds = library_module._ensure_built(variant, cc, source_text())
    assert seconds > 0 and variant.entry.problem({"abi": ABI_VERSION, "with_python": False}) is None
    portable = library_module._open(variant, cc, seconds)
    assert portable.gather is None
    lq = _bounded_lq(seed=5, half_width=0.05)
    py, nat = _pair(lq, BoxFDDP, feasible=True, preg=1e-8)
    nat.use_library(portable)
    for _ in range(2):
        py.backward_pass()
        nat.backward_pass()
        _assert_same_pass(py, nat)


def test_derivatives_of_wrong_shape_are_rejected_by_name():
    class Wrong(LQProblem):
        def calc_diff_all(self, xs, us):
            D = super().calc_diff_all(xs, us)
            D.Fz[3] = D.Fz[3][:, :-1]
            return D

    _, nat = _pair(Wrong(T=len(MIXED_NUS), nus=MIXED_NUS), FDDP, feasible=False, preg=1e-9)
    with pytest.raises(ValueError, match=r"Fz\[3\] has shape \(4, 8\), expected \(4, 9\)"):
        nat.backward_pass()


class _Indefinite(LQProblem):
    """Luu of one knot strongly negative definite: Quu + preg I is not positive definite
    until preg > ~100, so the solvers must raise the regularization many times."""

    def __init__(self, knot: int, **kw) -> None:
        super().__init__(**kw)
        n = self.nx
        self.H[knot][n:, n:] -= 100.0 * np.eye(self.nus[knot])
        self.knot = knot


@pytest.mark.parametrize("solver_cls", [FDDP, BoxFDDP])
def test_cholesky_failure_at_the_same_knot(solver_cls):
    problem = _Indefinite(knot=6, T=len(MIXED_NUS), seed=2, nus=MIXED_NUS)
    if solver_cls is BoxFDDP:
        problem.u_lb = [-10.0 * np.ones(n) for n in problem.nus]
        problem.u_ub = [10.0 * np.ones(n) for n in problem.nus]
    for feasible in (False, True):  # plain gains / (box-FDDP) box QP
        py, nat = _pair(problem, solver_cls, feasible=feasible, preg=1e-3)
        for s in (py, nat):
            with pytest.raises(BackwardFailure, match="at knot 6"):
                s.backward_pass()
        assert nat.kernel.failed_knot == 6
        # The knots after 6 were processed (and their k updated) identically.
        later = [t for t in range(7, problem.T) if problem.nus[t]]
        assert _rel([nat.k[t] for t in later], [py.k[t] for t in later]) < PASS_RTOL
        assert _rel(nat.Vxx[7:], py.Vxx[7:]) < PASS_RTOL


def test_non_finite_value_function_fails_at_the_terminal_knot():
    class Huge(LQProblem):
        def calc_diff_all(self, xs, us):
            D = super().calc_diff_all(xs, us)
            D.Lzz[-1] = D.Lzz[-1] * 1e31
            return D

    py, nat = _pair(Huge(), FDDP, feasible=True, preg=0.0)
    for s in (py, nat):
        with pytest.raises(BackwardFailure, match="non-finite value function"):
            s.backward_pass()
    assert "terminal knot" in nat.kernel.failure_message


# --------------------------------------------------------------------------- box QP
@pytest.mark.parametrize("seed", range(40))
def test_native_box_qp_matches_python(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    M = rng.standard_normal((n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    q = 3.0 * rng.standard_normal(n)
    lb, ub = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
    x_init = [np.zeros(n), rng.standard_normal(n), lb.copy()][seed % 3]  # inside, out, on
    reg = 1e-3 if seed % 4 == 3 else 0.0
    ref = solve_box_qp(H, q, lb, ub, x_init, reg=reg)
    sol = solve_box_qp_native(H, q, lb, ub, x_init, reg=reg)
    assert sol.iterations == ref.iterations
    np.testing.assert_array_equal(sol.free, ref.free)
    np.testing.assert_array_equal(sol.clamped, ref.clamped)
    np.testing.assert_allclose(sol.x, ref.x, rtol=0, atol=PASS_RTOL * max(1.0, np.abs(ref.x).max()))
    if ref.free.size:
        np.testing.assert_allclose(sol.chol_free, ref.chol_free, rtol=0,
                                   atol=PASS_RTOL * np.abs(ref.chol_free).max())


def test_native_box_qp_reports_an_indefinite_hessian():
    H = np.diag([1.0, -1.0])
    with pytest.raises(BoxQPFailure, match="not positive definite"):
        solve_box_qp(H, np.ones(2), -np.ones(2), np.ones(2), np.zeros(2))
    with pytest.raises(BoxQPFailure, match="not positive definite"):
        solve_box_qp_native(H, np.ones(2), -np.ones(2), np.ones(2), np.zeros(2))


# ------------------------------------------------------------------- whole solves
def _solve_both(solver_cls, problem, xs=None, us=None, max_iter=100, **settings):
    return [cls(problem, **settings).solve(xs, us, max_iter=max_iter)
            for cls in (solver_cls, kernel_solver(solver_cls))]


def _assert_same_solve(py, nat, rtol: float = SOLVE_RTOL) -> None:
    assert nat.status == py.status and nat.iterations == py.iterations, (nat.status, py.status)
    assert [r.steplength for r in nat.log] == [r.steplength for r in py.log]
    assert [r.preg for r in nat.log] == [r.preg for r in py.log]
    assert [r.n_backward for r in nat.log] == [r.n_backward for r in py.log]
    assert [r.is_feasible for r in nat.log] == [r.is_feasible for r in py.log]
    np.testing.assert_allclose([r.cost for r in nat.log], [r.cost for r in py.log],
                               rtol=rtol, atol=0.0)
    for field in ("dV_expected", "stop"):  # the model, gap terms of infeasible trials included
        ours, theirs = [getattr(r, field) for r in nat.log], [getattr(r, field) for r in py.log]
        np.testing.assert_allclose(ours, theirs, rtol=rtol,
                                   atol=rtol * np.abs(theirs).max(initial=0.0), err_msg=field)
    assert _rel(nat.us, py.us) < 1e3 * rtol
    assert _rel(nat.xs, py.xs) < 1e3 * rtol


@pytest.mark.parametrize("solver_cls", [DDP, FDDP, BoxFDDP])
def test_lq_solves_are_identical(solver_cls):
    lq = _bounded_lq(seed=1, half_width=0.3) if solver_cls is BoxFDDP else LQProblem(
        T=len(MIXED_NUS), seed=1, nus=MIXED_NUS)
    py, nat = _solve_both(solver_cls, lq)
    _assert_same_solve(py, nat)
    assert py.converged


def test_regularization_increase_path_is_identical():
    """Many failed factorizations (preg from 1e-9 to 1e3) before the first step."""
    problem = _Indefinite(knot=6, T=len(MIXED_NUS), seed=2, nus=MIXED_NUS)
    py, nat = _solve_both(FDDP, problem)
    assert py.log[0].n_backward > 5
    _assert_same_solve(py, nat)


def test_unicycle_box_fddp_solves_are_identical():
    T = 30
    problem = CrocoddylProblem(unicycle_problem(T, 0.3))
    xs = [problem.x0.copy() for _ in range(T + 1)]
    us = [np.zeros(2) for _ in range(T)]
    py, nat = _solve_both(BoxFDDP, problem, xs, us, th_stop=1e-9)
    _assert_same_solve(py, nat)


@pytest.mark.parametrize(
    "robot, fraction, solver_cls",
    [("kinova", 0.2, FDDP), ("kinova", 0.2, BoxFDDP), ("talos_arm", 1.0, DDP),
     ("kinova", 0.1, BoxFDDP)],  # the last one ends at the regularization limit
)
def test_arm_reaching_solves_are_identical(robot, fraction, solver_cls):
    shooting, xs, us, _, _ = arm_reaching_problem(robot, 50, fraction)
    py, nat = _solve_both(solver_cls, CrocoddylProblem(shooting), xs, us, th_stop=1e-7)
    _assert_same_solve(py, nat, rtol=1e-8 if solver_cls is DDP else SOLVE_RTOL)
    assert py.status == ("regularization_limit" if fraction == 0.1 else "converged")


# ------------------------------------------------------------- choosing the solver
def test_the_factory_gives_the_reference_where_no_c_view_is_offered():
    """A problem without ``native()`` (numpy test problems, Crocoddyl's) is solved by the
    Python reference, without a warning (nothing fell back); C asked for is an error that
    says why; names are checked."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solver = make_solver(LQProblem())
    assert type(solver) is BoxFDDP and solver.implementation == "python"
    assert type(make_solver(LQProblem(), kind="ddp")) is DDP
    with pytest.raises(NativeUnavailable, match="LQProblem has no native view"):
        make_solver(LQProblem(), implementation="c")
    with pytest.raises(ValueError, match="solver implementation 'C'.*'c'"):
        make_solver(LQProblem(), implementation="C")
    with pytest.raises(ValueError, match="solver 'box_fddp'.*'box-fddp'"):
        make_solver(LQProblem(), kind="box_fddp")
    with pytest.raises(TypeError, match="unknown solver settings: th_stp"):
        make_solver(LQProblem(), th_stp=1e-3)


@pytest.mark.filterwarnings("default::rh5opt.runtime.library.NativeFallbackWarning")
def test_no_compile_leaves_the_reference(monkeypatch):
    monkeypatch.setenv("RH5OPT_NO_COMPILE", "1")
    monkeypatch.setattr(library_module, "_loaded", None)
    fallbacks.forget_said()  # (also done before every test: tests/conftest.py)
    with pytest.raises(NativeUnavailable, match="RH5OPT_NO_COMPILE"):
        kernel_solver(FDDP)(LQProblem())
    assert FDDP(LQProblem()).solve().converged


_CHILD = textwrap.dedent("""
    import json, warnings
    import numpy as np
    from rh5opt.solvers import FDDP
    from rh5opt.runtime import library
    from rh5opt.runtime.library import NativeUnavailable
    from tests.kernel_solvers import kernel_solver
    from tests.test_solvers import LQProblem
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            solver, backend, reasons = kernel_solver(FDDP)(LQProblem()), "native", []
        except NativeUnavailable as exc:
            solver, backend, reasons = FDDP(LQProblem()), "python", [str(exc)]
    lib = library._loaded
    print(json.dumps({
        "backend": backend,
        "warnings": [str(w.message) for w in caught] + reasons,
        "compiled": None if lib is None else lib.compiled_seconds,
        "path": None if lib is None else str(lib.path),
        "cost": solver.solve().cost,
    }))
""")


def _child(env_changes: dict, cwd) -> dict:
    env = {**os.environ, **env_changes}
    env.pop("RH5OPT_NO_COMPILE", None)
    done = subprocess.run([sys.executable, "-c", _CHILD], check=False, env=env,
                          capture_output=True, text=True, cwd=cwd)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def test_compiled_once_cached_rebuilt_when_corrupt_and_skipped_without_compiler(tmp_path):
    """In fresh processes with an empty cache directory: the first compiles, the second
    loads the cached library, a corrupted library is rebuilt, and without a compiler the
    solver falls back to python (warning), with the same result."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {"RH5OPT_CACHE_DIR": str(tmp_path / "cache")}
    first = _child(env, repo)
    assert first["backend"] == "native" and first["compiled"] > 0 and not first["warnings"]
    assert first["path"].startswith(str(tmp_path / "cache" / "runtime"))
    second = _child(env, repo)
    assert second["compiled"] is None and second["path"] == first["path"]
    with open(first["path"], "r+b") as fh:  # flip a byte in the middle of the library
        fh.seek(os.path.getsize(first["path"]) // 2)
        byte = fh.read(1)
        fh.seek(-1, os.SEEK_CUR)
        fh.write(bytes([byte[0] ^ 0xFF]))
    third = _child(env, repo)
    assert third["compiled"] > 0 and third["path"] == first["path"]
    none = _child({**env, "CC": str(tmp_path / "no-such-cc"), "RH5OPT_CACHE_DIR":
                   str(tmp_path / "empty")}, repo)
    assert none["backend"] == "python" and "no-such-cc" in none["warnings"][0]
    assert none["cost"] == pytest.approx(first["cost"], rel=SOLVE_RTOL)


def test_shipped_source_matches_the_loader():
    """The C source is package data and declares the ABI version the loader expects."""
    assert f"#define RH5_RUNTIME_ABI_VERSION {ABI_VERSION}\n" in source_text()
    lib = load_library()
    assert lib.kernels.rh5_runtime_abi_version() == ABI_VERSION
    assert lib.gather is not None  # Python's headers are installed here: the fast path


@pytest.mark.filterwarnings("default::rh5opt.runtime.library.NativeFallbackWarning")
def test_dropping_march_native_warns_with_the_cause_and_cost(tmp_path, monkeypatch):
    """A compiler that rejects -march=native gets the -O3 build, and the user is told."""
    fallbacks.forget_said()  # (also done before every test: tests/conftest.py)
    monkeypatch.setattr(library_module, "_loaded", None)
    monkeypatch.setattr(library_module, "_failures", {})
    monkeypatch.setenv("RH5OPT_CACHE_DIR", str(tmp_path / "cache"))
    real = library_module.compile_runtime

    def picky(cc, output, flags):
        if "-march=native" in flags:
            raise library_module.CompileError("C compiler failed (exit 1): cc ...\n"
                                              "cc: error: unrecognized -march=native")
        real(cc, output, flags)

    monkeypatch.setattr(library_module, "compile_runtime", picky)
    with pytest.warns(NativeFallbackWarning, match=r"without -march=native.*unrecognized.*"
                                                   r"1\.7x slower"):
        lib = library_module.load_library()
    assert lib.flags == ("-O3",)


@pytest.mark.filterwarnings("default::rh5opt.runtime.library.NativeFallbackWarning")
def test_knot_functions_drop_march_native_where_the_compiler_rejects_it(monkeypatch):
    """The knot functions' -march=native is probed; a compiler without it gets -O1 alone,
    with one warning naming the cause and the cost; with it, the tuned flags are used and
    their libraries are keyed by the CPU."""
    from rh5opt.knots import compiled as evaluator
    from rh5opt.codegen import compiler

    fallbacks.forget_said()  # (also done before every test: tests/conftest.py)
    cc, _ = compiler.find_compiler()
    assert compiler.flags_error(cc, evaluator.KNOT_FLAGS) is None  # gcc/clang here take it
    assert evaluator.knot_flags() == evaluator.KNOT_FLAGS
    assert "machine" in compiler.machine_fields(evaluator.KNOT_FLAGS)
    assert compiler.machine_fields(evaluator.PORTABLE_KNOT_FLAGS) == {}
    assert compiler.flags_error(cc, ("-mno-such-flag-here",)) is not None

    monkeypatch.setattr(evaluator, "flags_error", lambda cc, flags: "cc: error: unrecognized -march=native")
    with pytest.warns(NativeFallbackWarning, match=r"without -march=native.*unrecognized.*10 % slower"):
        assert evaluator.knot_flags() == evaluator.PORTABLE_KNOT_FLAGS
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert evaluator.knot_flags() == evaluator.PORTABLE_KNOT_FLAGS  # warned once
