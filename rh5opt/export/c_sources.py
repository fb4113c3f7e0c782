"""The C-generation pieces that the exported programs share: the single-problem solver
(:mod:`rh5opt.export.c_solver`), the chained one (:mod:`rh5opt.export.c_chain`) and the MPC
library (:mod:`rh5opt.export.c_mpc`) — the knot functions' C and their structure table,
number and array literals, the outer loop's settings and constraint sets, the status names,
the Makefile template and the compiler flags, the export's error and result types.

Kept apart from :mod:`rh5opt.export.c_solver` so that the chained export, which
``c_solver.export_c`` hands a chained case to, imports what it shares without importing its
dispatcher back (an import circle before).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from rh5opt.codegen import fastc
from rh5opt.compiled.native import manifold_functions
from rh5opt.runtime.abi import block_mask
from rh5opt.runtime.library import SOURCES, runtime_headers


_KINDS = {"running": "RH5_KIND_RUNNING", "impulse": "RH5_KIND_IMPULSE",
          "terminal": "RH5_KIND_TERMINAL"}


KNOT_OPT = "-O1 -march=native"  # rh5opt.knots.compiled.KNOT_FLAGS


MANIFOLD_OPT = "-O2"  # rh5opt.compiled.native.MANIFOLD_FLAGS


RUNTIME_OPT = "-O3 -march=native"  # rh5opt.runtime.library.FLAG_CHOICES[0]


class ExportError(ValueError):
    """The case uses something the exported C solver does not have (the message names it)."""


@dataclass
class ExportInfo:
    """What was written: the directory, its files and sizes, and the case's figures."""

    directory: Path
    files: list[str]
    bytes: int
    structures: int
    knots: int
    seconds: float


def c_double(v: float) -> str:
    """An exact C99 literal (hexadecimal floating point; INFINITY/NAN for the others)."""
    v = float(v)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return v.hex()


def c_array(values, per_line: int = 4) -> str:
    items = [c_double(v) for v in np.ravel(values)] or ["0"]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n    " + ",\n    ".join(lines) + "\n}"


def generate_c(f: ca.Function, name: str, opt: str = KNOT_OPT) -> str:
    """C code of ``f`` whose exported symbols are ``name`` and ``name_*``, for a build at
    ``opt`` (the Makefile's flags of its file): where :mod:`rh5opt.codegen.fastc` applies
    at those flags (the knot, constraint and guess functions' ``KNOT_OPT``), its rewrite of
    CasADi's code, which rh5opt compiles in-process too (the same bits, ~1/3 less time per
    derivative call); elsewhere (the manifold's ``-O2``) CasADi's code."""
    for i in range(f.n_out()):
        if not f.sparsity_out(i).is_dense():
            raise ExportError(f"output {i} of {f.name()!r} is sparse (the C solver reads "
                              "dense outputs)")
    generator = ca.CodeGenerator(f"rh5opt_{name}", {"with_header": False})
    generator.add(f)
    code = re.sub(r"\b" + re.escape(f.name()) + r"(?=\W|_)", name, generator.dump())
    return fastc.source_for(code, opt.split()) or code


def densified(f: ca.Function, name: str) -> ca.Function:
    x = f.sx_in()
    outs = f.call(x)
    return ca.Function(name, x, [ca.densify(o) for o in outs], f.name_in(), f.name_out())


def function_init(name: str, f: ca.Function) -> str:
    return f"{{{name}, {f.sz_arg()}, {f.sz_res()}, {f.sz_iw()}, {f.sz_w()}}}"


def generate_knot_sources(structures, n_params, model, nq: int, nv: int,
                          files: dict[str, str]) -> tuple[list, list[str], dict]:
    """Write into ``files`` the C code of each structure's two knot functions
    (``s<i>_<kind>_<calc|diff>.c``; ``n_params[i]`` the parameters of structure ``i``) and of
    the state manifold functions. Returns the structure table's entries ``(names, functions,
    block mask, n_params)`` (see :func:`structure_table`), the knot files' names and the
    (densified) manifold functions by name.

    Structures whose compiled functions are the same (equal
    :func:`~rh5opt.knots.compiled.structure_key`, the compile cache's key: e.g. the second
    problem of a chained case repeats the first one's structures) share the first one's
    code: their table entries name its functions and no file is written for them (the
    tiny step chained twice: 5 of 8 structures' sources, 1.9 of 2.9 MB of C, to compile)."""
    from rh5opt.knots.compiled import structure_key

    table, knot_files = [], []
    seen: dict[str, tuple] = {}
    for si, (s, size) in enumerate(zip(structures, n_params, strict=True)):
        try:
            key = structure_key(s)
        except TypeError:  # a field that cannot be described: its own code
            key = None
        if key is not None and key in seen:
            names, F = seen[key]
            table.append((names, F, block_mask(F.blocks), int(size)))
            continue
        F = s.functions()
        names = {}
        for role, f in (("calc", F.calc), ("diff", F.diff)):
            name = f"s{si}_{F.kind}_{role}"
            files[f"{name}.c"] = generate_c(f, name)
            knot_files.append(f"{name}.c")
            names[role] = (name, f)
        if key is not None:
            seen[key] = (names, F)
        table.append((names, F, block_mask(F.blocks), int(size)))
    manifold = {}
    for f in manifold_functions(model, nq, nv):
        g = densified(f, f.name())
        files[f"{f.name()}.c"] = generate_c(g, f.name(), MANIFOLD_OPT)
        manifold[f.name()] = g
    return table, knot_files, manifold


def structure_table(structures, manifold) -> tuple[list[str], list[str]]:
    """The C declarations of the knot and manifold functions and the initializer rows of
    the ``rh5_structure`` table, one per ``(names, functions, block mask, n_params)``
    structure (what both the offline program and the MPC library embed)."""
    decl, rows = [], []
    for names, F, mask, n_params in structures:
        for role in ("calc", "diff"):
            decl.append(f"int {names[role][0]}(const double **arg, double **res, "
                        "long long *iw, double *w, int mem);")
        nu = F.nu if F.kind == "running" else 0
        rows.append(f"    {{{function_init(*names['calc'])}, {function_init(*names['diff'])}, "
                    f"{_KINDS[F.kind]}, {F.nv}, {F.nc}, {nu}, {c_double(F.dt)}, {n_params}, "
                    f"{mask}u}}")
    for name in manifold:
        decl.append(f"int {name}(const double **arg, double **res, long long *iw, double *w, "
                    "int mem);")
    return decl, rows


def outer_settings_c(case) -> str:
    """The initializer of the outer loop's ``rh5_outer_settings``: the settings ``rh5opt
    solve`` uses for ``case`` (its stop and constraint tolerances)."""
    from rh5opt.solvers.native_outer import default_outer_settings

    o = default_outer_settings(case.solver.th_stop, case.solver.constraint_tolerance)
    settings = ", ".join(c_double(o[k]) for k in ("th_viol", "th_stop", "th_stop_initial",
                                                   "stop_factor", "rho_factor", "rho_max",
                                                   "rho_stall", "stall_ratio"))
    return f"{{{settings}, {int(o['stall_outer'])}, {int(o['max_outer'])}}}"


def constraint_sets_c(structures, files: dict[str, str],
                      knot_files: list[str]) -> tuple[list[str], list[str], list[str]]:
    """The C declarations of the structures' constraint functions, their terms' slot tables
    and the initializer rows of the ``rh5_constraints`` table (one per structure, in order);
    writes the constraint functions' sources into ``files`` (listed in ``knot_files``)."""
    from rh5opt.compiled.constrained import constraint_function, term_slots

    decl, tables, rows = [], [], []
    for si, st in enumerate(structures):
        terms = term_slots(st)
        if not terms:
            rows.append("    {{0, 0, 0, 0, 0}, 0, NULL, NULL, NULL, NULL}")
            continue
        name = f"s{si}_{st.kind}_constraints"
        f = constraint_function(st)
        files[f"{name}.c"] = generate_c(f, name)
        knot_files.append(f"{name}.c")
        decl.append(f"int {name}(const double **arg, double **res, long long *iw, double *w, "
                    "int mem);")
        for label, j in (("rows", 0), ("shift_at", 1), ("rho_at", 2)):
            tables.append(f"static const int {label}_{si}[] = "
                          f"{{{', '.join(str(t[j]) for t in terms)}}};")
        tables.append(f"static const double rho0_{si}[] = {c_array([t[3] for t in terms])};")
        rows.append(f"    {{{function_init(name, f)}, {len(terms)}, rows_{si}, shift_at_{si}, "
                    f"rho_at_{si}, rho0_{si}}}")
    return decl, tables, rows


#: rh5opt's names of the inner solver's status (RH5_SOLVER_*), as C (also the chain's header).
SOLVER_STATUS_NAME_C = """static inline const char *rh5opt_status_name(int status)
{
    switch (status) {
    case RH5_SOLVER_CONVERGED: return "converged";
    case RH5_SOLVER_MAX_ITER: return "max_iter";
    case RH5_SOLVER_REG_LIMIT: return "regularization_limit";
    case RH5_SOLVER_NAN: return "nan";
    case RH5_SOLVER_ASSEMBLY: return "assembly_failure";
    case RH5_SOLVER_FUNCTION: return "function_failure";
    case RH5_SOLVER_EINPUT: return "bad_input";
    case RH5_SOLVER_EWORKSPACE: return "workspace";
    default: return "unsupported_problem";
    }
}
"""


#: rh5opt's names of the outer loop's status (RH5_OUTER_*), as C (also the chain's header).
OUTER_STATUS_NAME_C = """/* rh5opt's names of the outer loop's status (RH5_OUTER_*). */
static inline const char *rh5opt_outer_status_name(int status)
{
    switch (status) {
    case RH5_OUTER_CONVERGED: return "converged";
    case RH5_OUTER_MAX_ITER: return "max_iter";
    case RH5_OUTER_NAN: return "nan";
    case RH5_OUTER_INNER_FAILED: return "inner_failed";
    case RH5_OUTER_INFEASIBLE: return "infeasible";
    case RH5_OUTER_STOPPED: case RH5_OUTER_MAX_OUTER: return "stopped";
    default: return "bad_input";
    }
}
"""


def object_rules(knot_files: list[str], manifold_files: list[str]) -> list[str]:
    """The Makefile rules of the runtime's, the knot functions' and the manifold functions'
    objects, each at its optimization ($(OPT), $(KNOT_OPT), $(MANIFOLD_OPT))."""
    headers = " ".join(runtime_headers())
    rules = [f"{f[:-2]}.o: {f} {headers}\n\t$(CC) $(CFLAGS) $(OPT) -c -o $@ {f}" for f in SOURCES]
    rules += [f"{f[:-2]}.o: {f}\n\t$(CC) $(CFLAGS) $(KNOT_OPT) -c -o $@ {f}" for f in knot_files]
    rules += [f"{f[:-2]}.o: {f}\n\t$(CC) $(CFLAGS) $(MANIFOLD_OPT) -c -o $@ {f}"
              for f in manifold_files]
    return rules


def makefile_text(knot_files: list[str], manifold_files: list[str], *, title: str, header: str,
                  usage: tuple[str, ...], threads_check: bool, outputs: tuple[str, ...]) -> str:
    """The Makefile of an exported program (one problem, or a chain of them): ``title`` its first
    comment, ``usage`` the lines that say what ``make`` and its targets build, ``header`` the
    program's API header, ``threads_check`` whether it builds ``./threads_check``, ``outputs``
    the files ``make clean`` removes beside the binaries and objects. Every object depends on
    every runtime header, and so does ``./solve_asan``."""
    runtime = list(SOURCES)
    objects = [f.replace(".c", ".o") for f in (*runtime, *knot_files, *manifold_files)]
    rules = object_rules(knot_files, manifold_files)
    sources = " ".join(["main.c", "problem.c", *runtime, *knot_files, *manifold_files])
    usage_lines = "".join(f"#   {line}\n" for line in usage)
    threads = (f"threads_check: threads_check.c problem.c {header} $(OBJECTS)\n"
               "\t$(CC) $(CFLAGS) $(OPT) -pthread -o $@ threads_check.c problem.c $(OBJECTS) -lm\n\n"
               if threads_check else "")
    binaries = "solve solve_asan threads_check" if threads_check else "solve solve_asan"
    return f"""# {title} (generated by `rh5opt export-c`): plain cc, libc, libm.
{usage_lines}# OPT=-O3 KNOT_OPT=-O1 for a build without -march=native, for other CPUs of the
# architecture (a slower backward pass and ~10 % slower knot functions).
CC = cc
CFLAGS = -std=gnu99
OPT = {RUNTIME_OPT}
KNOT_OPT = {KNOT_OPT}
MANIFOLD_OPT = {MANIFOLD_OPT}
OBJECTS = {' '.join(objects)}

all: solve

solve: main.c problem.c {header} $(OBJECTS)
\t$(CC) $(CFLAGS) $(OPT) -o $@ main.c problem.c $(OBJECTS) -lm

{threads}asan: solve_asan

solve_asan: {sources} {header} {' '.join(runtime_headers())}
\t$(CC) $(CFLAGS) -O1 -g1 -fno-omit-frame-pointer -fsanitize=address,undefined \\
\t\t-fno-sanitize-recover=undefined -o $@ {sources} -lm

{chr(10).join(rules)}

clean:
\trm -f {binaries} *.o {' '.join(outputs)}

.PHONY: all asan clean
"""

