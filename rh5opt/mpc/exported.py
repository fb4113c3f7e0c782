"""The exported MPC library (``rh5opt export-c CASE --mpc``, :mod:`rh5opt.export.c_mpc`) driven
from Python through ctypes: ``rh5opt mpc CASE --exported DIR`` closes the simulator's loop
on it instead of the in-process solver.

:class:`ExportedLibrary` opens a built directory (its manifest ``rh5_mpc.json`` and
``librh5_mpc.so``) and checks it: built, of this ABI, of the case asked for (the case
digest, :func:`case_digest`). :class:`ExportedMPC` is one context
(``rh5_mpc_create`` … ``rh5_mpc_destroy``); bad input (a state of the wrong length or with
NaN, a time outside the motion) raises ValueError with the library's message.
:class:`ExportedController` is :class:`~rh5opt.mpc.controller.MPCController`'s loop on it:
the same schedule (``rh5_mpc_update_due``), the same delay rule (the activation time set by
``rh5_mpc_defer``), the same law (``rh5_mpc_policy``), and the same
:class:`~rh5opt.mpc.controller.Update` records (``solver = "exported"``).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import time
from pathlib import Path

import numpy as np

from rh5opt.mpc.controller import JointMap, MPCSettings, Update
from rh5opt.mpc.policy import DelayRule

#: rh5_mpc.h's status codes.
STATUS = {0: "ok", -1: "nan", -2: "bad_state", -3: "solve_failed", -4: "time_outside_motion",
          -5: "no_solution", -6: "bad_argument", -7: "other_case", -8: "no_memory"}
OK, EFACTOR, ETIME = 0, -3, -4

_double_p = ctypes.POINTER(ctypes.c_double)


# --- the library's contract with this side (the exporter, rh5opt.export.c_mpc, writes it) --

#: The manifest ``rh5opt mpc --exported`` reads.
MANIFEST = "rh5_mpc.json"
LIBRARY = "librh5_mpc.so"
#: ``rh5_mpc.h``'s RH5_MPC_ABI_VERSION, which the Python side checks.
ABI_VERSION = 4


def case_digest(problem) -> str:
    """The sha256 (hex) of ``problem`` (a :class:`~rh5opt.problem.Problem`, the case as built)
    as numbers: see the module docstring."""
    from rh5opt.compiled.description import describe

    d = describe(problem)
    model = problem.robot.model
    h = hashlib.sha256()

    def add(obj) -> None:
        h.update(json.dumps(obj, sort_keys=True).encode())

    add({"nq": int(model.nq), "nv": int(model.nv), "joints": [str(n) for n in model.names],
         "masses": [float(i.mass).hex() for i in model.inertias],
         "structure_of": [int(s) for s in d.structure_of], "nus": [int(n) for n in d.nus],
         "bounded": [bool(b) for b in d.bounded]})
    for s in d.structures:
        add({"kind": s.kind, "nu": int(s.nu), "dt": float(s.dt).hex(), "integrator": s.integrator,
             "costs": [[c.name, float(c.weight).hex(), type(c.residual).__name__,
                        type(c.activation).__name__] for c in s.costs],
             "dynamics": type(s.dynamics).__name__})
    for row in d.rows_by_knot():
        h.update(np.ascontiguousarray(row, dtype=float).tobytes())
    h.update(np.ascontiguousarray(d.x0, dtype=float).tobytes())
    for t in range(d.T):
        if d.bounded[t]:
            h.update(np.ascontiguousarray(d.u_lb[t], dtype=float).tobytes())
            h.update(np.ascontiguousarray(d.u_ub[t], dtype=float).tobytes())
    return h.hexdigest()


def state_log_text(records, nx: int, delay: float, step: float) -> str:
    """The text of a state log: ``rh5_mpc_states nx=NX delay=D step=S``, then one line
    ``KIND T X...`` per record (``s``: the start, ``p``: a control step), exact (%.17g)."""
    lines = [f"rh5_mpc_states nx={nx} delay={delay!r} step={step!r}"]
    for kind, t, x in records:
        lines.append(f"{kind} {float(t)!r} " + " ".join(repr(float(v)) for v in x))
    return "\n".join(lines) + "\n"


class _Info(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int), ("solver_status", ctypes.c_int), ("k0", ctypes.c_int),
                ("knots", ctypes.c_int), ("iterations", ctypes.c_int),
                ("reinitialized", ctypes.c_int), ("t", ctypes.c_double),
                ("active_from", ctypes.c_double), ("cost", ctypes.c_double),
                ("stop", ctypes.c_double), ("accepted", ctypes.c_int), ("prepared", ctypes.c_int),
                ("prepared_backward", ctypes.c_int)]


class ExportedLibrary:
    """A built export directory (see the module docstring); ValueError if it is not one."""

    def __init__(self, directory) -> None:
        d = Path(directory)
        if not d.is_dir():
            raise ValueError(f"the exported MPC directory {str(d)!r} does not exist")
        manifest = d / MANIFEST
        if not manifest.is_file():
            raise ValueError(f"{d} holds no exported MPC library ({MANIFEST} missing): write one "
                             f"with rh5opt export-c CASE --mpc --out {d}")
        self.manifest = json.loads(manifest.read_text())
        path = d / LIBRARY
        if not path.is_file():
            raise ValueError(f"the exported MPC library in {d} is not built ({LIBRARY} missing): "
                             f"run make -C {d}")
        self.directory = d
        self.path = path.resolve()
        lib = ctypes.CDLL(str(self.path))
        lib.rh5_mpc_case_digest.restype = ctypes.c_char_p
        lib.rh5_mpc_case_name.restype = ctypes.c_char_p
        lib.rh5_mpc_status_message.restype = ctypes.c_char_p
        lib.rh5_mpc_status_message.argtypes = [ctypes.c_int]
        lib.rh5_mpc_memory_size.restype = ctypes.c_int64
        lib.rh5_mpc_create.argtypes = [ctypes.c_char_p, ctypes.c_void_p, ctypes.c_int64,
                                       ctypes.POINTER(ctypes.c_void_p)]
        lib.rh5_mpc_destroy.argtypes = [ctypes.c_void_p]
        lib.rh5_mpc_reset.argtypes = [ctypes.c_void_p]
        lib.rh5_mpc_update.argtypes = [ctypes.c_void_p, ctypes.c_double, _double_p]
        lib.rh5_mpc_defer.argtypes = [ctypes.c_void_p, ctypes.c_double]
        lib.rh5_mpc_update_due.argtypes = [ctypes.c_void_p, ctypes.c_double]
        lib.rh5_mpc_prepare.argtypes = [ctypes.c_void_p]
        lib.rh5_mpc_policy.argtypes = [ctypes.c_void_p, ctypes.c_double, _double_p, _double_p,
                                       _double_p]
        lib.rh5_mpc_last_update.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Info)]
        self.lib = lib
        if lib.rh5_mpc_abi_version() != ABI_VERSION:
            raise ValueError(f"{path} has MPC ABI version {lib.rh5_mpc_abi_version()}, this rh5opt "
                             f"reads version {ABI_VERSION}: export and build it again")
        self.case = lib.rh5_mpc_case_name().decode()
        self.digest = lib.rh5_mpc_case_digest().decode()
        if self.digest != self.manifest.get("case_digest") or self.case != self.manifest.get("case"):
            raise ValueError(f"{path} was built from other sources than {manifest} describes "
                             f"(case {self.case!r}): run make -C {d}")
        self.nx, self.nu = int(self.manifest["nx"]), int(self.manifest["nu"])

    def check_case(self, name: str, digest: str) -> None:
        """ValueError unless the library is of case ``name`` with the problem of ``digest``."""
        if self.case != name or self.digest != digest:
            raise ValueError(f"the library in {self.directory} is of case {self.case!r} (digest "
                             f"{self.digest[:12]}), not of {name!r} as built here (digest "
                             f"{digest[:12]}): export it again for this case")

    def message(self, status: int) -> str:
        return self.lib.rh5_mpc_status_message(int(status)).decode()


class ExportedMPC:
    """One context of an :class:`ExportedLibrary` (memory reserved by ``rh5_mpc_create``)."""

    def __init__(self, library: ExportedLibrary) -> None:
        self.library = library
        self.lib = library.lib
        handle = ctypes.c_void_p()
        code = self.lib.rh5_mpc_create(library.digest.encode(), None, 0, ctypes.byref(handle))
        if code != OK:
            raise ValueError(f"rh5_mpc_create failed: {library.message(code)}")
        self._ctx = handle.value
        self._x = np.zeros(library.nx)
        self._tau = np.zeros(max(library.nu, 1))
        self._x_ref = np.zeros(library.nx)

    def close(self) -> None:
        if self._ctx:
            self.lib.rh5_mpc_destroy(self._ctx)
            self._ctx = None

    def __del__(self) -> None:
        self.close()

    def reset(self) -> None:
        """``rh5_mpc_reset``: forget every solution (as created)."""
        self.lib.rh5_mpc_reset(self._ctx)

    def _state(self, x) -> ctypes.Array:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != self._x.shape:
            raise ValueError(f"the exported MPC takes states of {self._x.size} values, not {x.size}")
        self._x[:] = x
        return self._x.ctypes.data_as(_double_p)

    def _check(self, code: int, what: str, allowed=(OK,)) -> int:
        if code < 0 and code not in allowed:
            raise ValueError(f"{what}: {self.library.message(code)} ({STATUS.get(code, code)})")
        return code

    def update(self, t: float, x) -> int:
        """One receding-horizon solve; the status (OK, or EFACTOR: the solve failed and the
        solution in force stays); ValueError for bad input."""
        return self._check(self.lib.rh5_mpc_update(self._ctx, float(t), self._state(x)),
                           f"rh5_mpc_update at t = {t}", (OK, EFACTOR))

    def prepare(self) -> int:
        """Prepare the next due update (``rh5_mpc_prepare``): OK, ETIME (no window at its
        time: nothing prepared) or EFACTOR (a knot function failed: nothing kept)."""
        return self._check(self.lib.rh5_mpc_prepare(self._ctx), "rh5_mpc_prepare",
                           (OK, ETIME, EFACTOR))

    def defer(self, active_from: float) -> None:
        self._check(self.lib.rh5_mpc_defer(self._ctx, float(active_from)), "rh5_mpc_defer")

    def update_due(self, t: float) -> bool:
        return bool(self._check(self.lib.rh5_mpc_update_due(self._ctx, float(t)),
                                "rh5_mpc_update_due"))

    def policy(self, t: float, x) -> tuple[np.ndarray, np.ndarray]:
        """``(tau, x*(t))`` of the law in force (copies)."""
        self._check(self.lib.rh5_mpc_policy(self._ctx, float(t), self._state(x),
                                            self._tau.ctypes.data_as(_double_p),
                                            self._x_ref.ctypes.data_as(_double_p)),
                    f"rh5_mpc_policy at t = {t}")
        return self._tau[:self.library.nu].copy(), self._x_ref.copy()

    def last_update(self) -> dict:
        info = _Info()
        self.lib.rh5_mpc_last_update(self._ctx, ctypes.byref(info))
        return {name: getattr(info, name) for name, _ in _Info._fields_}


class ExportedController:
    """The 1 kHz command of :func:`rh5opt.mpc.run.mpc` on the exported library (see the
    module docstring); the state mapping is :class:`~rh5opt.mpc.controller.MPCController`'s.
    ``records`` keeps the state log (``s`` start, ``p`` steps) for :meth:`state_log`."""

    footholds = None
    c_solver = None
    solver_description = "the exported C library (rh5opt export-c --mpc, through ctypes)"

    def __init__(self, library: ExportedLibrary, settings: MPCSettings, planned_q, planned_v,
                 planned_tau, n_joints: int, sim_step: float, nq: int) -> None:
        self.mpc = ExportedMPC(library)
        self.settings = settings
        self.delay = DelayRule(settings.delay, sim_step)
        self.sim_step = float(sim_step)
        self.joints = JointMap(planned_q, planned_v, planned_tau, n_joints, nq)
        self.updates: list[Update] = []
        self.failed = 0
        self.records: list[tuple[str, float, np.ndarray]] = []

    def plan_state(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.joints.plan_state(q, v)

    def _update(self, t: float, x: np.ndarray) -> Update:
        cpu = time.process_time()  # a system call: outside the wall time measured
        start = time.perf_counter()
        status = self.mpc.update(t, x)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        info = self.mpc.last_update()
        return Update(t, t, info["k0"], info["knots"], info["iterations"], elapsed, cpu,
                      STATUS.get(status, str(status)), float(info["cost"]), float(info["stop"]),
                      status == OK, "exported", int(info["accepted"]),
                      prepared_knots=int(info["prepared"]),
                      prepared_backward=bool(info["prepared_backward"]))

    def start(self, t0: float, x0: np.ndarray) -> None:
        """The first solve, in force at once."""
        self.records.append(("s", float(t0), np.array(x0, dtype=float)))
        record = self._update(t0, x0)
        if not record.applied:
            raise RuntimeError(f"the first MPC solve failed ({record.status})")
        self.updates.append(record)
        record.prepare_s = self._prepare()

    def _prepare(self) -> float | None:
        """The preparation of the next update (``MPCSettings.prepare``): its wall time, None
        where off."""
        if not self.settings.prepare:
            return None
        start = time.perf_counter()
        self.mpc.prepare()
        return time.perf_counter() - start

    def torques(self, k: int, t: float, q: np.ndarray, v: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """As :meth:`rh5opt.mpc.controller.MPCController.torques`."""
        x = self.plan_state(q, v)
        self.records.append(("p", float(t), x))
        if self.mpc.update_due(t):
            record = self._update(t, x)
            active = self.delay.effective(t, record.solve_time_s)
            self.mpc.defer(active)
            record.active_from = active
            self.updates.append(record)
            if not record.applied:
                self.failed += 1
            record.prepare_s = self._prepare()
        u, x_ref = self.mpc.policy(t, x)
        return self.joints.torques(u, x_ref, v_ref)

    def state_log(self) -> str:
        """The run's states as a log ``mpc_replay`` reads (a fixed delay only)."""
        delay = 0.0 if self.settings.delay == "measured" else float(self.settings.delay)
        nx = self.records[0][2].size if self.records else 0
        return state_log_text(self.records, nx, delay, self.sim_step)

    def close(self) -> None:
        self.mpc.close()
