"""Reading the log of a simulated run of a plan, to draw it beside the plan.

``rh5opt simulate`` (the simulation helper, :mod:`rh5opt.sim`) writes, for engine ENGINE,
the folder ``RESULT_DIR/sim-<ENGINE>/`` with a 1 kHz NPZ log. What is read from it:

- ``t (n,)``: sample times, s, from the plan's start;
- ``q (n, nq)``: configurations in Pinocchio's convention (free-flyer position, quaternion
  x, y, z, w, then the joints). If its width is not the plan model's ``nq``, the log must
  also hold ``joint_names`` (the 1-dof joints of ``q[:, 7:]`` in order), and the joints of
  the plan's model are picked from it by name;
- optionally the feet's wrenches (sole origins, world axes) and contacts, drawn when present:
  ``foot_wrench (n - 1, n_soles, 6)`` per step with ``foot_contacts (n - 1, n_soles)``
  contact-point counts (the simulation helper's ``sim_log.npz``: step ``k`` is
  ``[t[k], t[k+1])``), or ``wrenches (n, n_soles, 6)`` with ``contacts (n, n_soles)`` per sample
  (the layout of ``trajectory_1khz.npz``).

The simulation helper (``rh5opt simulate``) writes ``sim_log.npz`` with ``q`` of the whole
robot (every joint, ``joint_names`` in column order); the plan's joints are picked from it.
The log file is the NPZ of that folder that holds ``t`` and ``q`` (``sim_log.npz``,
``log.npz`` or ``trajectory_1khz.npz`` first, else the first by name).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

#: Folder of a simulation inside a result directory.
SIM_DIR = "sim-{engine}"
#: Log file names tried first, in order.
PREFERRED_LOGS = ("sim_log.npz", "log.npz", "trajectory_1khz.npz")


@dataclass(frozen=True)
class SimLog:
    """A simulated run: ``q (n, nq)`` of the plan's model at times ``t (n,)``."""

    engine: str
    path: Path
    t: np.ndarray
    q: np.ndarray
    contacts: np.ndarray | None = None
    wrenches: np.ndarray | None = None


def sim_dir(result_dir: str | os.PathLike[str], engine: str) -> Path:
    return Path(result_dir) / SIM_DIR.format(engine=engine)


def available_engines(result_dir: str | os.PathLike[str]) -> list[str]:
    """Engines with a simulation folder in ``result_dir``."""
    folder = Path(result_dir)
    if not folder.is_dir():
        return []
    return sorted(p.name[len("sim-") :] for p in folder.glob("sim-*") if p.is_dir())


def find_sim_log(result_dir: str | os.PathLike[str], engine: str) -> Path:
    """The NPZ log of the ``engine`` simulation of ``result_dir``; ValueError if there is none."""
    folder = sim_dir(result_dir, engine)
    if not folder.is_dir():
        found = available_engines(result_dir)
        have = f"simulations there: {', '.join(found)}" if found else "it holds no simulation (no sim-* folder)"
        raise ValueError(
            f"no {engine} simulation of {result_dir}: {folder} does not exist ({have}); run "
            f"`rh5opt simulate {result_dir} --engine {engine}` first, or leave out --with-sim"
        )
    candidates = [folder / name for name in PREFERRED_LOGS if (folder / name).is_file()]
    candidates += sorted(p for p in folder.glob("*.npz") if p not in candidates)
    for path in candidates:
        try:
            with np.load(path, allow_pickle=False) as archive:
                if {"t", "q"} <= set(archive.files):
                    return path
        except (OSError, ValueError):
            continue
    raise ValueError(f"{folder} holds no NPZ log with 't' and 'q' arrays (files: {sorted(p.name for p in folder.iterdir())})")


def _model_joint_names(model: pin.Model) -> list[str]:
    return [model.names[j] for j in range(2, model.njoints)]


def load_sim_log(path: str | os.PathLike[str], model: pin.Model, engine: str = "") -> SimLog:
    """Read a simulation log (see the module docstring) for the plan's ``model``."""
    source = Path(path)
    with np.load(source, allow_pickle=False) as archive:
        stored = {name: archive[name] for name in archive.files}
    t = np.asarray(stored["t"], dtype=float).ravel()
    q = np.asarray(stored["q"], dtype=float)
    if q.ndim != 2 or q.shape[0] != t.shape[0]:
        raise ValueError(f"{source}: q has shape {q.shape}, expected ({t.shape[0]}, nq)")
    if t.size < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ValueError(f"{source}: t must be finite and non-decreasing")
    if q.shape[1] != model.nq:
        if "joint_names" not in stored or q.shape[1] < 7:
            raise ValueError(
                f"{source}: q has {q.shape[1]} columns, the plan's model nq = {model.nq}, and the log names "
                f"no joint_names to match them by"
            )
        names = [str(n) for n in stored["joint_names"]]
        if len(names) != q.shape[1] - 7:
            raise ValueError(f"{source}: {len(names)} joint_names for {q.shape[1] - 7} joint columns of q")
        missing = [n for n in _model_joint_names(model) if n not in names]
        if missing:
            raise ValueError(f"{source}: the log has no column for joint(s) {', '.join(missing)} of the plan's model")
        columns = [names.index(n) + 7 for n in _model_joint_names(model)]
        q = np.hstack([q[:, :7], q[:, columns]])
    if not np.all(np.isfinite(q)):
        bad = int(np.argwhere(~np.isfinite(q))[0, 0])
        raise ValueError(f"{source}: q is not finite from t = {t[bad]:.3f} s on (the simulation diverged?)")
    contacts = stored.get("contacts")
    wrenches = stored.get("wrenches")
    steps = t.size - 1
    if wrenches is None and "foot_wrench" in stored and stored["foot_wrench"].shape[:1] == (steps,) and steps > 0:
        # per step [t_k, t_k+1): sample k takes step k's values, the last sample the last step's
        wrenches = np.concatenate([stored["foot_wrench"], stored["foot_wrench"][-1:]])
        if "foot_contacts" in stored and stored["foot_contacts"].shape[:1] == (steps,):
            counts = stored["foot_contacts"]
            contacts = np.concatenate([counts, counts[-1:]]) > 0
    if wrenches is not None and (wrenches.ndim != 3 or wrenches.shape[0] != t.size or wrenches.shape[2] != 6):
        wrenches = None
    if contacts is not None and (contacts.ndim != 2 or contacts.shape[0] != t.size):
        contacts = None
    return SimLog(
        engine=engine or source.parent.name.removeprefix("sim-"),
        path=source,
        t=t,
        q=q,
        contacts=None if contacts is None else contacts.astype(bool),
        wrenches=None if wrenches is None else wrenches.astype(float),
    )
