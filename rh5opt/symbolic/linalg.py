"""Small dense factorizations written out in CasADi operations.

CasADi's generic ``solve`` on SX expands a QR factorization with pivots chosen for the numbers
it never sees; for the symmetric positive-definite blocks of multibody dynamics (the 6×6
articulated inertia of a floating base, a KKT Schur complement) a plain Cholesky factorization
is shorter and exact, so it is written here.
"""

from __future__ import annotations

import casadi as ca


def cholesky(A):
    """Lower-triangular ``L`` with ``L Lᵀ = A`` for a symmetric positive-definite ``A``."""
    n = A.shape[0]
    L = [[0] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        inv = 1 / L[j][j]
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv
    return ca.vertcat(*[ca.horzcat(*row) for row in L])


def cho_solve(L, B):
    """Solve ``L Lᵀ X = B`` given the Cholesky factor ``L``.

    The entries of ``L`` and ``B`` are taken out once (``l[i][k]``, ``b[c][i]``): indexing an
    SX matrix is a call into CasADi per entry, and the substitutions reach each entry of
    ``L`` once per column of ``B`` (W2's six knot structures: 1.7 s of their symbolic build
    in ``SX`` indexing before). The expressions are the same, node for node."""
    n = L.shape[0]
    l = [[L[i, k] for k in range(i + 1)] for i in range(n)]
    cols = []
    for c in range(B.shape[1]):
        b = [B[i, c] for i in range(n)]
        y = [0] * n
        for i in range(n):
            s = b[i]
            row = l[i]
            for k in range(i):
                s = s - row[k] * y[k]
            y[i] = s / row[i]
        x = [0] * n
        for i in reversed(range(n)):
            s = y[i]
            for k in range(i + 1, n):
                s = s - l[k][i] * x[k]
            x[i] = s / l[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def spd_solve(A, B):
    """``A⁻¹ B`` for a symmetric positive-definite ``A`` via Cholesky."""
    return cho_solve(cholesky(A), B)
