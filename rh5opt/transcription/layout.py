"""The whole NLP from its stages: variable and constraint layout, sparse assembly, guesses.

Variables are ordered knot by knot, ``w = (z_0, z_1, …, z_T)`` with ``z_k = (δx_k, u_k,
d_k)`` (terminal: ``δx_T``), and constraints likewise, ``g = (g_0, …, g_{T-1})`` with
``g_k = (dynamics, defect, inequalities)``, so the KKT matrix is banded.

Knots of one structure are evaluated together: their ``z`` are gathered from ``w`` into a
matrix with one column per knot and the stage function is ``map``-ped over the columns, so
the NLP's expression graph holds a handful of nodes per structure whatever the number of
knots. Each stage function returns the nonzeros of its Jacobian / Hessian block; a single
gather puts all of them (and the constant ``−I`` of the defects in ``δx_{k+1}``) into the
column-major order of the global sparse matrix. The Hessian is block diagonal, one block per
knot (see :mod:`.stages`).

Free phase durations (issue 26, :mod:`rh5opt.knots.free_dt`): each group of tied free
time steps is one variable ``τ_g``, after all the knots' own variables, ``w = (z_0, …, z_T,
τ_1, …, τ_G)``; a free-dt knot's stage functions take ``(z_k, τ_g)``. Its Jacobian entries
in ``τ_g`` have rows of their own (each knot's constraints), its Hessian and gradient
entries in ``τ_g`` are summed over the group's knots (a constant 0/1 assembly matrix), and
the Hessian adds a dense ``τ`` row to each knot's block: the KKT matrix stays banded but
for ``G`` bordering rows and columns. ``problem.info["time_weight"]`` adds
``w_time · n_g τ_g`` (``n_g`` the group's running knots) to the objective.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from rh5opt.problem import Problem
from rh5opt.transcription.chart import numeric
from rh5opt.transcription.stages import Stage


@dataclass
class Group:
    """The knots that share one stage (one knot structure)."""

    stage: Stage
    knots: np.ndarray         # knot indices, 0..T
    params: np.ndarray        # (n_P, n): columns P_k = (x̄_k, x̄_{k+1}, p_k)
    functions: dict           # "val", "grad", "jac", "hess": compiled or symbolic


def _summed(n: int, positions: np.ndarray, values):
    """The length-``n`` vector with ``values[j]`` added at ``positions[j]`` (every position
    present): a permutation where they are distinct, else a 0/1 assembly matrix."""
    positions = np.asarray(positions, dtype=np.int64)
    if positions.size == n and np.unique(positions).size == n:
        return values[np.argsort(positions).tolist()]
    A = ca.DM(ca.Sparsity.triplet(n, positions.size, positions.tolist(),
                                  list(range(positions.size))), 1.0)
    return ca.mtimes(A, values)


def _sparse(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray):
    """Column-major order of the given triplets and the sparsity they form."""
    order = np.lexsort((rows, cols))
    sp = ca.Sparsity.triplet(n_rows, n_cols, rows[order].tolist(), cols[order].tolist())
    if sp.nnz() != rows.size:
        raise AssertionError("duplicate entries in an assembled sparse matrix")
    return order, sp


class Transcription:
    """A :class:`Problem` as an NLP ``min f(w) s.t. g_lb ≤ g(w) ≤ g_ub, w_lb ≤ w ≤ w_ub``."""

    def __init__(self, problem: Problem, stages: dict[int, Stage], functions: dict[int, dict],
                 xbar: list[np.ndarray]):
        self.problem = problem
        self.model = problem.robot.model
        self.knots = problem.all_knots
        self.T = problem.T
        self.xbar = [np.asarray(x, dtype=float).copy() for x in xbar]
        self.stages = [stages[id(k.structure)] for k in self.knots]
        nz = np.array([s.n_own for s in self.stages])
        ng = np.array([s.ng for s in self.stages])
        self.z_offset = np.concatenate([[0], np.cumsum(nz)])
        self.g_offset = np.concatenate([[0], np.cumsum(ng)])
        self.n_g = int(self.g_offset[-1])
        #: the free time-step groups (problem.info["time_steps"]) and their variables' index
        self.time_steps = {name: dict(g) for name, g in
                           (problem.info.get("time_steps") or {}).items()}
        self.dt_index = {name: int(self.z_offset[-1]) + i for i, name in enumerate(self.time_steps)}
        self.n_w = int(self.z_offset[-1]) + len(self.time_steps)
        group_of = {k: name for name, g in self.time_steps.items() for k in g["knots"]}
        self._dt_of = {}
        for k, s in enumerate(self.stages):
            if s.time_step != (k in group_of):
                raise ValueError(f"knot {k}: its structure's time step is "
                                 f"{'free' if s.time_step else 'fixed'} but "
                                 f"problem.info['time_steps'] {'omits' if s.time_step else 'lists'} it")
            if s.time_step:
                self._dt_of[k] = group_of[k]

        by_structure: dict[int, list[int]] = {}
        for i, k in enumerate(self.knots):
            by_structure.setdefault(id(k.structure), []).append(i)
        self.groups = []
        for key, ids in by_structure.items():
            stage = stages[key]
            cols = []
            for i in ids:
                nxt = [self.xbar[i + 1]] if stage.dynamic else []
                cols.append(np.concatenate([self.xbar[i], *nxt, self.knots[i].parameter_vector()]))
            self.groups.append(Group(stage, np.array(ids), np.array(cols).T, functions[key]))
        #: knot -> (its group, its column in the group's matrices)
        self._where = {int(k): (grp, col) for grp in self.groups for col, k in enumerate(grp.knots)}

    # -- indices ------------------------------------------------------------------------
    def z_slice(self, k: int) -> slice:
        return slice(int(self.z_offset[k]), int(self.z_offset[k + 1]))

    def g_slice(self, k: int) -> slice:
        return slice(int(self.g_offset[k]), int(self.g_offset[k + 1]))

    def z_index(self, k: int) -> np.ndarray:
        """Indices into ``w`` of knot ``k``'s stage ``z``: its own variables, then its
        group's time step on a free-dt knot."""
        own = np.arange(self.z_offset[k], self.z_offset[k + 1], dtype=np.int64)
        if k in self._dt_of:
            return np.concatenate([own, [self.dt_index[self._dt_of[k]]]])
        return own

    def _z_index(self, group: Group) -> list[int]:
        """Indices into ``w`` of the group's ``z`` matrix, column-major (knot by knot)."""
        return np.concatenate([self.z_index(int(k)) for k in group.knots]).tolist()

    def _g_index(self, group: Group) -> list[int]:
        return np.concatenate([np.arange(self.g_offset[k], self.g_offset[k + 1])
                               for k in group.knots]).astype(int).tolist()

    def _defect_links(self) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of the ``−I`` of each defect in the next knot's ``δx``."""
        rows, cols = [], []
        for k in range(self.T):
            s = self.stages[k]
            r0 = self.g_offset[k] + s.defect_offset
            rows.append(r0 + np.arange(s.n_defect))
            cols.append(self.z_offset[k + 1] + np.arange(s.n_defect))
        return np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64)

    # -- bounds and guesses ---------------------------------------------------------------
    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``w_lb, w_ub, g_lb, g_ub``; ``δx_0 = 0`` (the initial state is given) and the
        controls within the problem's control limits."""
        w_lb, w_ub = np.full(self.n_w, -np.inf), np.full(self.n_w, np.inf)
        z0 = self.z_slice(0)
        w_lb[z0.start:z0.start + self.stages[0].ndx] = 0.0
        w_ub[z0.start:z0.start + self.stages[0].ndx] = 0.0
        u_lb, u_ub = self.problem.control_limits()
        for k in range(self.T):
            if u_lb[k] is None:
                continue
            s, start = self.stages[k], self.z_offset[k] + self.stages[k].ndx
            w_lb[start:start + s.nu] = u_lb[k]
            w_ub[start:start + s.nu] = u_ub[k]
        for name, g in self.time_steps.items():
            w_lb[self.dt_index[name]], w_ub[self.dt_index[name]] = g["min"], g["max"]
        g_lb = np.concatenate([s.g_lb for s in self.stages])
        g_ub = np.concatenate([s.g_ub for s in self.stages])
        return w_lb, w_ub, g_lb, g_ub

    def pack(self, dxs, us, ds, time_steps=None) -> np.ndarray:
        """``w`` from the knots' variables and the groups' time steps (default: their
        values in ``problem.info["time_steps"]``)."""
        w = np.zeros(self.n_w)
        for name, g in self.time_steps.items():
            w[self.dt_index[name]] = float((time_steps or {}).get(name, g["value"]))
        for k, s in enumerate(self.stages):
            o = self.z_offset[k]
            w[o:o + s.ndx] = dxs[k]
            if s.dynamic:
                w[o + s.ndx:o + s.ndx + s.nu] = us[k]
                w[o + s.ndx + s.nu:o + s.n_own] = ds[k]
        return w

    def unpack(self, w: np.ndarray):
        """``(xs, us, ds)`` from ``w``: states ``x̄_k ⊞ δx_k`` in Pinocchio's convention."""
        retract, _ = numeric(self.model)
        xs, us, ds = [], [], []
        for k, s in enumerate(self.stages):
            z = w[self.z_slice(k)]
            xs.append(np.asarray(retract(self.xbar[k], z[:s.ndx]).full()).ravel())
            if s.dynamic:
                us.append(z[s.ndx:s.ndx + s.nu].copy())
                ds.append(z[s.ndx + s.nu:].copy())
        return xs, us, ds

    def unpack_time_steps(self, w: np.ndarray) -> dict[str, float]:
        """The groups' time steps in ``w`` (s, by group; empty for a fixed-timing problem)."""
        return {name: float(w[i]) for name, i in self.dt_index.items()}

    def dynamics_guess(self, us) -> list[np.ndarray]:
        """``d_k`` solving each knot's dynamics at ``x̄_k`` and ``us[k]``.

        The dynamics residual is linear in ``d = (a, λ)`` (inverse dynamics and the frame
        acceleration/velocity constraint are linear in the accelerations and the forces),
        so one Newton step from ``d = 0`` solves it.
        """
        ds = []
        for k in range(self.T):
            grp, col = self._where[k]
            s = grp.stage
            tau = [self.time_steps[self._dt_of[k]]["value"]] if s.time_step else []
            z = np.concatenate([np.zeros(s.ndx), us[k], np.zeros(s.nd), tau])
            g, jnz = (np.asarray(ca.DM(o).full()).ravel()
                      for o in grp.functions["jac"](z, grp.params[:, col]))
            K = np.zeros((s.nd, s.nd))
            m = (s.jac_rows < s.nd) & (s.jac_cols >= s.ndx + s.nu) & (s.jac_cols < s.n_own)
            K[s.jac_rows[m], s.jac_cols[m] - s.ndx - s.nu] = jnz[m]
            ds.append(np.linalg.solve(K, -g[:s.nd]))
        return ds

    # -- the NLP as CasADi functions ------------------------------------------------------
    def functions(self) -> dict[str, ca.Function]:
        """``nlp(x, p) -> (f, g)`` and the oracle functions Ipopt needs (CasADi names)."""
        w = ca.MX.sym("w", self.n_w)
        p = ca.MX.sym("p", 0)
        sigma = ca.MX.sym("lam_f")
        lam = ca.MX.sym("lam_g", self.n_g)
        f_parts, g_parts, gf_parts, jnz_parts, hnz_parts = [], [], [], [], []
        g_pos, gf_pos, j_rows, j_cols, h_rows, h_cols = [], [], [], [], [], []
        for grp in self.groups:
            s, n = grp.stage, len(grp.knots)
            Z = ca.reshape(w[self._z_index(grp)], s.nz, n)
            P = ca.DM(grp.params)
            fn = grp.functions
            f_k, G = fn["val"].map(n)(Z, P)
            f_parts.append(ca.sum2(f_k))
            _, GF = fn["grad"].map(n)(Z, P)
            gf_parts.append(ca.vec(GF))
            gf_pos.append(np.concatenate([self.z_index(int(k)) for k in grp.knots]))
            if s.ng:
                g_parts.append(ca.vec(G))
                g_pos.append(np.array(self._g_index(grp)))
                _, JNZ = fn["jac"].map(n)(Z, P)
                jnz_parts.append(ca.vec(JNZ))
                for k in grp.knots:
                    j_rows.append(self.g_offset[k] + s.jac_rows)
                    j_cols.append(self.z_index(int(k))[s.jac_cols])
                LAM = ca.reshape(lam[self._g_index(grp)], s.ng, n)
            else:
                LAM = ca.MX(0, n)
            if s.hess_rows.size:
                HNZ = fn["hess"].map(n)(Z, P, sigma, LAM)
                hnz_parts.append(ca.vec(HNZ))
                for k in grp.knots:
                    # τ is last in z and in w, so an upper-triangular block stays so
                    index = self.z_index(int(k))
                    h_rows.append(index[s.hess_rows])
                    h_cols.append(index[s.hess_cols])
        f = sum(f_parts[1:], f_parts[0])
        weight = float(self.problem.info.get("time_weight", 0.0)) if self.time_steps else 0.0
        time_gradient = np.zeros(self.n_w)
        for name, g in self.time_steps.items():
            time_gradient[self.dt_index[name]] = weight * len(g["knots"])
        if weight:
            f = f + ca.dot(ca.DM(time_gradient), w)

        link_rows, link_cols = self._defect_links()
        D = ca.DM(ca.Sparsity.triplet(self.n_g, self.n_w, link_rows.tolist(), link_cols.tolist()),
                  1.0)
        g_order = np.argsort(np.concatenate(g_pos))
        g = ca.vertcat(*g_parts)[g_order.tolist()] - ca.mtimes(D, w)
        grad_f = _summed(self.n_w, np.concatenate(gf_pos), ca.vertcat(*gf_parts))
        if weight:
            grad_f = grad_f + ca.DM(time_gradient)

        rows = np.concatenate(j_rows + [link_rows]).astype(np.int64)
        cols = np.concatenate(j_cols + [link_cols]).astype(np.int64)
        values = ca.vertcat(*jnz_parts, ca.DM.ones(link_rows.size) * -1.0)
        order, sp = _sparse(self.n_g, self.n_w, rows, cols)
        jac = ca.MX(sp, values[order.tolist()])

        if h_rows:
            rows = np.concatenate(h_rows).astype(np.int64)
            cols = np.concatenate(h_cols).astype(np.int64)
            values = ca.vertcat(*hnz_parts)
            if self.time_steps:  # the τ entries of a group's knots add up
                pairs = rows * self.n_w + cols
                unique, where = np.unique(pairs, return_inverse=True)
                values = _summed(unique.size, where, values)
                rows, cols = unique // self.n_w, unique % self.n_w
            order, sp = _sparse(self.n_w, self.n_w, rows, cols)
            hess = ca.MX(sp, values[order.tolist()])
        else:  # no cost curvature at all (Gauss-Newton of a problem without costs)
            hess = ca.MX(self.n_w, self.n_w)

        return {
            "nlp": ca.Function("nlp", [w, p], [f, g], ["x", "p"], ["f", "g"]),
            "grad_f": ca.Function("nlp_grad_f", [w, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("nlp_jac_g", [w, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("nlp_hess_l", [w, p, sigma, lam], [hess],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
        }
