"""``rh5opt export-c``: the exported C99 solver builds with its Makefile and the system C
compiler in a bare environment, links only libc/libm, takes the iterations of the numpy
reference solve and reaches its cost to 1e-9 relative and its states to 1e-9 (oracle:
``BoxFDDP`` (the Python reference): its backward pass, box QP, line search and rollout are numpy,
over the knots' compiled derivatives, whose assembly tests/test_derivatives_native.py checks
against numpy; the default backend would be the very C solver the export is made of),
and two instances in two threads give what each gives alone. A hard case's program (the C
outer loop) reaches the Python outer loop's optimum: same status, outer and inner
iterations, cost to 1e-9 relative. Unsupported features are refused by name.

The compiler is rh5opt's own (:func:`rh5opt.codegen.compiler.find_compiler`: ``$CC``, else
cc/gcc/clang on PATH), passed to make as ``CC``; the tests skip only where it finds none
(the reason is its own). Where a compiler exists, the export's documented build (``make``,
found as ``$MAKE`` or on PATH) is what is checked: no make there is a failure, not a skip.

Kept cheap: the 7-knot tiny biped (tests/data/tiny-biped.toml); ``make asan`` (~1 min of
CPU) is run for the report, not here.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rh5opt.case.schema import Case, load_case
from rh5opt.cli import main
from rh5opt.codegen.compiler import find_compiler
from rh5opt.compiled import CompiledProblem
from rh5opt.export.c_solver import ExportError, export_c
from rh5opt.solvers import BoxFDDP

TINY = Path(__file__).parent / "data" / "tiny-biped.toml"

COMPILER, NO_COMPILER = find_compiler()
pytestmark = pytest.mark.skipif(COMPILER is None, reason=f"no C compiler: {NO_COMPILER}")
#: Tolerances against the numpy reference: cost (relative) and states (absolute), as
#: tests/test_solver_whole.py holds the runtime's own C solve to.
COST_RTOL = STATE_ATOL = 1e-9
#: A bare environment: the exported program needs nothing of the caller's.
BARE = {"PATH": "/usr/bin:/bin"}


def _make() -> str:
    found = os.environ.get("MAKE") or shutil.which("make")
    if not found:
        pytest.fail(f"a C compiler ({shlex.join(COMPILER.command)}) is here but no make "
                    "($MAKE unset, none on PATH): the export's documented build cannot be checked")
    return found


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tiny-c")
    assert main(["export-c", str(TINY), "--out", str(out)]) == 0
    done = subprocess.run([_make(), "-j2", "-C", str(out), f"CC={shlex.join(COMPILER.command)}",
                           "solve", "threads_check"], env=BARE, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def python_solve():
    case = load_case(TINY)
    problem = case.build()
    ev = CompiledProblem(problem, verbose=False)
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    solver = BoxFDDP(ev, th_stop=case.solver.th_stop)
    return solver.solve(xs, us, max_iter=case.solver.max_iter, init_reg=case.solver.init_reg)


def _last_line(stdout: str) -> dict:
    last = stdout.strip().splitlines()[-1]
    return dict(item.split("=", 1) for item in last.split())


def test_exported_solver_matches_the_python_solve(exported, python_solve):
    run = subprocess.run(["./solve"], cwd=exported, capture_output=True, text=True, env=BARE)
    assert run.returncode == 0, run.stdout + run.stderr
    line = _last_line(run.stdout)
    assert set(line) == {"iterations", "cost", "solve_time_s", "status"}
    assert line["status"] == "converged" == python_solve.status
    assert int(line["iterations"]) == python_solve.iterations
    cost = float(line["cost"])
    assert abs(cost - python_solve.cost) <= COST_RTOL * abs(python_solve.cost)
    rows = (exported / "solution.csv").read_text().strip().splitlines()[1:]
    assert len(rows) == len(python_solve.xs)
    nx = python_solve.xs[0].size
    xs = np.array([[float(v) for v in row.split(",")[2:2 + nx]] for row in rows])
    assert np.abs(xs - np.array(python_solve.xs)).max() <= STATE_ATOL


def test_the_exported_knot_functions_are_the_rewrite_rh5opt_compiles(exported):
    """The knot functions' files (built at KNOT_OPT, -O1) are rh5opt.codegen.fastc's rewrite
    of CasADi's code, as rh5opt compiles them in-process: no output checks left, zeros
    cleared in runs, cuts; the manifold's (-O2, where the rewrite does not apply) are
    CasADi's own. The solve above, from these files, takes the Python solve's iterates."""
    knots = sorted(exported.glob("s*_calc.c")) + sorted(exported.glob("s*_diff.c"))
    assert len(knots) >= 4
    for path in knots:
        text = path.read_text()
        assert "if (res[" not in text and "RH5_CUT;" in text, path.name
    assert "memset(" in "".join(p.read_text() for p in knots)
    makefile = (exported / "Makefile").read_text()
    manifold = [line.split()[-1] for line in makefile.splitlines()
                if "$(MANIFOLD_OPT) -c" in line]
    assert manifold
    for name in manifold:
        text = (exported / name).read_text()
        assert "if (res[" in text and "RH5_CUT" not in text, name


def test_one_bump_allocator_for_the_runtime_and_the_export_carries_it(exported):
    """solver.c and outer.c share csrc/arena.h (issue 28) instead of each defining its own
    bump allocator; the runtime's files (the cache key's text) and the exported tree carry
    every csrc header, and the exported runtime objects are rebuilt when one changes (the
    tree above was built with ``make`` from these files)."""
    from rh5opt.runtime.library import SOURCES, runtime_headers, source_dir, source_files

    names = sorted(f.name for f in source_dir().iterdir() if f.name.endswith((".c", ".h")))
    runtime = source_files()
    assert sorted(runtime) == names and "arena.h" in runtime_headers()
    aligning = [n for n, text in runtime.items() if "& ~(int64_t)63" in text]
    assert aligning == ["arena.h"]     # the 64-byte rounding of the allocator: once
    for name in ("solver.c", "outer.c"):
        assert '#include "arena.h"' in runtime[name]
    for name, text in runtime.items():
        assert (exported / name).read_text() == text, name
    makefile = (exported / "Makefile").read_text()
    for source in SOURCES:
        rule = next(line for line in makefile.splitlines() if line.startswith(source[:-2] + ".o:"))
        assert "arena.h" in rule.split(), rule


def test_exported_program_links_only_libc_and_libm(exported):
    ldd = subprocess.run(["ldd", str(exported / "solve")], capture_output=True, text=True)
    assert ldd.returncode == 0
    libraries = {line.split()[0] for line in ldd.stdout.strip().splitlines()}
    assert libraries, ldd.stdout
    allowed = ("linux-vdso.so", "libc.so", "libm.so", "/lib64/ld-linux", "ld-linux")
    assert all(lib.startswith(allowed) for lib in libraries), libraries
    assert any(lib.startswith("libm.so") for lib in libraries)


def test_two_instances_in_two_threads_equal_each_alone(exported):
    run = subprocess.run(["./threads_check"], cwd=exported, capture_output=True, text=True)
    assert run.returncode == 0 and "threads: OK" in run.stdout, run.stdout + run.stderr


def test_nan_warm_start_through_the_c_api_is_an_error_status(exported, tmp_path):
    """A tiny C program: NaN in x0 and in a warm start are refused, the solve then runs."""
    program = tmp_path / "nan.c"
    program.write_text(r'''
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "rh5opt_solver.h"
int main(void) {
    int64_t n = rh5opt_workspace_size();
    rh5_solver *s;
    if (rh5opt_init(malloc(n), n, &s) != 0) return 3;
    double x0[RH5OPT_NX];
    memcpy(x0, rh5opt_x0(), sizeof x0);
    x0[1] = NAN;
    double us[RH5OPT_NU_TOTAL + 1];
    memcpy(us, rh5opt_guess_us(), sizeof(double) * RH5OPT_NU_TOTAL);
    us[0] = INFINITY;
    printf("%d %d %d\n", rh5opt_set_x0(s, x0), rh5opt_warm_start(s, NULL, us, 0),
           rh5opt_solve(s, 3));
    return 0;
}
''')
    objects = sorted(str(p) for p in exported.glob("*.o"))
    binary = tmp_path / "nan"
    subprocess.run([*COMPILER.command, "-std=gnu99", "-O1", f"-I{exported}", "-o", str(binary), str(program),
                    str(exported / "problem.c"), *objects, "-lm"], check=True)
    run = subprocess.run([str(binary)], capture_output=True, text=True)
    assert run.returncode == 0
    x0_status, warm_status, solve_status = map(int, run.stdout.split())
    assert x0_status == -1 and warm_status == -1  # RH5_SOLVER_EINPUT
    assert solve_status in (0, 1)  # the refused inputs left the solver usable


def test_unsupported_features_are_refused_by_name(tmp_path, monkeypatch):
    original = Case.build

    def with_rk4(self, *args, **kwargs):
        problem = original(self, *args, **kwargs)
        problem.knots[1].structure.integrator = "rk4"
        return problem

    monkeypatch.setattr(Case, "build", with_rk4)
    with pytest.raises(ExportError, match="RK4 knots"):
        export_c(TINY, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # refused before anything is written
    monkeypatch.undo()
    (tmp_path / "file").write_text("")
    assert main(["export-c", str(TINY), "--out", str(tmp_path / "file")]) == 2


def test_bench_times_the_exported_solver_beside_rh5opt_and_crocoddyl(exported, capsys):
    """``rh5opt bench CASE --exported DIR``: the exported program's row, with rh5opt's
    iteration count and cost (to 1e-9), its time and ratio; a folder that is no export, or
    the export of another case, is a usage error before any solve."""
    pytest.importorskip("crocoddyl")
    assert main(["bench", str(TINY), "--repeats", "1", "--peer", "corrected",
                 "--exported", str(exported)]) == 0
    out = capsys.readouterr().out
    ours = next(line.split() for line in out.splitlines() if " rh5opt " in f" {line} ")
    row = next(line.split() for line in out.splitlines() if line.lstrip().startswith("exported C"))
    # exported C: thr iters cost Δcost time ratio
    assert row[:2] == ["exported", "C"] and row[2] == "1"
    assert int(row[3]) == int(ours[5])
    assert abs(float(row[4]) - float(ours[6])) <= 1e-9 * abs(float(ours[6])) + 1e-6
    assert float(row[5]) <= 1e-9 and float(row[6]) > 0 and float(row[7]) > 0
    assert main(["bench", str(TINY), "--exported", str(exported.parent)]) == 2
    assert "not an rh5opt export-c directory" in capsys.readouterr().err
    assert main(["bench", "W2", "--exported", str(exported)]) == 2
    assert "not benchmarked here" in capsys.readouterr().err


def _hard_tiny(tmp_path: Path) -> Path:
    hard = tmp_path / "hard.toml"
    urdf = str(TINY.parent / "tiny_biped.urdf")
    hard.write_text(TINY.read_text().replace("[solver]\n", "[solver]\nhard = true\n")
                    .replace('"tiny_biped.urdf"', repr(urdf).replace("'", '"')))
    return hard


def test_a_hard_constrained_case_is_exported_penalized_only_when_asked(tmp_path):
    """The shipped cases default to hard constraints: exporting one writes the C outer loop
    (its constraint functions, the outer problem, the hard main); --no-hard-constraints
    writes the penalized problem, the very files of the case without ``hard``."""
    hard = _hard_tiny(tmp_path)
    info = export_c(hard, tmp_path / "hard")
    assert any(name.endswith("_constraints.c") for name in info.files)
    assert "rh5opt_hard_solve" in (tmp_path / "hard" / "main.c").read_text()
    asked = export_c(TINY, tmp_path / "asked", hard_constraints=True)
    assert sorted(asked.files) == sorted(info.files)
    # `--set` edits the case as `rh5opt solve --set` does: the tiny case made hard exports the
    # hard files; a bad edit is refused by its key before anything is written
    assert main(["export-c", str(TINY), "--set", "solver.hard=true", "--out", str(tmp_path / "set")]) == 0
    assert sorted(p.name for p in (tmp_path / "set").iterdir()) == sorted(
        p.name for p in (tmp_path / "hard").iterdir())
    assert "rh5opt_hard_solve" in (tmp_path / "set" / "main.c").read_text()
    assert main(["export-c", str(TINY), "--set", "solver.hard=maybe", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
    info = export_c(hard, tmp_path / "penalized", hard_constraints=False)
    plain = export_c(TINY, tmp_path / "plain")
    assert info.knots == plain.knots and sorted(info.files) == sorted(plain.files)
    for name in info.files:
        assert (tmp_path / "penalized" / name).read_bytes() == (tmp_path / "plain" / name).read_bytes(), name


def test_the_exported_hard_program_reaches_the_python_hard_optimum(tmp_path):
    """``rh5opt export-c CASE`` of a hard case exports what ``rh5opt solve`` solves: the
    program's result is the Python outer loop's (``implementation="python"``: the
    reference): the same status, outer and inner iterations, cost to 1e-9 relative
    (measured equal), states to 1e-9, the same maximal violation to 1e-12."""
    from rh5opt.compiled.constrained import ConstrainedProblem
    from rh5opt.solvers.augmented_lagrangian import AugmentedLagrangian

    hard = _hard_tiny(tmp_path)
    out = tmp_path / "c"
    assert main(["export-c", str(hard), "--out", str(out), "--max-iter", "200"]) == 0
    done = subprocess.run([_make(), "-j2", "-C", str(out), f"CC={shlex.join(COMPILER.command)}",
                           "solve"], env=BARE, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    run = subprocess.run(["./solve"], cwd=out, capture_output=True, text=True, env=BARE)
    assert run.returncode == 0, run.stdout + run.stderr
    line = _last_line(run.stdout)
    assert set(line) == {"iterations", "cost", "solve_time_s", "status", "outer", "max_violation"}

    case = load_case(hard)
    problem = case.build()
    evaluator = ConstrainedProblem(problem, verbose=False)
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    al = AugmentedLagrangian(evaluator, inner=case.solver.settings(), th_stop=case.solver.th_stop,
                             th_viol=case.solver.constraint_tolerance, implementation="python")
    ref = al.solve(xs, problem.quasi_static_controls(xs), max_iter=200,
                   init_reg=case.solver.init_reg)
    assert line["status"] == ref.status == "converged"
    assert (int(line["outer"]), int(line["iterations"])) == (len(ref.outer), ref.iterations)
    assert abs(float(line["cost"]) - ref.cost) <= COST_RTOL * abs(ref.cost)
    assert float(line["max_violation"]) == pytest.approx(ref.max_violation, rel=1e-12)
    rows = (out / "solution.csv").read_text().strip().splitlines()[1:]
    nx = ref.xs[0].size
    states = np.array([[float(v) for v in row.split(",")[2:2 + nx]] for row in rows])
    assert np.abs(states - np.array(ref.xs)).max() <= STATE_ATOL


def _chained_tiny(tmp_path: Path, hard: bool) -> Path:
    """The tiny biped's step twice in a row (``[sequence] count = 2``); hard: 200 iterations,
    as the hard tiny case needs."""
    text = _hard_tiny(tmp_path).read_text()
    if not hard:
        text = text.replace("hard = true\n", "")
    else:
        text = text.replace("max_iter = 20\n", "max_iter = 200\n")
    path = tmp_path / ("chain-hard.toml" if hard else "chain.toml")
    path.write_text(text + "\n[sequence]\ncount = 2\n")
    return path


@pytest.mark.parametrize("hard", [False, True], ids=["penalized", "hard"])
def test_an_exported_chain_solves_its_problems_as_rh5opt_solve(tmp_path, hard):
    """``rh5opt export-c`` of a chained case writes one program that solves the problems in
    sequence as ``rh5opt solve`` does (:func:`rh5opt.pipeline.solve_parts`, the oracle): per
    problem the same status and iterations (hard: outer iterations too), the cost to 1e-9
    relative, every state (so each problem's final state, the next one's x0) to 1e-9; its
    own quasi-static guess (guess.csv, computed in C from the program's x0) equals Python's
    pseudo-inverse at Python's x0 to 1e-12 relative to the largest torque; the last line sums
    the chain. Problem 1 starting from problem 0's x0 instead (planted) fails the costs."""
    from rh5opt.pipeline import solve_parts

    path = _chained_tiny(tmp_path, hard)
    out = tmp_path / "c"
    assert main(["export-c", str(path), "--out", str(out)]) == 0
    done = subprocess.run([_make(), "-j2", "-C", str(out), f"CC={shlex.join(COMPILER.command)}",
                           "solve"], env=BARE, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    run = subprocess.run(["./solve"], cwd=out, capture_output=True, text=True, env=BARE)
    assert run.returncode == 0, run.stdout + run.stderr
    lines = [dict(item.split("=", 1) for item in line.split())
             for line in run.stdout.strip().splitlines() if "=" in line]
    *per_problem, total = lines

    case = load_case(path)
    parts = solve_parts(case, case.robot(), max_iter=case.solver.max_iter, verbose=False, hard=hard)
    assert len(parts) == len(per_problem) == 2
    rows = [row.split(",") for row in (out / "solution.csv").read_text().strip().splitlines()[1:]]
    guesses = [row.split(",") for row in (out / "guess.csv").read_text().strip().splitlines()]
    for i, (line, part) in enumerate(zip(per_problem, parts)):
        r, problem = part.result, part.problem
        assert int(line["problem"]) == i
        assert line["status"] == r.status == "converged"
        assert int(line["iterations"]) == r.iterations
        if hard:
            assert int(line["outer"]) == len(r.outer)
        assert abs(float(line["cost"]) - r.cost) <= COST_RTOL * abs(r.cost)
        nx = r.xs[0].size
        states = np.array([[float(v) for v in row[3:3 + nx]] for row in rows if int(row[0]) == i])
        assert states.shape == np.shape(r.xs)
        assert np.abs(states - np.array(r.xs)).max() <= STATE_ATOL
        ref = np.concatenate([np.ravel(u) for u in
                              problem.quasi_static_controls([problem.x0] * (problem.T + 1))])
        mine = np.array([float(v) for v in guesses[i][1:]])
        assert int(guesses[i][0]) == i and mine.shape == ref.shape
        assert np.abs(mine - ref).max() <= 1e-12 * np.abs(ref).max()
    assert int(total["iterations"]) == sum(p.result.iterations for p in parts)
    assert abs(float(total["cost"]) - sum(p.result.cost for p in parts)) <= COST_RTOL * abs(
        sum(p.result.cost for p in parts))
    assert total["status"] == "converged" and int(total["problems"]) == 2
    # the two problems differ (the second is built from the first's final state)
    assert abs(parts[0].result.cost - parts[1].result.cost) > 1e-3 * abs(parts[0].result.cost)


def test_a_chain_whose_python_solve_fails_is_refused_before_writing(tmp_path):
    path = _chained_tiny(tmp_path, hard=False)
    with pytest.raises(ExportError, match="problem 1 of 2 does not converge"):
        export_c(path, tmp_path / "out", max_iter=2)
    assert not (tmp_path / "out").exists()
