"""The backward pass on factored transition Jacobians (``rh5_backward_pass_factored``, what
the one-call C solve runs, issue 25) against the dense one (``rh5_backward_pass``) on the
formed ``Fz = E + N D``.

Random data, small sizes (nv 4, ndx 8): running knots whose integrator Jacobians are the
identity outside a 2 x 2 block (a floating base), fully dense (no structure: the block is
all of them) and the identity, and an impulse knot (``Jq`` NULL: identity, ``Jv`` NULL:
zero); a slightly asymmetric terminal Hessian (the factored pass transposes the terminal
value Hessian, the others are stored symmetric); an infeasible iterate (gap terms), with
and without the box QP. The two passes sum the same products in another order, so every
output (Vx, Vxx, Q, q, K, k, Quu k, the expected improvement) agrees to rounding: 1e-12
relative to the largest entry of the array compared (measured below 1e-14).
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from rh5opt.runtime.library import compiler_present, load_library

pytestmark = pytest.mark.skipif(not compiler_present(), reason="no C compiler here")

P = ctypes.c_void_p


class Transition(ctypes.Structure):
    """``rh5_transition`` of csrc/rh5_runtime.h."""
    _fields_ = [("D", P), ("Jq", P), ("Jv", P), ("c1", ctypes.c_double),
                ("c2", ctypes.c_double), ("c3", ctypes.c_double), ("c4", ctypes.c_double)]


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


def _ptrs(arrays) -> np.ndarray:
    return np.array([a.ctypes.data for a in arrays], dtype=np.uintp)


NV = 4
NDX = 2 * NV
# (kind, nu, structure of Jq and Jv, dt)
KNOTS = [("running", 3, "block", 0.05), ("impulse", 0, None, 0.0),
         ("running", 2, "dense", 0.02), ("running", 3, "identity", 0.1)]


def _jacobian(rng, structure: str) -> np.ndarray:
    J = np.eye(NV)
    if structure == "block":
        J[:2, :2] += 0.3 * rng.standard_normal((2, 2))
    elif structure == "dense":
        J += 0.3 * rng.standard_normal((NV, NV))
    return J


def _problem(seed: int = 5):
    rng = np.random.default_rng(seed)
    T = len(KNOTS)
    nus = np.array([nu for _, nu, _, _ in KNOTS], dtype=np.intc)
    keep, transitions, Fz = [], (Transition * T)(), []
    for t, (kind, nu, structure, dt) in enumerate(KNOTS):
        nz = NDX + nu
        D = rng.standard_normal((NV, nz))
        E = np.zeros((NDX, nz))
        N = np.zeros((NDX, NV))
        tr = transitions[t]
        tr.D = _ptr(D)
        if kind == "running":
            Jq, Jv = _jacobian(rng, structure), _jacobian(rng, structure)
            E[:NV, :NV], E[:NV, NV:NDX], E[NV:, NV:NDX] = Jq, dt * Jv, np.eye(NV)
            N[:NV], N[NV:] = dt * dt * Jv, dt * np.eye(NV)
            tr.Jq, tr.Jv = _ptr(Jq), _ptr(Jv)
            tr.c1, tr.c2, tr.c3, tr.c4 = dt, 1.0, dt * dt, dt
            keep += [Jq, Jv]
        else:
            E[:NV, :NV] = np.eye(NV)
            N[NV:] = np.eye(NV)
            tr.Jq = tr.Jv = None
            tr.c1, tr.c2, tr.c3, tr.c4 = 0.0, 0.0, 0.0, 1.0
        keep.append(D)
        Fz.append(np.ascontiguousarray(E + N @ D))
    Lz, Lzz = [], []
    for t in range(T + 1):
        nz = NDX + (nus[t] if t < T else 0)
        A = rng.standard_normal((nz, nz))
        H = A @ A.T + nz * np.eye(nz)
        if t == T:
            H += 1e-3 * rng.standard_normal((nz, nz))  # not bit-symmetric
        Lz.append(rng.standard_normal(nz))
        Lzz.append(np.ascontiguousarray(H))
    fs = 0.1 * rng.standard_normal((T + 1, NDX))
    us = rng.standard_normal(int(nus.sum()))
    return dict(T=T, nus=nus, transitions=transitions, Fz=Fz, Lz=Lz, Lzz=Lzz, fs=fs, us=us,
                keep=keep)


def _run(lib, pr, factored: bool, bounded: bool, raw: bool = False):
    T, nus = pr["T"], pr["nus"]
    nz = [NDX + nu for nu in nus] + [NDX]
    nu_total, nu_max = int(nus.sum()), int(nus.max())
    n_double, n_int = ctypes.c_int64(), ctypes.c_int64()
    lib.rh5_backward_work_size(T, NDX, nu_max, ctypes.byref(n_double), ctypes.byref(n_int))
    work = np.zeros(n_double.value)
    iwork = np.zeros(n_int.value, dtype=np.intc)
    Vx, Vxx = np.zeros((T + 1, NDX)), np.zeros((T + 1, NDX, NDX))
    Q = [np.zeros((n, n)) for n in nz[:T]]
    q = [np.zeros(n) for n in nz[:T]]
    K, k, Quuk = np.zeros((nu_total, NDX)), np.zeros(nu_total), np.zeros(nu_total)
    Lz_st = np.ones(T + 1, dtype=np.int64)
    Lzz_st = np.array([[n, 1] for n in nz], dtype=np.int64).ravel()
    flags = np.ones(T, dtype=np.uint8)
    lb, ub = pr["us"] - 0.03, pr["us"] + 0.03  # du in [-0.03, 0.03]: some bounds bind
    alphas = np.array([2.0 ** -i for i in range(10)])
    d = np.zeros(2)
    failed = ctypes.c_int(-7)
    Lz_p, Lzz_p, Q_p, q_p = (_ptrs(a) for a in (pr["Lz"], pr["Lzz"], Q, q))
    if factored:
        head = (T, NDX, _ptr(nus), ctypes.addressof(pr["transitions"]))
        kernel = lib.rh5_backward_pass_factored
    else:
        Fz_st = np.array([[n, 1] for n in nz[:T]], dtype=np.int64).ravel()
        head = (T, NDX, _ptr(nus), _ptr(_ptrs(pr["Fz"])), _ptr(Fz_st))
        kernel = lib.rh5_backward_pass
    status = kernel(*head, _ptr(Lz_p), _ptr(Lz_st), _ptr(Lzz_p), _ptr(Lzz_st), _ptr(pr["fs"]),
                    1, 1e-6, _ptr(Vx), _ptr(Vxx), _ptr(Q_p), _ptr(q_p), _ptr(K), _ptr(k),
                    _ptr(Quuk), _ptr(flags) if bounded else None,
                    _ptr(lb) if bounded else None, _ptr(ub) if bounded else None,
                    _ptr(pr["us"]) if bounded else None, 100, 0.1, 1e-5, 0.0, _ptr(alphas), 10,
                    1, _ptr(work), _ptr(iwork), _ptr(d), ctypes.byref(failed))
    assert status == 0 and failed.value == -1
    # Q: what both passes define (rh5_runtime.h): the lower triangle and the Quu block
    # (the factored pass leaves the rest of the upper triangle unspecified)
    Qs = {f"Q{t}": np.tril(Q[t]) for t in range(T)}
    Qs.update({f"Quu{t}": Q[t][NDX:, NDX:] for t in range(T) if nus[t]})
    Qs.update({f"Qxx{t}": Q[t] for t in range(T) if not nus[t]})
    outputs = dict(Vx=Vx, Vxx=Vxx, K=K, k=k, Quuk=Quuk, d=d, **Qs,
                   **{f"q{t}": q[t] for t in range(T)})
    return (outputs, Q) if raw else outputs


@pytest.mark.parametrize("bounded", [False, True])
def test_factored_backward_pass_gives_the_dense_one_on_the_formed_jacobians(bounded):
    lib = load_library().kernels
    pr = _problem()
    dense = _run(lib, pr, factored=False, bounded=bounded)
    factored = _run(lib, pr, factored=True, bounded=bounded)
    for name, a in dense.items():
        b = factored[name]
        scale = max(float(np.abs(a).max()), 1e-300)
        assert float(np.abs(a - b).max()) <= 1e-12 * scale, name
    if bounded:  # the box QP clamped some controls: its branch was taken
        assert np.any(np.isclose(np.abs(factored["k"]), 0.03, rtol=0, atol=1e-12))


def test_value_hessians_and_the_dense_q_are_mirrored_exactly(monkeypatch):
    """Vxx[t] (t < T) and the dense pass's Q[t] are stored symmetric: their upper triangles
    copied from the lower ones (mirror_lower, in blocks of 8 x 8), so they equal their
    transposes bit for bit. nv 9: Vxx 18 x 18 and Q up to 21 x 21 span several blocks,
    the last ones partial."""
    import sys
    module = sys.modules[__name__]
    monkeypatch.setattr(module, "NV", 9)
    monkeypatch.setattr(module, "NDX", 18)
    lib = load_library().kernels
    pr = _problem()
    for factored in (False, True):
        out, Q = _run(lib, pr, factored=factored, bounded=False, raw=True)
        for t in range(pr["T"]):
            V = out["Vxx"][t]
            assert np.array_equal(V, V.T), (factored, t)
            if not factored:
                assert np.array_equal(Q[t], Q[t].T), t
            Quu = Q[t][module.NDX:, module.NDX:]
            assert np.array_equal(Quu, Quu.T), (factored, t)
