"""A window of a compiled problem: the chain of knots a receding horizon solves.

``CompiledProblem.window(first_knot, n, terminal)`` is the chain ``k0, k0+1, ..., k0+n-1``
of the problem's knots (running and impulse, with their own structures and parameter rows,
read from the problem's storage at every evaluation) followed by a terminal knot of the
structure ``terminal`` (e.g. the MPC's cost-to-go, :mod:`rh5opt.mpc.cost_to_go`) whose
parameters :meth:`CompiledWindow.move` sets, starting from a given state
(:meth:`CompiledWindow.move_rows`: any sequence of the problem's knots, e.g. a re-timed
step's with swing knots left out). It is a
:class:`~rh5opt.solvers.problem.KnotProblem` and offers the C runtime's view of itself
(:meth:`CompiledWindow.native`, bound by :mod:`rh5opt.compiled.native`), so every solver
the problem runs on runs on its windows.

The window evaluates the problem's compiled one-knot value and derivative functions mapped
over its knots of each structure (a CasADi map of a compiled function: a loop in C, no
compilation), in maps of power-of-two sizes the problem keeps (:meth:`prepare` builds them
all before a run's clock starts). Nothing is compiled per move: the terminal structure is
compiled once, when the window is made.
"""

from __future__ import annotations

import numpy as np

from rh5opt.codegen import CompiledFunction
from rh5opt.knots import KnotModel, knot_derivatives
from rh5opt.knots.compiled import compile_structures, knot_flags
from rh5opt.solvers.problem import KnotDerivatives


class CompiledWindow:
    """Knots ``k0 .. k0+T-1`` of ``parent`` and a terminal knot of structure ``terminal``
    (see the module docstring); :meth:`move` places it."""

    def __init__(self, parent, terminal: KnotModel, *, threads: int = 1) -> None:
        """``threads`` (1 or 2): lanes that differentiate the window's knots in its C solve
        (the runtime's two-lane ``calc_diff``: the same iterates bit for bit)."""
        if threads not in (1, 2):
            raise ValueError(f"threads must be 1 or 2, not {threads!r}")
        if terminal.kind != "terminal":
            raise ValueError(f"a window ends with a terminal knot structure, not a {terminal.kind!r} one")
        self.parent = parent
        self.threads = int(threads)
        self.terminal_structure = terminal
        F = compile_structures([terminal], flags=knot_flags(), verbose=False)[0]
        self.terminal_functions = F
        self._terminal_calc = CompiledFunction(F.calc)
        self._terminal_diff = CompiledFunction(F.diff)
        self.nx, self.ndx = parent.nx, parent.ndx
        self.k0, self.T = 0, 0
        self.rows: list[int] = []  # the problem's knot of each window knot
        self.end = 0  # the problem's knot after the window (whose state the terminal judges)
        self.x0 = parent.x0.copy()
        self.nus: list[int] = []
        self.u_lb: list = []
        self.u_ub: list = []
        self.bounded: list[bool] = []
        self.structure_of: list[int] = []
        self._terminal_params = np.zeros(terminal.param_layout.size)
        self._rows: list[tuple] = []
        self._empty = np.zeros(0)
        self._binding: object = None  # WindowBinding once built, False if unavailable

    # -- the window's position -------------------------------------------------------------
    def move(self, first_knot: int, n: int, x0: np.ndarray, terminal_params: np.ndarray | None) -> None:
        """Knots ``first_knot .. first_knot+n-1`` of the problem, then the terminal knot with
        parameters ``terminal_params`` (None: keep the current ones), starting from ``x0``."""
        parent = self.parent
        if not (isinstance(first_knot, (int, np.integer)) and isinstance(n, (int, np.integer))
                and 0 <= first_knot and n >= 1 and first_knot + n <= parent.T):
            raise ValueError(f"a window of {n} knots from knot {first_knot} does not fit the "
                             f"problem's {parent.T} knots")
        k0, n = int(first_knot), int(n)
        self.move_rows(list(range(k0, k0 + n)), k0 + n, x0, terminal_params)

    def move_rows(self, rows, end: int, x0: np.ndarray, terminal_params: np.ndarray | None) -> None:
        """The problem's knots ``rows`` in that order (any knots with dynamics, a knot may
        come more than once: a window of a re-timed plan, :mod:`rh5opt.mpc.timing`), ``end``
        the problem's knot after them, then the terminal knot with parameters
        ``terminal_params`` (None: keep the current ones), starting from ``x0``. A repeated
        knot has its one parameter row at every place. ``k0`` is the first row."""
        parent = self.parent
        rows = [int(r) for r in rows]
        if not rows or any(not 0 <= r < parent.T for r in rows) or not 0 <= int(end) <= parent.T:
            raise ValueError(f"a window's knots must be among the problem's {parent.T} knots with "
                             f"dynamics, not {rows} (end {end})")
        x0 = np.array(x0, dtype=float).reshape(-1)
        if x0.shape != (self.nx,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"the window's initial state must be {self.nx} finite values")
        if terminal_params is not None:
            self.set_terminal_parameters(terminal_params)
        n = len(rows)
        self.k0, self.T, self.x0 = rows[0], n, x0
        self.rows, self.end = rows, int(end)
        self.nus = [int(parent.nus[r]) for r in rows]
        self.u_lb = [parent.u_lb[r] for r in rows]
        self.u_ub = [parent.u_ub[r] for r in rows]
        self.bounded = [bool(parent.bounded[r]) for r in rows]
        where = [parent.knot_group(r) for r in rows]
        by_group: dict[int, tuple[list, list]] = {}  # one pass (a pass per group: ~0.1 ms on J2)
        for i, (group, j) in enumerate(where):
            positions, indices = by_group.setdefault(group, ([], []))
            positions.append(i)
            indices.append(j)
        self._rows = [(gi, parent.groups[gi], np.array(positions), np.array(indices))
                      for gi, (positions, indices) in sorted(by_group.items())]
        self.structure_of = [group for group, _ in where]

    def set_terminal_parameters(self, p: np.ndarray) -> None:
        """Replace the terminal knot's parameters (ValueError: wrong size, not finite)."""
        p = np.asarray(p, dtype=float).reshape(-1)
        if p.shape != self._terminal_params.shape or not np.all(np.isfinite(p)):
            raise ValueError(f"the window terminal takes {self._terminal_params.size} finite "
                             f"parameters, got {p.size}")
        self._terminal_params = p.copy()

    @property
    def terminal_parameters(self) -> np.ndarray:
        """The terminal knot's parameters: the window's own array, read-only (replaced, never
        written, by :meth:`set_terminal_parameters`), for bindings that copy it before use."""
        view = self._terminal_params.view()
        view.flags.writeable = False
        return view

    def knot_parameters(self, i: int) -> np.ndarray:
        """A copy of window knot ``i``'s parameters (``i == T``: the terminal's)."""
        if i == self.T:
            return self._terminal_params.copy()
        return self.parent.knot_parameters(self.rows[i])

    def plan_index(self, i: int) -> int:
        """The problem's knot of window knot ``i`` (``i == T``: the knot after the window)."""
        return self.end if i == self.T else self.rows[i]

    def native(self):
        """The C runtime's view of the window at its current position
        (:class:`~rh5opt.runtime.whole_solve.NativeProblem`), or None where it cannot be had
        (a warning says why). Optional solver protocol method, as the problem's."""
        if self._binding is None:
            from rh5opt.compiled.native import bind_window

            self._binding = bind_window(self) or False
        return self._binding.problem(self) if self._binding else None

    # -- maps --------------------------------------------------------------------------------
    @staticmethod
    def _bucket(g, m: int) -> int:
        """The map size that evaluates ``m`` knots of group ``g``: the next power of two,
        at most the group's size (CasADi takes ~1.5 ms per knot to build a map of the
        derivative function, so sizes are few and kept; the padding rows cost at most
        as much as the rows asked for)."""
        return min(1 << (m - 1).bit_length(), len(g.indices))

    def prepare(self, max_knots: int) -> None:
        """Build every map a window of up to ``max_knots`` knots can need (before a run's
        clock starts, so that no move pays for it)."""
        for gi, g in enumerate(self.parent.groups):
            if g.structure.kind == "terminal":
                continue
            m = 1
            while m <= min(max_knots, len(g.indices)):
                self.parent.mapped(gi, self._bucket(g, m))
                m *= 2
            self.parent.mapped(gi, self._bucket(g, min(max_knots, len(g.indices))))

    @staticmethod
    def _pad(a: np.ndarray, b: int) -> np.ndarray:
        """``a`` with its first row repeated to ``b`` rows."""
        if a.shape[0] == b:
            return a
        return np.concatenate([a, np.broadcast_to(a[:1], (b - a.shape[0], *a.shape[1:]))])

    def _stack(self, g, positions, xs, us):
        X = np.array([xs[i] for i in positions])
        U = np.array([us[i] for i in positions]).reshape(len(positions), g.structure.nu)
        return X, U

    # -- the KnotProblem protocol ----------------------------------------------------------
    def integrate(self, x, dx):
        return self.parent.integrate(x, dx)

    def difference(self, x0, x1):
        return self.parent.difference(x0, x1)

    def _terminal_cost(self, x) -> float:
        return float(self._terminal_calc(x, self._empty, self._terminal_params)[1][0])

    def calc_knot(self, k, x, u):
        if k == self.T:
            return None, self._terminal_cost(x)
        return self.parent.calc_knot(self.rows[k], x, u)

    def calc_all(self, xs, us):
        xnexts: list = [None] * self.T
        costs = np.zeros(self.T + 1)
        for gi, g, positions, rows in self._rows:
            X, U = self._stack(g, positions, xs, us)
            m = len(positions)
            b = self._bucket(g, m)
            calc, _ = self.parent.mapped(gi, b)
            out = calc(self._pad(X, b), self._pad(U, b), self._pad(g.params[rows], b))
            costs[positions] = out[1].reshape(-1)[:m]
            for r, i in enumerate(positions):
                xnexts[i] = out[0][r].copy()
        costs[self.T] = self._terminal_cost(xs[self.T])
        return xnexts, costs

    def _terminal_derivatives(self, x) -> tuple[float, np.ndarray, np.ndarray]:
        F, p = self.terminal_functions, self._terminal_params
        val = self._terminal_calc(x, self._empty, p)
        D = np.concatenate([np.ravel(val[4]), np.ravel(val[3])])
        blocks = {name: np.asarray(block)[None] for name, block in
                  zip(F.blocks, self._terminal_diff(x, self._empty, p, D))}
        der = knot_derivatives(F, blocks)
        return float(val[1][0]), der.Lz[0], der.Lzz[0]

    def calc_diff_all(self, xs, us) -> KnotDerivatives:
        T = self.T
        out = KnotDerivatives.empty(T)
        xnext, cost, Fz, Lz, Lzz = out.xnext, out.cost, out.Fz, out.Lz, out.Lzz
        for gi, g, positions, rows in self._rows:
            X, U = self._stack(g, positions, xs, us)
            m = len(positions)
            b = self._bucket(g, m)
            calc, diff = self.parent.mapped(gi, b)
            Xb, Ub, params = self._pad(X, b), self._pad(U, b), self._pad(g.params[rows], b)
            if (g.seen[rows].all() and np.array_equal(X, g.seen_x[rows])
                    and np.array_equal(U, g.seen_u[rows])):  # the line search evaluated them
                xn, c, D = g.seen_xnext[rows], g.seen_cost[rows], self._pad(g.seen_d[rows], b)
            else:
                val = calc(Xb, Ub, params)
                xn, c = val[0][:m], val[1].reshape(-1)[:m]
                D = np.hstack([val[4].reshape(b, -1), val[3].reshape(b, -1)])
            F = g.functions
            blocks = {name: block[:m] for name, block in zip(F.blocks, diff(Xb, Ub, params, D))}
            der = knot_derivatives(F, blocks)
            for r, i in enumerate(positions):
                cost[i] = c[r]
                xnext[i] = np.array(xn[r])
                Fz[i], Lz[i], Lzz[i] = der.Fz[r], der.Lz[r], der.Lzz[r]
        cost[T], Lz[T], Lzz[T] = self._terminal_derivatives(xs[T])
        return out
