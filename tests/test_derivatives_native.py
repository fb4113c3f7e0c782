"""The native knot derivatives (rh5opt.runtime.derivatives) against the numpy reference of
rh5opt.knots.derivatives: same Fz, Lz, Lzz to 1e-12 relative (max|a-b| / max(1, max|b|)),
for every knot kind, with and without the optional blocks, in every memory layout the
compiled knot functions may hand over, and the dispatch rules of ``knot_derivatives``.

The blocks are synthetic but shaped like the real ones: a mass matrix with the sparsity
of a floating-base tree (what the kernel's LᵀL factorization exploits), a dense one, a
sparse contact Jacobian, residual Jacobians whose control columns are [-S; 0], integrator
Jacobians that are the identity outside the free-flyer block, sparse cost Hessians.
Sizes cover the kernel's vector edge cases (row widths below, at and just above multiples
of 4 and 32). The real W2/J2 knots are compared by the benchmark in the report.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pytest

from rh5opt.util import fallbacks
from rh5opt.knots.derivatives import _knot_derivatives_numpy, knot_derivatives
from rh5opt.runtime import library
from rh5opt.runtime.derivatives import AssemblyFailure, knot_derivatives_native
from rh5opt.runtime.library import NativeFallbackWarning, NativeUnavailable, compiler_present

TOL = 1e-12

# Where a compiler exists the kernel must build: a broken kernel fails these tests (the
# first call raises NativeUnavailable with the compiler's message), it does not skip them.
needs_native = pytest.mark.skipif(not compiler_present(), reason="no C compiler here")


@pytest.fixture(autouse=True, scope="module")
def _runtime_builds():
    """Fail (not skip) every test here if the runtime does not build or load (the tests
    that switch compilation off load it first, then monkeypatch the environment)."""
    if compiler_present():
        library.load_library()


@dataclass
class FakeFunctions:
    """The attributes of KnotFunctions that knot_derivatives reads."""

    kind: str
    nv: int
    nu: int
    dt: float
    nc: int


def rel_err(a, b) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))))


def tree_mass(rng, nv: int, dense: bool) -> np.ndarray:
    """SPD matrix; unless dense, with the pattern of a free-flyer base (6) and two legs."""
    A = rng.normal(size=(nv, nv))
    if not dense:
        branch = np.zeros(nv, dtype=int)
        branch[6:] = 1 + (np.arange(nv - 6) >= (nv - 6) // 2)
        mask = (branch[:, None] == branch[None, :]) | (branch[:, None] == 0) | (branch[None, :] == 0)
        L = 0.5 * np.tril(A) * mask / np.sqrt(nv)
        np.fill_diagonal(L, 1.0 + rng.random(nv))
        return L.T @ L
    return A @ A.T + nv * np.eye(nv)


def sparse(rng, shape, density: float) -> np.ndarray:
    return rng.normal(size=shape) * (rng.random(shape) < density)


def make_blocks(rng, kind: str, n: int, nv: int, nc: int, nu: int, *, dense_m=False,
                g_d=True, H_zd=True, H_dd="full"):
    """Blocks of n knots, C-ordered (n, rows, cols)."""
    nu = nu if kind == "running" else 0
    nd, nz = nv + nc, 2 * nv + nu
    b: dict[str, np.ndarray] = {}
    S = np.zeros((nd, nu))
    S[nv - nu:nv] = np.eye(nu)
    if kind != "terminal":
        b["M"] = np.stack([tree_mass(rng, nv, dense_m) for _ in range(n)])
        if nc:
            b["J"] = np.stack([0.3 * sparse(rng, (nc, nv), 0.6) + np.eye(nc, nv) for _ in range(n)])
        dr = sparse(rng, (n, nd, nz), 0.4)
        dr[:, :, 2 * nv:] = -S
        b["dr"] = dr
    if kind == "running":
        Jq = np.broadcast_to(np.eye(nv), (n, nv, nv)).copy()
        Jq[:, :6, :6] += 0.1 * rng.normal(size=(n, 6, 6))
        b["Jq_int"] = Jq
        Jv = Jq.copy()
        Jv[:, :6, :6] += 0.1 * rng.normal(size=(n, 6, 6))
        b["Jv_int"] = Jv
    b["g_z"] = rng.normal(size=(n, nz))
    Hzz = sparse(rng, (n, nz, nz), 0.1)
    b["H_zz"] = Hzz + np.swapaxes(Hzz, 1, 2)
    if kind != "terminal":
        if g_d:
            b["g_d"] = sparse(rng, (n, nd), 0.5)
        if H_zd:
            b["H_zd"] = sparse(rng, (n, nz, nd), 0.1)
        if H_dd == "full":
            H = rng.normal(size=(n, nd, nd))
            b["H_dd"] = H @ np.swapaxes(H, 1, 2)
        elif H_dd == "forces":
            H = np.zeros((n, nd, nd))
            H[:, nv:, nv:] = sparse(rng, (n, nc, nc), 0.3)
            b["H_dd"] = H + np.swapaxes(H, 1, 2)
        elif H_dd == "zero":
            b["H_dd"] = np.zeros((n, nd, nd))
    return b


def fortran_per_knot(a: np.ndarray) -> np.ndarray:
    """What CasADi's batched evaluation returns: each knot column-major."""
    if a.ndim != 3:
        return a
    return np.asfortranarray(np.moveaxis(a, 0, -1)).transpose(2, 0, 1)


def strided_view(a: np.ndarray) -> np.ndarray:
    """The same values in a non-contiguous view (every other knot of a bigger array)."""
    big = np.zeros((2 * a.shape[0],) + a.shape[1:])
    big[::2] = a
    return big[::2]


LAYOUTS = {
    "fortran": lambda b: {k: fortran_per_knot(v) for k, v in b.items()},
    "c": lambda b: b,
    "strided_and_column_vectors": lambda b: {
        k: (v[:, :, None] if v.ndim == 2 else strided_view(v)) for k, v in b.items()},
    "float32_converted": lambda b: {k: v.astype(np.float32).astype(np.float64) if k == "M"
                                    else v for k, v in b.items()},
}


def check(F, blocks):
    ref = _knot_derivatives_numpy(F, blocks)
    got = knot_derivatives_native(F, blocks)
    for name in ("Fz", "Lz", "Lzz"):
        a, b = getattr(got, name), getattr(ref, name)
        assert a.shape == b.shape, name
        assert a.flags.c_contiguous, name
        err = rel_err(a, b)
        assert err <= TOL, f"{F.kind} {name}: relative error {err:.2e} > {TOL:.0e}"
    return got


# (nv, nc, nu): RH5 W2 (double / single support, flight), J2, and edge widths: nz = 33
# (a ragged last vector alone after 8-vector chunks), nz = 32, tiny rows (nc = 3 < 4).
SIZES = [(21, 12, 15), (21, 6, 15), (21, 0, 15), (27, 12, 21), (12, 3, 9), (12, 6, 8),
         (7, 3, 1)]


@needs_native
@pytest.mark.parametrize("nv,nc,nu", SIZES)
@pytest.mark.parametrize("kind", ["running", "impulse"])
def test_matches_numpy_all_blocks(kind, nv, nc, nu):
    rng = np.random.default_rng(nv * 100 + nc * 10 + nu)
    F = FakeFunctions(kind, nv, nu if kind == "running" else 0, 0.03, nc)
    blocks = make_blocks(rng, kind, 5, nv, nc, nu)
    check(F, blocks)


@needs_native
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("kind", ["running", "impulse", "terminal"])
def test_layouts(kind, layout):
    rng = np.random.default_rng(7)
    F = FakeFunctions(kind, 21, 15 if kind == "running" else 0, 0.03,
                      0 if kind == "terminal" else 12)
    blocks = make_blocks(rng, kind, 4, F.nv, F.nc, F.nu)
    check(F, LAYOUTS[layout](blocks))


@needs_native
@pytest.mark.parametrize("variant", [
    dict(g_d=False, H_zd=False, H_dd="none"),
    dict(g_d=True, H_zd=False, H_dd="forces"),     # the numpy path's forces-only shortcut
    dict(g_d=False, H_zd=True, H_dd="zero"),
    dict(g_d=True, H_zd=True, H_dd="full", dense_m=True),
])
@pytest.mark.parametrize("nc", [0, 6, 12])
def test_optional_blocks(variant, nc):
    rng = np.random.default_rng(nc)
    F = FakeFunctions("running", 21, 15, 0.02, nc)
    blocks = make_blocks(rng, "running", 3, 21, nc, 15, **variant)
    if nc == 0:  # no contacts: no force entries in d
        assert "J" not in blocks
    check(F, LAYOUTS["fortran"](blocks))


@needs_native
def test_impulse_and_terminal_structure():
    rng = np.random.default_rng(3)
    F = FakeFunctions("impulse", 21, 0, 0.0, 6)
    got = check(F, make_blocks(rng, "impulse", 2, 21, 6, 0))
    assert np.array_equal(got.Fz[:, :21, :21], np.broadcast_to(np.eye(21), (2, 21, 21)))
    T = FakeFunctions("terminal", 21, 0, 0.03, 0)
    got = check(T, make_blocks(rng, "terminal", 1, 21, 0, 0))
    assert np.array_equal(got.Fz[0], np.eye(42))


@needs_native
def test_default_dispatch_is_native_and_numpy_forced():
    rng = np.random.default_rng(11)
    F = FakeFunctions("running", 21, 15, 0.03, 12)
    blocks = make_blocks(rng, "running", 3, 21, 12, 15)
    ref = _knot_derivatives_numpy(F, blocks)
    native = knot_derivatives_native(F, blocks)
    default = knot_derivatives(F, blocks)
    assert np.array_equal(default.Lzz, native.Lzz)  # bitwise: the same kernel ran
    forced = knot_derivatives(F, blocks, backend="numpy")
    assert np.array_equal(forced.Lzz, ref.Lzz) and np.array_equal(forced.Fz, ref.Fz)
    assert rel_err(knot_derivatives(F, blocks, backend="native").Fz, ref.Fz) <= TOL


def test_unknown_backend_named():
    F = FakeFunctions("terminal", 3, 0, 0.1, 0)
    blocks = {"g_z": np.zeros((1, 6)), "H_zz": np.zeros((1, 6, 6))}
    with pytest.raises(ValueError, match="nativ"):
        knot_derivatives(F, blocks, backend="natve")


@pytest.mark.filterwarnings("default::rh5opt.runtime.library.NativeFallbackWarning")
def test_no_compile_falls_back_with_one_warning(monkeypatch):
    monkeypatch.setenv("RH5OPT_NO_COMPILE", "1")
    fallbacks.forget_said()  # (also done before every test: tests/conftest.py)
    rng = np.random.default_rng(5)
    F = FakeFunctions("running", 12, 8, 0.03, 6)
    blocks = make_blocks(rng, "running", 2, 12, 6, 8)
    ref = _knot_derivatives_numpy(F, blocks)
    with pytest.warns(NativeFallbackWarning, match="RH5OPT_NO_COMPILE"):
        got = knot_derivatives(F, blocks)
    assert np.array_equal(got.Lzz, ref.Lzz)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        knot_derivatives(F, blocks)  # the warning comes once per process
    with pytest.raises(NativeUnavailable):
        knot_derivatives(F, blocks, backend="native")


@pytest.mark.filterwarnings("default::rh5opt.runtime.library.NativeFallbackWarning")
@needs_native
def test_unfactorable_knot_left_to_numpy_with_one_warning(monkeypatch):
    fallbacks.forget_said()  # (also done before every test: tests/conftest.py)
    rng = np.random.default_rng(9)
    F = FakeFunctions("running", 12, 8, 0.03, 6)
    blocks = make_blocks(rng, "running", 3, 12, 6, 8)
    blocks["M"][1] = -blocks["M"][1]  # invertible, not positive definite
    with pytest.raises(AssemblyFailure, match="knot 1"):
        knot_derivatives_native(F, blocks)
    ref = _knot_derivatives_numpy(F, blocks)
    with pytest.warns(NativeFallbackWarning, match=r"could not factor.*knot 1.*slower"):
        got = knot_derivatives(F, blocks)
    assert np.array_equal(got.Fz, ref.Fz) and np.array_equal(got.Lzz, ref.Lzz)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        knot_derivatives(F, blocks)  # once per process and structure


@needs_native
def test_bad_blocks_rejected():
    rng = np.random.default_rng(1)
    F = FakeFunctions("running", 12, 8, 0.03, 6)
    blocks = make_blocks(rng, "running", 2, 12, 6, 8)
    with pytest.raises(ValueError, match="'dr' has shape"):
        knot_derivatives_native(F, {**blocks, "dr": blocks["dr"][:, :, :-1]})
    missing = dict(blocks)
    del missing["Jv_int"]
    with pytest.raises(ValueError, match="'Jv_int' is missing"):
        knot_derivatives_native(F, missing)
    with pytest.raises(ValueError, match="rk4"):
        knot_derivatives_native(FakeFunctions("rk4", 12, 8, 0.03, 6), blocks)
