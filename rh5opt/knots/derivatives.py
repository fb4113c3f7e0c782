"""Turn a knot's partial-derivative blocks into solver derivatives, for many knots at once.

The symbolic ``diff`` function of a knot gives, at a solved point, the KKT blocks ``M``, ``J``,
the residual Jacobian ``dr = ∂r/∂z`` and the cost blocks in the extended variables
``(z, d)`` with ``z = (δq, v, u)`` and ``d = (a, λ)``. Here, with stacked arrays of ``n``
knots of one structure:

    D = d(a, λ)/dz = -K⁻¹ dr,     K = [[M, -Jᵀ], [J, 0]]      (batched LAPACK solve)
    Lz  = s (g_z + Dᵀ g_d)
    Lzz = s (H_zz + H_zd D + (H_zd D)ᵀ + Dᵀ H_dd D)          (Gauss-Newton)

and the transition Jacobians of the integrator. ``s`` is ``dt`` on running knots, 1 otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rh5opt.knots.knot import KnotFunctions


@dataclass
class Derivatives:
    """Solver derivatives of ``n`` knots, stacked on the first axis, over ``z = (dx, u)``:
    ``Fz = [Fx | Fu]`` (n, ndx, nz), ``Lz = [Lx; Lu]`` (n, nz), ``Lzz`` (n, nz, nz); the
    usual blocks are views."""

    Fz: np.ndarray
    Lz: np.ndarray
    Lzz: np.ndarray

    @property
    def ndx(self) -> int:
        return self.Fz.shape[1]

    @property
    def Fx(self):
        return self.Fz[:, :, :self.ndx]

    @property
    def Fu(self):
        return self.Fz[:, :, self.ndx:]

    @property
    def Lx(self):
        return self.Lz[:, :self.ndx]

    @property
    def Lu(self):
        return self.Lz[:, self.ndx:]

    @property
    def Lxx(self):
        return self.Lzz[:, :self.ndx, :self.ndx]

    @property
    def Lxu(self):
        return self.Lzz[:, :self.ndx, self.ndx:]

    @property
    def Luu(self):
        return self.Lzz[:, self.ndx:, self.ndx:]


def _t(A: np.ndarray) -> np.ndarray:
    return np.swapaxes(A, -1, -2)


def kkt_sensitivities(M: np.ndarray, J: np.ndarray | None, B: np.ndarray) -> np.ndarray:
    """Solve ``[[M, -Jᵀ], [J, 0]] X = B`` for stacked KKT systems by the Schur complement.

    ``M⁻¹`` and ``(J M⁻¹ Jᵀ)⁻¹`` are formed explicitly (batched LAPACK inverses of 21×21 and
    12×12 matrices for RH5) so that every product with the many right-hand sides is a batched
    matrix product: several times faster than numpy's batched ``solve`` with 57 right-hand
    sides, which loops over LAPACK's ``gesv`` one system at a time.
    """
    nv = M.shape[-1]
    Minv = np.linalg.inv(M)
    B1, B2 = B[:, :nv, :], B[:, nv:, :]
    X1 = Minv @ B1
    if J is None or J.shape[1] == 0:
        return X1
    MinvJt = Minv @ _t(J)
    Sinv = np.linalg.inv(J @ MinvJt)
    y = Sinv @ (B2 - J @ X1)
    return np.concatenate([X1 + MinvJt @ y, y], axis=1)


def stage_derivatives(F: KnotFunctions, blocks: dict[str, np.ndarray]):
    """Sensitivities of the dynamics and cost of ``n`` knots, before any time integration.

    Returns ``(D, Lz, Lzz)``: ``D = d(a, λ)/dz`` (n, nv + nc, nz) from the KKT system, and
    the gradient and Gauss-Newton Hessian of the unscaled cost ``Σ wᵢ aᵢ(rᵢ)`` over
    ``z = (δq, v, u)``. These are the quantities of Crocoddyl's differential action model;
    :func:`knot_derivatives` (symplectic Euler, impulse) and :mod:`rh5opt.knots.rk4` (Runge-Kutta)
    build the discrete knot from them. Not for terminal knots (no dynamics).
    """
    nv, nc = F.nv, F.nc
    H_zz = blocks["H_zz"]
    n = H_zz.shape[0]
    g_z = blocks["g_z"].reshape(n, -1)  # column outputs may come as (n, k) or (n, k, 1)
    D = kkt_sensitivities(blocks["M"], blocks.get("J"), -blocks["dr"])  # (n, nv + nc, nz)
    Lz = g_z.copy()
    Lzz = H_zz.copy()
    if "g_d" in blocks:
        Lz += np.einsum("nij,ni->nj", D, blocks["g_d"].reshape(n, -1))
    if "H_zd" in blocks:
        C = blocks["H_zd"] @ D
        Lzz += C + _t(C)
    if "H_dd" in blocks:
        H_dd = blocks["H_dd"]
        if nc and not np.any(H_dd[:, :nv, :]) and not np.any(H_dd[:, :, :nv]):
            Dl = D[:, nv:, :]  # only the forces are costed (friction, CoP): a smaller product
            Lzz += _t(Dl) @ H_dd[:, nv:, nv:] @ Dl
        else:
            Lzz += _t(D) @ H_dd @ D
    return D, Lz, Lzz


#: Values of :func:`knot_derivatives`'s ``backend``: the compiled kernel or the numpy reference.
ASSEMBLY_BACKENDS = ("native", "numpy")

def knot_derivatives(F: KnotFunctions, blocks: dict[str, np.ndarray],
             backend: str | None = None) -> Derivatives:
    """Derivatives from the stacked ``diff`` blocks of ``n`` knots of structure ``F``.

    ``backend``: "native" (the C kernel of :mod:`rh5opt.runtime.derivatives`; raises
    NativeUnavailable if it cannot be had), "numpy" (the reference below) or None: native
    if available, else numpy with a warning once. Knots whose ``M`` or Schur complement the
    kernel cannot factor (not positive definite) are left to numpy's general inverses,
    with a warning once per structure naming the knot and what failed.
    """
    if backend is None and F.kind == "terminal":
        backend = "numpy"  # nothing to solve: a copy and a scaling, cheaper without the call
    if backend not in (None, *ASSEMBLY_BACKENDS):
        from rh5opt.util.errors import unknown_name_error

        raise unknown_name_error("assembly backend", backend, ASSEMBLY_BACKENDS)
    if backend != "numpy":
        from rh5opt.runtime.derivatives import AssemblyFailure, knot_derivatives_native
        from rh5opt.runtime.library import load_library, native_available, warn_once

        if backend == "native":
            load_library()
            ok = True
        else:
            ok, reason = native_available()
            if not ok:
                warn_once(f"assembly:{reason}",
                          f"rh5opt: the compiled knot assembly is unavailable ({reason}); "
                          "using numpy, 2-4x slower per knot (W2: ~38 instead of ~16 µs). "
                          "Pass backend='numpy' to choose it explicitly.")
        if ok:
            try:
                return Derivatives(*knot_derivatives_native(F, blocks))
            except AssemblyFailure as exc:
                warn_once(f"assembly-failure:{F.kind}:{F.nv}:{F.nc}:{F.nu}",
                          f"rh5opt: the compiled knot assembly could not factor a "
                          f"{F.kind} knot ({exc}); the {F.kind} knots of this structure are "
                          "recomputed by numpy's general inverses whenever that happens, "
                          "2-4x slower per knot (an indefinite mass matrix or a "
                          "rank-deficient contact Jacobian is usually a modelling error).")
    return _knot_derivatives_numpy(F, blocks)


def _knot_derivatives_numpy(F: KnotFunctions, blocks: dict[str, np.ndarray]) -> Derivatives:
    """The numpy reference of :func:`knot_derivatives` (batched LAPACK)."""
    nv, dt = F.nv, F.dt
    ndx, nz = 2 * nv, 2 * nv + F.nu
    scale = dt if F.kind == "running" else 1.0
    if F.kind == "terminal":
        H_zz = blocks["H_zz"]
        n = H_zz.shape[0]
        Lz, Lzz = scale * blocks["g_z"].reshape(n, -1), scale * H_zz
        return Derivatives(np.broadcast_to(np.eye(ndx), (n, ndx, ndx)).copy(), Lz, Lzz)
    D, Lz, Lzz = stage_derivatives(F, blocks)
    n = D.shape[0]
    Lz *= scale
    Lzz *= scale
    da = D[:, :nv, :]
    Fz = np.empty((n, ndx, nz))
    if F.kind == "impulse":
        Fz[:, :nv, :nv] = np.eye(nv)
        Fz[:, :nv, nv:] = 0.0
        Fz[:, nv:, :] = da
    else:
        Jq, Jv = blocks["Jq_int"], blocks["Jv_int"]
        Jv_da = Jv @ da  # (n, nv, nz)
        Fz[:, :nv, :] = dt * dt * Jv_da
        Fz[:, :nv, :nv] += Jq
        Fz[:, :nv, nv:ndx] += dt * Jv
        Fz[:, nv:, :] = dt * da
        Fz[:, nv:, nv:ndx] += np.eye(nv)
    return Derivatives(Fz, Lz, Lzz)


@dataclass
class KnotValues:
    """Values of one knot: next state, cost, weighted cost terms, forces and motion."""

    xnext: np.ndarray
    cost: float
    costs: np.ndarray
    forces: np.ndarray
    a: np.ndarray


def _entry_names(F: KnotFunctions, which: str, index: np.ndarray) -> list[str]:
    """Readable names of entries of ``x`` (``q[i]``/``v[i]``), ``u`` or ``p`` (its slot)."""
    if which == "x":
        nq = F.calc.size1_in(0) - F.nv
        return [f"q[{i}]" if i < nq else f"v[{i - nq}]" for i in index]
    if which == "p":
        names = []
        for i in index:
            slot = next(name for name, (start, n) in F.params.slots.items() if start <= i < start + n)
            names.append(f"p[{i}] ({slot!r}[{i - F.params.slots[slot][0]}])")
        return names
    return [f"u[{i}]" for i in index]


def check_inputs(F: KnotFunctions, x, u, p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x, u, p`` as float arrays of the knot's sizes; a ``ValueError`` names wrong sizes and
    every non-finite entry (a NaN in a state would otherwise surface as NaN derivatives far
    from its cause). Only in the inspection path: the compiled batched path has no checks."""
    sizes = {"x": F.calc.size1_in(0), "u": F.nu, "p": F.params.size}
    out = []
    for which, value in (("x", x), ("u", u), ("p", p)):
        arr = np.asarray([] if value is None else value, dtype=float).ravel()
        if arr.size != sizes[which]:
            raise ValueError(f"{F.kind} knot: {which} needs {sizes[which]} values, got {arr.size}")
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            shown = ", ".join(f"{name} = {arr[i]}" for name, i in
                              zip(_entry_names(F, which, bad[:8]), bad[:8]))
            more = f" and {bad.size - 8} more" if bad.size > 8 else ""
            raise ValueError(f"{F.kind} knot: {which} has {bad.size} non-finite "
                             f"entr{'y' if bad.size == 1 else 'ies'}: {shown}{more}")
        out.append(arr)
    return out[0], out[1], out[2]


def evaluate(F: KnotFunctions, x, u, p) -> tuple[KnotValues, Derivatives]:
    """Value and derivatives of one knot, through the (uncompiled) CasADi functions.

    The batched, compiled path is :class:`rh5opt.knots.batch.KnotBatch`; this one is for
    tests and interactive inspection. Inputs are checked (:func:`check_inputs`). For a
    Runge-Kutta knot use :meth:`KnotModel.evaluate` (or :func:`rh5opt.knots.rk4.evaluate`).
    """
    x, u, p = check_inputs(F, x, u, p)
    out = [np.asarray(o, dtype=float) for o in F.calc(x, u, p)]
    values = KnotValues(out[0].ravel(), float(out[1].item()), out[2].ravel(), out[3].ravel(), out[4].ravel())
    d = np.concatenate([values.a, values.forces])
    blocks = {name: np.asarray(b, dtype=float)[None] for name, b in
              zip(F.blocks, F.diff(x, u, p, d))}
    return values, knot_derivatives(F, blocks)
