"""The structure-keyed cache of compiled knot functions (rh5opt.knots.compiled).

A knot structure seen before (same robot, dynamics, costs, time step) is loaded from its
compiled libraries without building its symbolic functions; a changed structure, a changed
source of the knot modules, or a damaged record is built again. Counted on the tiny biped in
a private cache directory shared by this module's tests (one cold build), by counting
``KnotModel._build`` calls; key changes that would need new compilations are checked on the
keys themselves.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from rh5opt.case.schema import load_case
from rh5opt.codegen import CACHE_DIR_ENV, cache_dir
from rh5opt.compiled import CompiledProblem
from rh5opt.knots import KnotModel
from rh5opt.knots.costs import Cost
from rh5opt.knots import compiled as structure_cache
from rh5opt.knots import free_dt as free_dt_module

TINY = os.path.join(os.path.dirname(__file__), "data", "tiny-biped.toml")
TINY_FREE = os.path.join(os.path.dirname(__file__), "data", "tiny-free-timing.toml")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_DIR_ENV, str(tmp_path_factory.mktemp("cache")))
        yield


class _Builds:
    """The knot kinds of the symbolic builds, kept in a file: new structures are built by
    forked worker processes (rh5opt.knots.compiled), whose appends a list would not see."""

    def __init__(self, path):
        self.path = path
        self.clear()

    def clear(self):
        self.path.write_text("")

    def _kinds(self):
        return self.path.read_text().split()

    def __iter__(self):
        return iter(self._kinds())

    def __len__(self):
        return len(self._kinds())

    def __eq__(self, other):
        return self._kinds() == list(other)

    def __contains__(self, kind):
        return kind in self._kinds()


@pytest.fixture
def builds(cache, monkeypatch, tmp_path):
    """The knot kinds of the symbolic builds (in the module's cache), in this process and
    in the build workers it forks."""
    calls = _Builds(tmp_path / "builds")
    original = KnotModel._build

    def counting(self):
        with open(calls.path, "a") as fh:
            fh.write(self.kind + "\n")
        return original(self)

    monkeypatch.setattr(KnotModel, "_build", counting)
    return calls


def _evaluate(ev: CompiledProblem):
    problem = ev.problem
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    return ev.calc_diff_all(xs, us)


def test_a_structure_seen_before_loads_without_building(builds):
    first = load_case(TINY).build()
    ev1 = CompiledProblem(first, verbose=False)   # built here or by an earlier test
    builds.clear()
    second = load_case(TINY).build()      # new KnotModel objects, same description
    ev2 = CompiledProblem(second, verbose=False)
    assert builds == []
    d1, d2 = _evaluate(ev1), _evaluate(ev2)
    np.testing.assert_array_equal(d1.cost, d2.cost)
    for a, b in zip(d1.Lzz + d1.Fz, d2.Lzz + d2.Fz):
        np.testing.assert_array_equal(a, b)
    for g1, g2 in zip(ev1.groups, ev2.groups):
        F1, F2 = g1.structure.functions(), g2.functions
        assert F2.calc.class_name() == "External"
        assert (F2.params.slots, F2.params.size) == (F1.params.slots, F1.params.size)
        assert (F2.blocks, F2.cost_names, F2.force_names, F2.force_dims) == \
            (F1.blocks, F1.cost_names, F1.force_names, F1.force_dims)
        # the blocks' nonzero patterns the C assembly reads by, from the record
        assert F2.patterns is not None and F2.patterns == F1.patterns
        assert set(F2.patterns) == set(F2.blocks)
        np.testing.assert_array_equal(g1.params, g2.params)


def test_a_record_whose_pattern_does_not_fit_its_block_is_rebuilt(builds):
    """The C assembly writes where a block's pattern says (rh5_structure.pattern): a record
    with a row past its block, rows out of order or a short column index is a miss, built
    again and rewritten, never handed to the runtime."""
    import json

    case = load_case(TINY)
    CompiledProblem(case.build(), verbose=False)
    records = sorted((cache_dir() / "structures").glob("*.json"))
    record = next(r for r in records if json.loads(r.read_text())["kind"] == "running")
    good = json.loads(record.read_text())
    nz = 2 * good["nv"] + good["nu"]
    colind_end = nz + 1  # H_zz is nz x nz

    def repeated_row(pat):  # the first entry twice in its column: rows not ascending
        colind, rows = pat[:colind_end], pat[colind_end:]
        j = next(j for j in range(nz) if colind[j + 1] > colind[j])
        return ([*colind[:j + 1], *(k + 1 for k in colind[j + 1:])]
                + rows[:colind[j] + 1] + rows[colind[j]:])

    damages = {
        "row past the block": lambda pat: pat[:colind_end] + [nz] + pat[colind_end + 1:],
        "rows out of order": repeated_row,
        "short column index": lambda pat: pat[1:],
    }
    for what, damage in damages.items():
        bad = json.loads(json.dumps(good))
        pattern = bad["patterns"]["H_zz"]
        assert len(pattern) > colind_end  # an entry to damage
        bad["patterns"]["H_zz"] = damage(pattern)
        assert not structure_cache.pattern_fits(bad["patterns"]["H_zz"], nz, nz), what
        record.write_text(json.dumps(bad))
        builds.clear()
        CompiledProblem(case.build(), verbose=False)
        assert builds == ["running"], what
        assert json.loads(record.read_text())["patterns"] == good["patterns"], what
    assert structure_cache.pattern_fits(good["patterns"]["H_zz"], nz, nz)


def _keys(case) -> dict[str, str]:
    problem = case.build()
    return {f"{k.kind}{len(k.structure.contacts)}": structure_cache.structure_key(k.structure)
            for k in problem.all_knots}


def test_keys_follow_the_description():
    case = load_case(TINY)
    base = _keys(case)
    assert len(set(base.values())) == len(base) == 4   # double, single, impulse, terminal
    assert _keys(load_case(TINY)) == base
    # weights and targets are knot parameters: the same code serves them
    for key, value in (("costs.ctrl", 0.2), ("costs.land", 2e3), ("costs.state", 3.0),
                       ("costs.torso_weight", 7.0), ("phases[1].height", 0.03),
                       ("phases[1].length", 0.08)):
        assert _keys(case.set(key, value)) == base, key
    # a zero weight is a constant: its term leaves the code (as a zero entry of the state
    # cost's weights leaves its rows)
    assert _keys(case.set("costs.state_joints", 0.0)) != base
    no_ctrl = _keys(case.set("costs.ctrl", 0.0))
    assert no_ctrl["impulse1"] == base["impulse1"]     # no control cost on the impulse knot
    assert all(no_ctrl[k] != base[k] for k in base if k != "impulse1")
    # the friction cone's facets are constants of the contact knots' code
    mu = _keys(case.set("contacts.mu", 0.5))
    assert all(mu[k] != base[k] for k in ("running2", "running1"))


def _with_parameter_fields_changed(structure: KnotModel) -> KnotModel:
    """The structure with every field that its terms call a knot parameter changed (numbers
    scaled, placements moved), and nothing else."""
    import dataclasses

    import pinocchio as pin

    def changed(value):
        if isinstance(value, pin.SE3):
            return pin.SE3(value.rotation, value.translation + 0.125)
        if value is None:
            return None
        value = np.asarray(value, dtype=float)   # zeros stay zero: a zero weight is structure
        return np.where(value != 0.0, value * 1.375 + 0.0625, 0.0)

    def edit(obj):
        fields = {f: changed(getattr(obj, f)) for f in obj.parameter_fields()}
        for name in ("inner", "residual", "activation"):
            if hasattr(obj, name) and dataclasses.is_dataclass(getattr(obj, name)):
                fields[name] = edit(getattr(obj, name))
        if isinstance(obj, Cost) and "weight" in fields:
            fields["weight"] = float(fields["weight"])
        return dataclasses.replace(obj, **fields) if fields else obj

    return KnotModel(structure.model, structure.dynamics, [edit(c) for c in structure.costs],
                     dt=structure.dt, kind=structure.kind, integrator=structure.integrator,
                     nu=structure.nu)


@pytest.mark.parametrize("hard", [False, True])
def test_parameter_fields_do_not_reach_the_code(hard):
    """Oracle for the key: each term's ``parameter_fields()`` (weights, references, initial
    penalties), all changed at once, leave the structure key *and* the generated functions
    (CasADi's serialization of both) as they were, on every structure of the tiny biped,
    penalized and hard. Declaring a field that the code reads as a constant (e.g. a barrier's
    bound) fails here."""
    from rh5opt.compiled.constrained import augmented_lagrangian_problem

    problem = load_case(TINY).build()
    if hard:
        problem = augmented_lagrangian_problem(problem)
    seen = 0
    for structure in problem.structures():
        other = _with_parameter_fields_changed(structure)
        assert structure_cache.structure_key(other) == structure_cache.structure_key(structure)
        F, G = structure.functions(), other.functions()
        assert F.calc.serialize() == G.calc.serialize()
        assert F.diff.serialize() == G.diff.serialize()
        assert not np.array_equal(structure.parameter_vector(_references(structure)),
                                  other.parameter_vector(_references(other)))
        seen += 1
    assert seen == 4


def _references(structure: KnotModel) -> dict:
    """Values for the references that have no default (the Baumgarte ones)."""
    layout = structure.param_layout
    return {name: np.zeros(n) for name, (_, n) in layout.slots.items() if name.endswith("_ref")}


def test_a_new_weight_loads_the_libraries_and_scales_the_terms(builds):
    """A case with every weight doubled loads the compiled libraries of the first (no build)
    and its compiled terms, gradients and Gauss-Newton Hessians are exactly twice the first
    one's (doubling is exact in floating point): the weights reach the code as parameters."""
    import dataclasses

    case = load_case(TINY)
    ev1 = CompiledProblem(case.build(), verbose=False)
    builds.clear()
    problem = case.build()
    doubled = {id(s): KnotModel(s.model, s.dynamics,
                                [dataclasses.replace(c, weight=2 * c.weight) for c in s.costs],
                                dt=s.dt, kind=s.kind, integrator=s.integrator, nu=s.nu)
               for s in problem.structures()}
    problem = dataclasses.replace(
        problem, knots=[dataclasses.replace(k, structure=doubled[id(k.structure)]) for k in problem.knots],
        terminal=dataclasses.replace(problem.terminal, structure=doubled[id(problem.terminal.structure)]))
    ev2 = CompiledProblem(problem, verbose=False)
    assert builds == []
    d1, d2 = _evaluate(ev1), _evaluate(ev2)
    np.testing.assert_array_equal(2 * np.asarray(d1.cost), np.asarray(d2.cost))
    for a, b in zip(d1.Lzz + d1.Lz, d2.Lzz + d2.Lz, strict=True):
        np.testing.assert_array_equal(2 * np.asarray(a), np.asarray(b))
    for a, b in zip(d1.Fz, d2.Fz, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_changed_structure_is_built_again(builds):
    case = load_case(TINY)
    CompiledProblem(case.build(), verbose=False)
    builds.clear()
    CompiledProblem(case.set("phases[3].dt", 0.02).build(), verbose=False)
    # the last double support, and the terminal knot, which takes the last phase's dt
    assert sorted(builds) == ["running", "terminal"]


def test_a_damaged_record_or_changed_knot_source_rebuilds(builds, monkeypatch, capfd):
    case = load_case(TINY)
    CompiledProblem(case.build(), verbose=False)
    builds.clear()
    records = list((cache_dir() / "structures").glob("*.json"))
    assert records
    for record in records:
        record.write_text("{not json")
    CompiledProblem(case.build(), verbose=False)
    n = len(builds)
    assert n == 4
    builds.clear()
    CompiledProblem(case.build(), verbose=False)     # the records were rewritten
    assert builds == []
    key = structure_cache.structure_key(case.build().knots[0].structure)
    monkeypatch.setattr(structure_cache, "source_digest", lambda roots: "edited knots/*.py")
    assert structure_cache.structure_key(case.build().knots[0].structure) != key
    # new keys: every structure is built again, but code identical to a cached library's
    # is linked to it, not compiled
    capfd.readouterr()
    CompiledProblem(case.build(), verbose=True)
    assert len(builds) == n
    assert "compiling" not in capfd.readouterr().err


@pytest.mark.filterwarnings("default::rh5opt.knots.compiled.UnkeyableStructureWarning")
def test_an_undescribable_field_warns_and_builds(builds):
    problem = load_case(TINY).build()
    structure = problem.knots[0].structure
    structure.costs[0].residual.extra = object()  # no way to key this
    with pytest.warns(structure_cache.UnkeyableStructureWarning, match="extra"):
        CompiledProblem(problem, verbose=False)
    assert "running" in builds


def test_a_warm_solve_with_its_outputs_builds_nothing(builds, tmp_path):
    """`rh5opt solve` end to end (solve, summary, analysis, figures, 1 kHz file): once the
    structures are cached, no step of the command asks a knot structure to build."""
    from rh5opt.cli import main

    assert main(["solve", TINY, "--out", str(tmp_path / "first"), "--quiet", "--no-outputs"]) == 0
    builds.clear()
    assert main(["solve", TINY, "--out", str(tmp_path / "second"), "--quiet"]) == 0
    assert builds == []
    assert (tmp_path / "second" / "summary.json").is_file()


# --- the key's sources are the code's own imports ------------------------------------------

def _roots(structure) -> tuple[str, ...]:
    described = {"dynamics": structure_cache._describe(structure.dynamics, "dynamics"),
                 "costs": structure_cache._describe(structure.costs, "costs")}
    return structure_cache.structure_sources(described)


def test_every_module_the_builders_import_changes_the_key(monkeypatch):
    """An edit of any file in the import closure of the knot builders changes every key.

    The closure is derived from the code (``rh5opt.codegen.sources``): it holds
    ``knots/kinematic_jacobians.py``, which the hand-kept list of the past left out, and
    each of its files, edited by one byte, gives a new key (the edit is made by patching
    ``Path.read_bytes`` for that one file, so the tree is untouched)."""
    from pathlib import Path

    from rh5opt.codegen import sources

    structure = load_case(TINY).build().knots[0].structure
    closure = sources.source_closure(_roots(structure))
    names = {str(p.relative_to(sources.PACKAGE_ROOT)) for p in closure}
    assert {"knots/kinematic_jacobians.py", "knots/residuals.py", "knots/dynamics.py",
            "symbolic/spatial.py", "codegen/build.py"} <= names
    sources.source_digest.cache_clear()
    base = structure_cache.structure_key(structure)
    original = Path.read_bytes
    for path in closure:
        def edited(self, _path=path):
            data = original(self)
            return data + b"\n# edited\n" if self == _path else data

        monkeypatch.setattr(Path, "read_bytes", edited)
        sources.source_digest.cache_clear()
        assert structure_cache.structure_key(structure) != base, path
        monkeypatch.setattr(Path, "read_bytes", original)
    sources.source_digest.cache_clear()
    assert structure_cache.structure_key(structure) == base


def test_the_closure_holds_what_importing_the_builders_loads():
    """Oracle: a fresh interpreter that imports the roots (and builds a tiny-biped knot)
    loads only rh5opt modules the closure names."""
    import json
    import subprocess
    import sys

    structure = load_case(TINY).build().knots[0].structure
    roots = _roots(structure)
    code = ("import importlib, json, sys\n"
            f"for m in {list(roots)!r}: importlib.import_module(m)\n"
            "from rh5opt.case.schema import load_case\n"
            f"load_case({TINY!r}).build().knots[0].structure.functions()\n"
            "print(json.dumps(sorted(m.__file__ for n, m in list(sys.modules.items())\n"
            "      if n.split('.')[0] == 'rh5opt' and getattr(m, '__file__', None))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(json.loads(out.stdout.strip().splitlines()[-1]))
    from rh5opt.codegen import sources
    closure = {str(p) for p in sources.source_closure(roots)}
    # building also loads the case/problem layers, which are not knot builders: the key
    # holds the modules that the roots import, so compare those
    builders = {f for f in loaded if "/knots/" in f or "/symbolic/" in f or "/codegen/" in f}
    # rh5opt/knots/free_dt.py (imported by the phase builder) builds only knots whose time
    # step is free: it is in their keys, through the class of their dynamics, not in this one's
    free_dt = str(free_dt_module.__file__)
    assert free_dt in builders and free_dt not in closure
    assert builders - {free_dt} <= closure, sorted(builders - closure)
    free = next(k.structure for k in load_case(TINY_FREE).build().knots
                if getattr(k.structure, "free_dt", False))
    assert free_dt in {str(p) for p in sources.source_closure(_roots(free))}


def test_a_class_from_outside_the_package_is_keyed_by_its_file(tmp_path, monkeypatch):
    """A user's residual subclass in their own module: its file is part of the key."""
    import importlib
    import sys

    module = tmp_path / "my_residuals.py"
    module.write_text("from rh5opt.knots.residuals import ControlResidual\n"
                      "class MyControl(ControlResidual):\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mine = importlib.import_module("my_residuals")
    structure = load_case(TINY).build().knots[0].structure
    cost = next(c for c in structure.costs if type(c.residual).__name__ == "ControlResidual")
    cost.residual.__class__ = mine.MyControl
    first = structure_cache.structure_key(structure)
    module.write_text(module.read_text() + "# edited\n")
    assert structure_cache.structure_key(structure) != first
    sys.modules.pop("my_residuals", None)
