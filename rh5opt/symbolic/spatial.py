"""Spatial algebra on CasADi expressions, in Pinocchio's conventions.

Pinocchio's own CasADi bindings (``pinocchio.casadi``) are not shipped in the PyPI wheels, so
this module provides the pieces the multibody algorithms need, written against CasADi's SX/DM
API so that the same code builds symbolic graphs and evaluates numbers.

Conventions (those of Pinocchio):

* a placement ``M = (R, p)`` maps coordinates of the child frame to the parent frame;
* spatial motions are pairs ``(v, w)`` (linear, angular), spatial forces pairs ``(f, n)``
  (force, moment), each a 3×1 column;
* ``act``/``act_inv`` change the frame a motion or force is expressed in;
* ``exp3``/``log3``/``exp6``/``log6`` and their right Jacobians ``jexp3``… follow
  ``pinocchio.exp3``, ``pinocchio.Jexp3`` and friends.

Rotations and translations are kept as separate 3×3 / 3×1 matrices rather than 4×4 homogeneous
matrices: SX simplifies products with structural zeros and ones, which keeps joint transforms
of single-axis joints cheap.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca

Expr = ca.SX | ca.DM | ca.MX

# Below this rotation angle the closed forms of exp/log and their Jacobians are replaced by
# Taylor series (terms up to θ⁸, truncation error < 3e-18 relative at the switch). The closed
# forms of (1 - cos θ)/θ², (θ - sin θ)/θ³ and of the log6/jlog3 coefficient cancel: their
# relative rounding errors grow like 2ε/θ², 6ε/θ² and 24ε/θ⁴ (ε = 1.1e-16), and those of
# their AD derivatives by another 1/θ² — at θ = 1e-4 the derivatives were wrong by 80-380 %.
# At 0.1 the closed forms are accurate to < 3e-11 (values) where they take over.
SMALL_ANGLE = 0.1


class SE3(NamedTuple):
    """A rigid placement (rotation ``R`` 3×3, translation ``p`` 3×1)."""

    R: Expr
    p: Expr

    def __mul__(self, other: "SE3") -> "SE3":  # type: ignore[override]
        return SE3(ca.mtimes(self.R, other.R), self.p + ca.mtimes(self.R, other.p))

    def inverse(self) -> "SE3":
        Rt = self.R.T
        return SE3(Rt, -ca.mtimes(Rt, self.p))

    def act_point(self, x: Expr) -> Expr:
        return self.p + ca.mtimes(self.R, x)

    def act_motion(self, v: Expr, w: Expr) -> tuple[Expr, Expr]:
        Rw = ca.mtimes(self.R, w)
        return ca.mtimes(self.R, v) + ca.cross(self.p, Rw), Rw

    def act_inv_motion(self, v: Expr, w: Expr) -> tuple[Expr, Expr]:
        Rt = self.R.T
        return ca.mtimes(Rt, v - ca.cross(self.p, w)), ca.mtimes(Rt, w)

    def act_force(self, f: Expr, n: Expr) -> tuple[Expr, Expr]:
        Rf = ca.mtimes(self.R, f)
        return Rf, ca.mtimes(self.R, n) + ca.cross(self.p, Rf)

    def act_inv_force(self, f: Expr, n: Expr) -> tuple[Expr, Expr]:
        Rt = self.R.T
        return ca.mtimes(Rt, f), ca.mtimes(Rt, n - ca.cross(self.p, f))

    def action(self) -> Expr:
        """The 6×6 matrix acting on motions ``[v; w]`` (Pinocchio's ``toActionMatrix``)."""
        return ca.vertcat(
            ca.horzcat(self.R, ca.mtimes(skew(self.p), self.R)),
            ca.horzcat(ca.SX.zeros(3, 3) if _is_sx(self.R) else ca.DM.zeros(3, 3), self.R),
        )

    def action_inverse(self) -> Expr:
        """The 6×6 matrix of ``act_inv_motion``."""
        return self.inverse().action()


def _is_sx(x: Expr) -> bool:
    return isinstance(x, ca.SX)


def skew(a: Expr) -> Expr:
    """The matrix ``[a]×`` with ``[a]× b = a × b``."""
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def unskew(S: Expr) -> Expr:
    """The vector of the skew part of ``S`` (``(S - Sᵀ)/2`` read as a cross-product matrix)."""
    return 0.5 * ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1])


def motion_cross_motion(v1, w1, v2, w2) -> tuple[Expr, Expr]:
    """Spatial cross product ``(v1, w1) × (v2, w2)`` of two motions."""
    return ca.cross(w1, v2) + ca.cross(v1, w2), ca.cross(w1, w2)


def motion_cross_force(v, w, f, n) -> tuple[Expr, Expr]:
    """Dual cross product ``(v, w) ×* (f, n)`` of a motion acting on a force."""
    return ca.cross(w, f), ca.cross(w, n) + ca.cross(v, f)


class Inertia(NamedTuple):
    """Spatial inertia: mass, centre of mass ``c`` and rotational inertia ``Ic`` about it."""

    mass: float | Expr
    c: Expr
    Ic: Expr

    def apply(self, v: Expr, w: Expr) -> tuple[Expr, Expr]:
        """Momentum ``I·(v, w)`` as a force pair."""
        f = self.mass * (v - ca.cross(self.c, w))
        return f, ca.mtimes(self.Ic, w) + ca.cross(self.c, f)

    def matrix(self) -> Expr:
        """The 6×6 matrix of ``apply`` (Pinocchio's ``Inertia.matrix()``)."""
        m, C = self.mass, skew(self.c)
        return ca.vertcat(
            ca.horzcat(m * ca.DM.eye(3), -m * C),
            ca.horzcat(m * C, self.Ic - m * ca.mtimes(C, C)),
        )


def quaternion_to_rotation(quat: Expr) -> Expr:
    """Rotation matrix of a unit quaternion stored ``(x, y, z, w)``, as Eigen computes it."""
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    tx, ty, tz = 2 * x, 2 * y, 2 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return ca.vertcat(
        ca.horzcat(1 - (tyy + tzz), txy - twz, txz + twy),
        ca.horzcat(txy + twz, 1 - (txx + tzz), tyz - twx),
        ca.horzcat(txz - twy, tyz + twx, 1 - (txx + tyy)),
    )


def rotation_to_quaternion(R: Expr) -> Expr:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix, with ``w ≥ 0``.

    Uses the branch on the largest diagonal term (Shepperd's method) through ``if_else`` so
    that it stays well conditioned for every rotation.
    """
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    candidates = []
    # branch w largest
    s = ca.sqrt(ca.fmax(1 + tr, 1e-300)) * 2
    candidates.append(ca.vertcat((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                                 (R[1, 0] - R[0, 1]) / s, 0.25 * s))
    s = ca.sqrt(ca.fmax(1 + R[0, 0] - R[1, 1] - R[2, 2], 1e-300)) * 2
    candidates.append(ca.vertcat(0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s,
                                 (R[2, 1] - R[1, 2]) / s))
    s = ca.sqrt(ca.fmax(1 - R[0, 0] + R[1, 1] - R[2, 2], 1e-300)) * 2
    candidates.append(ca.vertcat((R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s,
                                 (R[0, 2] - R[2, 0]) / s))
    s = ca.sqrt(ca.fmax(1 - R[0, 0] - R[1, 1] + R[2, 2], 1e-300)) * 2
    candidates.append(ca.vertcat((R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s,
                                 (R[1, 0] - R[0, 1]) / s))
    q = ca.if_else(
        tr > 0, candidates[0],
        ca.if_else(ca.logic_and(R[0, 0] > R[1, 1], R[0, 0] > R[2, 2]), candidates[1],
                   ca.if_else(R[1, 1] > R[2, 2], candidates[2], candidates[3])))
    return ca.if_else(q[3] < 0, -q, q)


def _angle_coefficients(theta2: Expr):
    """``(sin θ/θ, (1-cos θ)/θ², (θ - sin θ)/θ³)`` with Taylor series near θ = 0."""
    theta = ca.sqrt(theta2 + 1e-300)
    small = theta < SMALL_ANGLE
    t = theta2
    a = ca.if_else(small, 1 - t / 6 * (1 - t / 20 * (1 - t / 42 * (1 - t / 72))),
                   ca.sin(theta) / theta)
    # (1 - cos θ)/θ² = ½ (sin(θ/2)/(θ/2))²: no cancellation
    half = ca.sin(theta / 2) / (theta / 2)
    b = ca.if_else(small, 0.5 * (1 - t / 12 * (1 - t / 30 * (1 - t / 56 * (1 - t / 90)))),
                   0.5 * half * half)
    c = ca.if_else(small, (1 - t / 20 * (1 - t / 42 * (1 - t / 72 * (1 - t / 110)))) / 6,
                   (theta - ca.sin(theta)) / (theta2 * theta))
    return a, b, c


def exp3(w: Expr) -> Expr:
    """Rotation ``exp([w]×)`` (Rodrigues)."""
    a, b, _ = _angle_coefficients(ca.dot(w, w))
    W = skew(w)
    return ca.DM.eye(3) + a * W + b * ca.mtimes(W, W)


def jexp3(w: Expr) -> Expr:
    """Right Jacobian of ``exp3``: ``exp3(w + δ) ≈ exp3(w)·exp3(jexp3(w) δ)``."""
    _, b, c = _angle_coefficients(ca.dot(w, w))
    W = skew(w)
    return ca.DM.eye(3) - b * W + c * ca.mtimes(W, W)


def log3(R: Expr) -> Expr:
    """Rotation vector ``w`` with ``exp3(w) = R`` and ``|w| ≤ π``.

    Near the identity the axis comes from the skew part of ``R``; near ``θ = π`` (where the
    skew part vanishes) from the symmetric part, with the sign taken from the skew part.
    """
    cos_t = ca.fmin(ca.fmax(0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1), -1.0), 1.0)
    s = unskew(R)  # = sin θ · axis
    # sqrt(|s|² + tiny) rather than norm_2: its derivative stays finite (zero) at the
    # identity, where tangent-space Jacobians of residuals are most often taken.
    sin_t = ca.sqrt(ca.dot(s, s) + 1e-300)
    theta = ca.atan2(sin_t, cos_t)
    small = theta < SMALL_ANGLE
    t2 = theta * theta
    factor = ca.if_else(small, 1 + t2 / 6 + 7 * t2**2 / 360 + 31 * t2**3 / 15120
                        + 127 * t2**4 / 604800, theta / ca.fmax(sin_t, 1e-300))
    generic = factor * s
    # Near π: R ≈ 2 a aᵀ - I, so a_i² = (R_ii - cos θ)/(1 - cos θ).
    one_minus = ca.fmax(1 - cos_t, 1e-300)
    axis_sq = ca.vertcat(*[ca.fmax((R[i, i] - cos_t) / one_minus, 0.0) for i in range(3)])
    axis_abs = ca.sqrt(axis_sq)
    signs = ca.vertcat(*[ca.if_else(s[i] >= 0, 1.0, -1.0) for i in range(3)])
    near_pi = theta * axis_abs * signs
    return ca.if_else(theta > 3.14159265358979 - 1e-3, near_pi, generic)


def jlog3(R: Expr) -> Expr:
    """Right Jacobian of ``log3`` (inverse of ``jexp3(log3(R))``)."""
    w = log3(R)
    theta2 = ca.dot(w, w)
    theta = ca.sqrt(theta2 + 1e-300)
    small = theta < SMALL_ANGLE
    # coefficient of [w]×² : 1/θ² - (1 + cos θ)/(2 θ sin θ)
    d = ca.if_else(small, 1.0 / 12 + theta2 / 720 + theta2**2 / 30240 + theta2**3 / 1209600
                   + theta2**4 / 47900160,
                   1 / theta2 - (1 + ca.cos(theta)) / (2 * theta * ca.sin(theta)))
    W = skew(w)
    return ca.DM.eye(3) + 0.5 * W + d * ca.mtimes(W, W)


def exp6(v: Expr, w: Expr) -> SE3:
    """Placement ``exp(ν)`` of a twist ``ν = (v, w)`` (Pinocchio's ``exp6``)."""
    a, b, c = _angle_coefficients(ca.dot(w, w))
    W = skew(w)
    W2 = ca.mtimes(W, W)
    R = ca.DM.eye(3) + a * W + b * W2
    V = ca.DM.eye(3) + b * W + c * W2
    return SE3(R, ca.mtimes(V, v))


def log6(M: SE3) -> tuple[Expr, Expr]:
    """Twist ``(v, w)`` with ``exp6(v, w) = M`` (Pinocchio's ``log6``)."""
    w = log3(M.R)
    theta2 = ca.dot(w, w)
    theta = ca.sqrt(theta2 + 1e-300)
    small = theta < SMALL_ANGLE
    # V⁻¹ = I - [w]×/2 + e [w]×², e = (1 - θ sin θ / (2(1 - cos θ))) / θ²
    e = ca.if_else(small, 1.0 / 12 + theta2 / 720 + theta2**2 / 30240 + theta2**3 / 1209600
                   + theta2**4 / 47900160,
                   (1 - theta * ca.sin(theta) / (2 * (1 - ca.cos(theta)))) / theta2)
    W = skew(w)
    Vinv = ca.DM.eye(3) - 0.5 * W + e * ca.mtimes(W, W)
    return ca.mtimes(Vinv, M.p), w


def _jexp6_coupling(v: Expr, w: Expr) -> Expr:
    """Upper-right block of ``jexp6``, by differentiating the group law to first order.

    ``exp6(ν)⁻¹·exp6(ν + δ) ≈ I + (Jexp6(ν) δ)^``; differentiating the first-order chart of the
    left side with respect to the angular part of ``δ`` at ``δ = 0`` gives the coupling block
    without a hand-derived closed form.
    """
    sym = ca.SX if not isinstance(v, ca.MX) else ca.MX
    d = sym.sym("d", 3)
    if isinstance(v, ca.DM) and isinstance(w, ca.DM):
        vs, ws = sym.sym("v", 3), sym.sym("w", 3)
    else:
        vs, ws = v, w
    M0 = exp6(vs, ws)
    M1 = exp6(vs, ws + d)
    rel = M0.inverse() * M1
    coupling = ca.substitute(ca.jacobian(rel.p, d), d, ca.DM.zeros(3))
    if isinstance(v, ca.DM) and isinstance(w, ca.DM):
        return ca.Function("coupling", [vs, ws], [coupling])(v, w)
    return coupling


def jexp6(v: Expr, w: Expr) -> Expr:
    """Right Jacobian of ``exp6`` (Pinocchio's ``Jexp6``), 6×6 with ``(v, w)`` ordering."""
    A = jexp3(w)
    B = _jexp6_coupling(v, w)
    Z = ca.DM.zeros(3, 3)
    return ca.vertcat(ca.horzcat(A, B), ca.horzcat(Z, A))


def jlog6(M: SE3) -> Expr:
    """Right Jacobian of ``log6`` (Pinocchio's ``Jlog6``): the inverse of ``jexp6(log6(M))``."""
    v, w = log6(M)
    Ainv = jlog3(M.R)
    B = _jexp6_coupling(v, w)
    Z = ca.DM.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Ainv, -ca.mtimes(Ainv, ca.mtimes(B, Ainv))), ca.horzcat(Z, Ainv))
