"""Residuals ``r(q, v, u, a, λ)`` that costs are built from (Crocoddyl's residual models).

A residual is an expression in the knot's symbols (see :class:`KnotContext`): references that
may change from knot to knot are knot parameters, declared under the residual's name, so
knots that differ only in references share one compiled function.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.symbolic.dynamics import center_of_mass
from rh5opt.symbolic.kinematics import frame_placement, frame_velocity, reference_name
from rh5opt.symbolic.liegroup import difference
from rh5opt.symbolic.model import frame_index
from rh5opt.symbolic.spatial import SE3, log3, log6
from rh5opt.knots.kinematic_jacobians import com_tangent_jacobian, frame_tangent_jacobian
from rh5opt.knots.context import PLACEMENT_SIZE, KnotContext, placement_from_parameter, placement_parameter


class Residual:
    """Base class: ``nr`` rows, an expression, and the knot parameters it declares."""

    nr: int
    #: True when the residual reads the controls, accelerations or contact forces: on a
    #: terminal knot (state only) it is then zero, as in Crocoddyl.
    needs_controls: bool = False

    def expr(self, ctx: KnotContext, name: str) -> ca.SX:
        raise NotImplementedError

    def expr_and_jacobian(self, ctx: KnotContext, name: str, ext: ca.SX) -> tuple[ca.SX, ca.SX]:
        """The residual and its Jacobian with respect to ``ext`` (whose first ``nv`` entries
        are ``δq``), at ``δq = 0`` once substituted. By automatic differentiation here;
        residuals of the configuration alone override it with the chain rule of
        :mod:`.kinematic_jacobians`, a much smaller graph."""
        r = self.expr(ctx, name)
        return r, ca.jacobian(r, ext)

    def validate(self, model: pin.Model, contacts: dict) -> None:
        """Raise a clear error when the residual cannot live on this knot."""

    def parameters(self, name: str) -> dict[str, np.ndarray]:
        """Default parameter values (the references given at construction)."""
        return {}

    def parameter_fields(self) -> tuple[str, ...]:
        """The fields that only give :meth:`parameters` their values (the references): left
        out of the structure key (see :meth:`rh5opt.knots.costs.Cost.parameter_fields`)."""
        return ()


def _param(ctx: KnotContext, name: str, n: int) -> ca.SX:
    return ctx.param(name, n)


def _configuration_jacobian(ctx: KnotContext, r: ca.SX, dr_ddq: ca.SX, ext: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(r, ∂r/∂ext)`` for a residual of ``q`` alone: ``∂r/∂δq`` then zeros."""
    return r, ca.horzcat(dr_ddq, ca.SX(r.shape[0], ext.shape[0] - ctx.nv))


class _FrameResidual(Residual):
    """A residual of one frame's world placement ``(R, p)``: :meth:`of_placement` of the
    reference, a knot parameter ``<name>.ref`` of :attr:`reference_size` entries whose value
    is :meth:`reference_value`."""

    frame: str
    reference_size: ClassVar[int]

    def validate(self, model, contacts):
        frame_index(model, self.frame)

    def reference_value(self) -> np.ndarray:
        """The reference as the knot parameter holds it."""
        raise NotImplementedError

    def of_placement(self, ref: ca.SX, R: ca.SX, p: ca.SX) -> ca.SX:
        raise NotImplementedError

    def _reference(self, ctx: KnotContext, name: str) -> ca.SX:
        return _param(ctx, name + ".ref", self.reference_size)

    def parameters(self, name):
        return {name + ".ref": self.reference_value()}

    def expr(self, ctx, name):
        return self.of_placement(self._reference(ctx, name), *frame_placement(ctx.model, ctx.q, self.frame))

    def expr_and_jacobian(self, ctx, name, ext):
        ref = self._reference(ctx, name)
        r = self.of_placement(ref, *frame_placement(ctx.model, ctx.q, self.frame))
        jac = frame_tangent_jacobian(ctx.model, ctx.motions, self.frame,
                                     lambda R, p: self.of_placement(ref, R, p))
        return _configuration_jacobian(ctx, r, jac, ext)


@dataclass
class StateResidual(Residual):
    """``x ⊖ x_ref`` in the tangent space (size 2·nv)."""

    x_ref: np.ndarray

    def __post_init__(self):
        self.x_ref = np.asarray(self.x_ref, dtype=float)

    def expr(self, ctx, name):
        nq = ctx.nq
        ref = _param(ctx, name + ".ref", nq + ctx.nv)
        dq = difference(ctx.model, ref[:nq], ctx.q)
        return ca.vertcat(dq, ctx.v - ref[nq:])

    def parameter_fields(self):
        return ("x_ref",)

    def parameters(self, name):
        return {name + ".ref": self.x_ref}


@dataclass
class TangentLinearResidual(Residual):
    """``A (x ⊖ x_ref)``: a linear map of the state's tangent deviation, ``A`` (``nr × 2nv``)
    and ``x_ref`` knot parameters. ``triangular``: ``A`` is square upper-triangular and only
    its triangle is a parameter (row by row), so that ``½‖r‖²`` is a quadratic form
    ``½ dᵀ AᵀA d`` whose Gauss-Newton Hessian costs a third of a dense one (the MPC's
    cost-to-go, :mod:`rh5opt.mpc.cost_to_go`)."""

    nr: int
    triangular: bool = False

    def __post_init__(self):
        if isinstance(self.nr, bool) or int(self.nr) != self.nr or self.nr < 1:
            raise ValueError(f"a tangent linear residual needs nr ≥ 1 rows, not {self.nr!r}")
        self.nr = int(self.nr)

    def matrix(self, ctx, name) -> ca.SX:
        ndx = 2 * ctx.nv
        if self.triangular:
            if self.nr != ndx:
                raise ValueError(f"a triangular map is square: nr = {ndx}, not {self.nr}")
            entries = _param(ctx, name + ".A", ndx * (ndx + 1) // 2)
            A = ca.SX(ndx, ndx)
            at = 0
            for i in range(ndx):
                A[i, i:] = entries[at:at + ndx - i].T
                at += ndx - i
            return A
        return ca.reshape(_param(ctx, name + ".A", self.nr * ndx), self.nr, ndx)

    def expr(self, ctx, name):
        nq = ctx.nq
        ref = _param(ctx, name + ".ref", nq + ctx.nv)
        d = ca.vertcat(difference(ctx.model, ref[:nq], ctx.q), ctx.v - ref[nq:])
        return ca.mtimes(self.matrix(ctx, name), d)

    def parameters(self, name):
        return {name + ".ref": None, name + ".A": None}


@dataclass
class ControlResidual(Residual):
    """``u - u_ref``."""

    u_ref: np.ndarray | None = None
    needs_controls = True

    def expr(self, ctx, name):
        ref = _param(ctx, name + ".ref", ctx.nu)
        return ctx.u - ref

    def parameter_fields(self):
        return ("u_ref",)

    def parameters(self, name):
        return {name + ".ref": self.u_ref}


@dataclass
class FramePlacementResidual(_FrameResidual):
    """``log6(M_ref⁻¹ · M_frame)`` (size 6)."""

    frame: str
    placement: pin.SE3
    reference_size = PLACEMENT_SIZE

    def of_placement(self, ref, R, p):
        v, w = log6(SE3(*placement_from_parameter(ref)).inverse() * SE3(R, p))
        return ca.vertcat(v, w)

    def parameter_fields(self):
        return ("placement",)

    def reference_value(self):
        return placement_parameter(self.placement.rotation, self.placement.translation)


@dataclass
class FrameTranslationResidual(_FrameResidual):
    """``p_frame - p_ref`` (size 3)."""

    frame: str
    translation: np.ndarray
    reference_size = 3

    def of_placement(self, ref, R, p):
        return p - ref

    def parameter_fields(self):
        return ("translation",)

    def reference_value(self):
        return np.asarray(self.translation, dtype=float)


@dataclass
class FrameRotationResidual(_FrameResidual):
    """``log3(R_refᵀ R_frame)`` (size 3; the reference matrix in column-major order)."""

    frame: str
    rotation: np.ndarray
    reference_size = 9

    def of_placement(self, ref, R, p):
        return log3(ca.mtimes(ca.reshape(ref, 3, 3).T, R))

    def parameter_fields(self):
        return ("rotation",)

    def reference_value(self):
        return np.asarray(self.rotation, dtype=float).ravel(order="F")


@dataclass
class FrameVelocityResidual(Residual):
    """Spatial velocity of a frame minus a reference, in ``reference`` axes (size 6)."""

    frame: str
    velocity: np.ndarray
    reference: str = "local"

    def validate(self, model, contacts):
        frame_index(model, self.frame)
        reference_name(self.reference)

    def expr(self, ctx, name):
        ref = _param(ctx, name + ".ref", 6)
        return frame_velocity(ctx.model, ctx.q, ctx.v, self.frame, self.reference) - ref

    def parameter_fields(self):
        return ("velocity",)

    def parameters(self, name):
        return {name + ".ref": np.asarray(self.velocity, dtype=float)}


@dataclass
class CoMPositionResidual(Residual):
    """``c(q) - c_ref`` (size 3)."""

    com: np.ndarray

    nr = 3

    def expr(self, ctx, name):
        ref = _param(ctx, name + ".ref", 3)
        return center_of_mass(ctx.model, ctx.q) - ref

    def expr_and_jacobian(self, ctx, name, ext):
        return _configuration_jacobian(ctx, self.expr(ctx, name),
                                       com_tangent_jacobian(ctx.model, ctx.motions), ext)

    def parameter_fields(self):
        return ("com",)

    def parameters(self, name):
        return {name + ".ref": np.asarray(self.com, dtype=float)}


class _ContactResidual(Residual):
    """A residual on the force (or impulse) of one contact of the knot."""

    contact: str
    needs_controls = True

    def validate(self, model, contacts):
        if self.contact not in contacts:
            from rh5opt.util.errors import unknown_name_error

            raise unknown_name_error("contact", self.contact, contacts,
                                     context=f"this knot (a {type(self).__name__})")
        self._check_dim(contacts[self.contact])

    def _check_dim(self, contact) -> None:
        pass

    def force(self, ctx):
        if self.contact not in ctx.forces:
            raise ValueError(f"{type(self).__name__}: contact {self.contact!r} is not active "
                             "on this knot")
        return ctx.forces[self.contact]


@dataclass
class ContactForceResidual(_ContactResidual):
    """``λ - λ_ref`` of a contact (size 3 or 6)."""

    contact: str
    force_ref: np.ndarray | None = None

    def expr(self, ctx, name):
        f = self.force(ctx)
        return f - _param(ctx, name + ".ref", f.shape[0])

    def parameter_fields(self):
        return ("force_ref",)

    def parameters(self, name):
        return {name + ".ref": self.force_ref}


def yaw_parameter_name(name: str) -> str:
    """The knot parameter holding the heading ψ (rad) of a contact residual named ``name``."""
    return name + ".yaw"


def _unturn(c: ca.SX, s: ca.SX, vec: ca.SX) -> ca.SX:
    """``Rz(ψ)ᵀ v`` for ``c = cos ψ``, ``s = sin ψ`` and a 3-vector ``v``.

    With ψ = 0 the result is ``v`` to the last bit (``cos 0 = 1``, ``sin 0 = 0``), so a
    sole at heading 0 gives the rows of the world-aligned surface exactly.
    """
    return ca.vertcat(c * vec[0] + s * vec[1], c * vec[1] - s * vec[0], vec[2])


def surface_parameter_name(name: str) -> str:
    """The knot parameter holding the rotation ``S`` (9 entries, row-major) of the surface a
    contact residual named ``name`` touches: ``S`` maps the surface's frame (its normal the
    third column) to the world's."""
    return name + ".surface"


def surface_rotation_from_parameter(value) -> np.ndarray:
    """The 3×3 rotation of a :func:`surface_parameter_name` value (row-major)."""
    return np.asarray(value, dtype=float).reshape(3, 3)


def _unrotate(S: ca.SX, vec: ca.SX) -> ca.SX:
    """``Sᵀ v`` written entry by entry (``S`` a 3×3 symbol, ``v`` a 3-vector).

    With ``S = I`` each entry is ``1·vᵢ + 0·vⱼ + 0·vₖ = vᵢ`` to the last bit, so a contact on
    the floor gives the rows of the unrotated surface exactly."""
    return ca.vertcat(*[S[0, i] * vec[0] + S[1, i] * vec[1] + S[2, i] * vec[2] for i in range(3)])


def _turned_rows(ctx: KnotContext, name: str, A: np.ndarray, w: ca.SX, yaw_parameter: bool,
                 surface_parameter: bool = False) -> ca.SX:
    """``A w``, or with ``yaw_parameter`` the rows of ``A`` turned about the vertical by the
    knot parameter ψ: ``A · (Rz(ψ)ᵀ f, Rz(ψ)ᵀ τ)`` for ``w = (f[, τ])``, i.e. the rows of the
    surface frame ``Rz(ψ) R`` when ``A`` holds those of ``R``. With ``surface_parameter`` the
    wrench is first taken into the touched surface's frame by the knot parameter ``S``
    (``<name>.surface``): the rows of ``S Rz(ψ) R``, the heading turning about the surface's
    normal."""
    if surface_parameter:
        S = ca.reshape(_param(ctx, surface_parameter_name(name), 9), 3, 3).T  # row-major
        w = ca.vertcat(*[_unrotate(S, w[i:i + 3]) for i in range(0, w.shape[0], 3)])
    if yaw_parameter:
        psi = _param(ctx, yaw_parameter_name(name), 1)
        c, s = ca.cos(psi), ca.sin(psi)
        w = ca.vertcat(*[_unturn(c, s, w[i:i + 3]) for i in range(0, w.shape[0], 3)])
    return ca.mtimes(ca.DM(A), w)


def _surface_defaults(res, name: str) -> dict[str, np.ndarray]:
    """Default heading (0) and surface (the floor, ``S = I``) parameters of a contact
    residual that declares them."""
    out = {}
    if res.yaw_parameter:
        out[yaw_parameter_name(name)] = np.zeros(1)
    if res.surface_parameter:
        out[surface_parameter_name(name)] = np.eye(3).ravel()
    return out


def friction_cone_matrix(mu: float, n_facets: int = 4, inner: bool = False,
                         rotation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linearized Coulomb cone ``lb ≤ A f ≤ ub``: ``n_facets`` facets and a unilateral row.

    Facet ``i`` pairs the tangent ``t_i = (cos θ_i, sin θ_i, 0)`` with the normal:
    ``(±t_i - μ n)ᵀ f ≤ 0`` for ``θ_i = 2π i / n_facets``, ``i < n_facets/2``; the last row
    is ``nᵀ f ≥ 0``. ``inner=True`` shrinks ``μ`` by ``cos(π/n_facets)`` so the polygon lies
    inside the true cone; ``rotation`` maps the surface frame (normal +z) to the force's
    frame. Same rows and order as Crocoddyl's ``FrictionCone``.
    """
    if n_facets < 2 or n_facets % 2:
        raise ValueError(f"the friction cone needs an even number of facets ≥ 2, not {n_facets}")
    if mu <= 0:
        raise ValueError(f"friction coefficient must be positive, not {mu}")
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    theta = 2 * np.pi / n_facets
    mu_eff = mu * np.cos(theta / 2) if inner else mu
    rows = []
    for i in range(n_facets // 2):
        t = np.array([np.cos(theta * i), np.sin(theta * i), 0.0])
        for sign in (1.0, -1.0):
            rows.append((sign * t - mu_eff * np.array([0, 0, 1.0])) @ R.T)
    rows.append(R[:, 2])
    A = np.array(rows)
    lb = np.full(n_facets + 1, -np.inf)
    ub = np.zeros(n_facets + 1)
    lb[-1], ub[-1] = 0.0, np.inf
    return A, lb, ub


@dataclass
class FrictionConeResidual(_ContactResidual):
    """``A λ_linear`` for the linearized friction cone (pair with a barrier on its bounds).

    ``rotation`` is the surface frame; with ``yaw_parameter`` the surface is further turned
    about the vertical by a knot parameter ``<name>.yaw`` (ψ, rad, default 0): the rows of
    ``Rz(ψ) · rotation``, so soles at different headings share one compiled structure.
    With ``surface_parameter`` the touched surface's rotation ``S`` is the knot parameter
    ``<name>.surface`` (row-major, default ``I``, the floor): the rows of ``S · Rz(ψ) ·
    rotation`` (the heading about the surface's normal), so contacts on a platform, a tilted
    plane or a wall share the structure too, and ``S = I`` gives the floor's rows bit for bit.
    """

    contact: str
    mu: float = 0.7
    n_facets: int = 4
    inner: bool = False
    rotation: np.ndarray | None = None
    yaw_parameter: bool = False
    surface_parameter: bool = False

    def __post_init__(self):
        self.A, self.lb, self.ub = friction_cone_matrix(self.mu, self.n_facets, self.inner,
                                                        self.rotation)
        self.nr = self.A.shape[0]

    def expr(self, ctx, name):
        return _turned_rows(ctx, name, self.A, self.force(ctx)[0:3], self.yaw_parameter,
                            self.surface_parameter)

    def parameters(self, name):
        return _surface_defaults(self, name)


def cop_matrix(half_length: float, half_width: float,
               rotation: np.ndarray | None = None) -> np.ndarray:
    """``A`` with ``A w ≥ 0`` ⇔ the CoP of wrench ``w = (f, τ)`` lies in the rectangle.

    Thesis Eq. 3.7, written for a surface frame with rotation ``R`` (normal ``n = R e_z``,
    tangents ``t_x, t_y``): the CoP in surface coordinates is ``(-t_y·τ, t_x·τ)/(n·f)``, so
    ``|c_x| ≤ X`` and ``|c_y| ≤ Y`` read ``X n·f ∓ t_y·τ ≥ 0`` and ``Y n·f ± t_x·τ ≥ 0``.
    For ``R = I`` these are the thesis's rows; Crocoddyl's ``CoPSupport`` holds the same rows
    negated (``A w ≤ 0``) in the order (Y, Y, X, X).
    """
    if half_length <= 0 or half_width <= 0:
        raise ValueError(f"foot half sizes must be positive, got {half_length}, {half_width}")
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    n, tx, ty = R[:, 2], R[:, 0], R[:, 1]
    X, Y = half_length, half_width
    return np.array([
        np.concatenate([X * n, -ty]),
        np.concatenate([X * n, ty]),
        np.concatenate([Y * n, tx]),
        np.concatenate([Y * n, -tx]),
    ])


@dataclass
class CoPResidual(_ContactResidual):
    """``A w`` keeping the centre of pressure inside a rectangular sole (6D contacts).

    ``rotation`` and ``yaw_parameter`` (the heading ψ as the knot parameter ``<name>.yaw``)
    as for :class:`FrictionConeResidual`.
    """

    contact: str
    foot_size: tuple[float, float] = (0.2, 0.08)
    rotation: np.ndarray | None = None
    yaw_parameter: bool = False
    surface_parameter: bool = False

    def __post_init__(self):
        self.A = cop_matrix(self.foot_size[0] / 2, self.foot_size[1] / 2, self.rotation)
        self.lb, self.ub = np.zeros(4), np.full(4, np.inf)
        self.nr = 4

    def _check_dim(self, contact):
        if contact.dim != 6:
            raise ValueError(f"CoP residual on contact {self.contact!r}: the centre of pressure "
                             "needs a 6D (surface) contact, this one is 3D (a point)")

    def expr(self, ctx, name):
        return _turned_rows(ctx, name, self.A, self.force(ctx), self.yaw_parameter,
                            self.surface_parameter)

    def parameters(self, name):
        return _surface_defaults(self, name)


def wrench_cone_matrix(mu: float, half_length: float, half_width: float, n_facets: int = 4,
                       inner: bool = False, rotation: np.ndarray | None = None,
                       min_force: float = 0.0, max_force: float = np.inf
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contact wrench cone of a rectangular sole, ``lb ≤ A w ≤ ub`` with ``w = (f, τ)``.

    The wrenches (at the sole's centre) that four vertex forces ``fᵢ`` at ``(±X, ±Y, 0)``
    can make, each in the friction pyramid ``|fᵢₓ|, |fᵢᵧ| ≤ μ' fᵢ_z``, form a polyhedral
    cone; Caron, Pham and Nakamura (RSS 2015) eliminate the vertex forces in closed form.
    In surface coordinates ``(f, τ)`` (normal ``e_z``, ``X`` half-length along ``e_x``,
    ``Y`` half-width along ``e_y``) the half-spaces, in Crocoddyl's ``WrenchCone`` order and
    signs, are:

    * rows ``0 … n-1``: friction facets of the resultant, ``(±tᵢ - μ' e_z)·f ≤ 0`` as in
      :func:`friction_cone_matrix` (``n = n_facets``);
    * row ``n``: normal force, ``min_force ≤ f_z ≤ max_force``;
    * rows ``n+1 … n+4``: centre of pressure in the rectangle, ``±τₓ ≤ Y f_z`` and
      ``±τᵧ ≤ X f_z`` (the CoP is ``(-τᵧ, τₓ)/f_z``);
    * rows ``n+5 … n+8``: yaw torque above its minimum, for the four sign pairs
      ``(sₓ, sᵧ) = (+,+), (+,-), (-,+), (-,-)``:
      ``sₓ(Y fₓ - μ'τₓ) + sᵧ(X fᵧ - μ'τᵧ) - μ'(X+Y) f_z - τ_z ≤ 0``, i.e.
      ``τ_z ≥ -μ'(X+Y) f_z + |Y fₓ - μ'τₓ| + |X fᵧ - μ'τᵧ|``;
    * rows ``n+9 … n+12``: yaw torque below its maximum, same sign pairs:
      ``sₓ(Y fₓ + μ'τₓ) + sᵧ(X fᵧ + μ'τᵧ) - μ'(X+Y) f_z + τ_z ≤ 0``, i.e.
      ``τ_z ≤ μ'(X+Y) f_z - |Y fₓ + μ'τₓ| - |X fᵧ + μ'τᵧ|``.

    ``μ' = μ cos(π/n_facets)`` with ``inner=True`` (inscribed polygon), else ``μ``; the CoP
    and yaw rows are those of the four-facet pyramid with that ``μ'`` whatever ``n_facets``
    (as in Crocoddyl). ``lb = -∞, ub = 0`` except row ``n``. ``rotation`` ``R`` maps the
    surface frame to the wrench's frame: a surface row ``(α, β)`` becomes ``(Rα, Rβ)``.
    """
    if half_length <= 0 or half_width <= 0:
        raise ValueError(f"foot half sizes must be positive, got {half_length}, {half_width}")
    if not 0 <= min_force <= max_force:
        raise ValueError(f"normal force bounds need 0 ≤ min ≤ max, got {min_force}, {max_force}")
    A_f, _, _ = friction_cone_matrix(mu, n_facets, inner, None)
    mu_eff = -A_f[0, 2]  # the (possibly inscribed) coefficient of the facets
    X, Y = half_length, half_width
    ex, ey, ez = np.eye(3)
    surface = [np.concatenate([row, np.zeros(3)]) for row in A_f]
    surface += [np.concatenate([-Y * ez, ex]), np.concatenate([-Y * ez, -ex]),
                np.concatenate([-X * ez, ey]), np.concatenate([-X * ez, -ey])]
    signs = ((1, 1), (1, -1), (-1, 1), (-1, -1))
    for yaw in (-1.0, 1.0):  # τ_z ≥ τ_min, then τ_z ≤ τ_max
        for sx, sy in signs:
            surface.append(np.array([sx * Y, sy * X, -mu_eff * (X + Y),
                                     yaw * sx * mu_eff, yaw * sy * mu_eff, yaw]))
    S = np.array(surface)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    A = np.hstack([S[:, :3] @ R.T, S[:, 3:] @ R.T])
    lb = np.full(len(S), -np.inf)
    ub = np.zeros(len(S))
    lb[n_facets], ub[n_facets] = min_force, max_force
    return A, lb, ub


@dataclass
class WrenchConeResidual(_ContactResidual):
    """``A w`` for the contact wrench cone of a rectangular sole (6D contacts; pair with a
    barrier on ``lb, ub``). See :func:`wrench_cone_matrix` for the rows; same rows, order
    and bounds as Crocoddyl's ``WrenchCone``. ``foot_size`` is (length, width);
    ``rotation`` and ``yaw_parameter`` as for :class:`FrictionConeResidual`."""

    contact: str
    mu: float = 0.7
    foot_size: tuple[float, float] = (0.2, 0.08)
    n_facets: int = 4
    inner: bool = False
    rotation: np.ndarray | None = None
    min_force: float = 0.0
    max_force: float = np.inf
    yaw_parameter: bool = False
    surface_parameter: bool = False

    def __post_init__(self):
        self.A, self.lb, self.ub = wrench_cone_matrix(
            self.mu, self.foot_size[0] / 2, self.foot_size[1] / 2, self.n_facets, self.inner,
            self.rotation, self.min_force, self.max_force)
        self.nr = self.A.shape[0]

    def _check_dim(self, contact):
        if contact.dim != 6:
            raise ValueError(f"wrench cone residual on contact {self.contact!r}: the wrench cone "
                             "needs a 6D (surface) contact, this one is 3D (a point)")

    def expr(self, ctx, name):
        return _turned_rows(ctx, name, self.A, self.force(ctx), self.yaw_parameter,
                            self.surface_parameter)

    def parameters(self, name):
        return _surface_defaults(self, name)
