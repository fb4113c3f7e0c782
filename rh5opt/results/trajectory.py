"""The trajectory file for the robot: q, v, τ and the feet's contact wrenches at 1 kHz.

The knot values of a solution are resampled with cubic splines (thesis 6.1): every
coordinate of q and v, every torque and every wrench component by
:class:`scipy.interpolate.CubicSpline` (not-a-knot ends), except the base orientation,
which is interpolated on SO(3) by :class:`scipy.spatial.transform.RotationSpline` (a C²
rotation spline through the knot orientations) so that its quaternion stays unit-norm.

Rules at the places where the knot values do not form one smooth curve:

- **Impacts** (an impulse knot and the next knot share a time; likewise the junction of
  problems solved in sequence): the state splines are split into segments at every
  repeated time. A segment ends with the pre-impact knot and the next one starts with the
  post-impact knot, so a velocity jump stays a jump instead of being smeared over the
  neighbouring intervals. A sample that falls exactly on the impact time takes the
  **post-impact** value (the state the robot must track from then on); the pre-impact
  value is the left limit of the previous segment.
- **Torques and forces** act over a knot interval: u_k and the contact wrench of knot k
  act over [t_k, t_{k+1}) in the discrete model. Within a run of consecutive knots that
  have them, they are splined through the knot values; over the last interval of the run
  the last value is held (zero-order hold), up to the next knot. A run ends at an impact
  (impulse knots carry impulses in N·s, which are no forces: they are stored apart in the
  NPZ file, not interpolated), at lift-off, and at the end. The torque of the last knot
  interval is held to the final time (the final knot has no control).
- A foot not in contact has a zero wrench; the ``<foot>_contact`` column holds 1 when the
  knot interval that contains the sample has the foot in contact.

**Every joint of the robot.** A plan on a variant that locks joints (RH5 ``fixed-arms``:
15 of 32 joints planned) is written for the whole robot, since that is what the robot and
the simulator run: the locked joints hold their posture with zero velocity, and their
torque columns carry the inverse-dynamics torque that holds them during the planned motion
(:mod:`rh5opt.results.whole_robot`).

**A solve that did not converge** is marked: the CSV file then starts with a comment line
``# rh5opt: NOT CONVERGED ...`` before the column names (``pandas.read_csv(...,
comment="#")`` reads it; a reader that expects the names on the first line fails loudly),
and the NPZ file always holds ``converged`` and ``status``.

**Tied to its solution.** The NPZ file holds ``solution_digest``
(:func:`solution_digest` of the solution it was resampled from), so that a reader (the
simulator, :func:`rh5opt.sim.reference.reference_from_solution`) can tell the file of the
current ``solution.npz`` from one left behind by an earlier solve; a file without it (an
older rh5opt) cannot be told and counts as stale.

Sample times are t_0 + i/rate, i = 0..floor(duration·rate), so a trajectory of whole
milliseconds has duration·1000 + 1 rows and every knot time is a sample; samples within
1e-9 s of a knot time are snapped onto it, so that the side of an impact is never decided
by rounding. Base velocity columns are Pinocchio's: linear and angular velocity of the
base in the base frame.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from rh5opt.util.atomic import atomic_output

if TYPE_CHECKING:  # rh5opt.results.solution imports rh5opt.util.atomic: no import cycle at run time
    from rh5opt.results.solution import Solution

#: Sampling rate of the robot's trajectory file, Hz.
DEFAULT_RATE = 1000.0
#: Samples this close (s) to a knot time are moved onto it.
SNAP_TOLERANCE = 1e-9
#: Number format of the CSV file (12 significant digits).
CSV_FORMAT = "%.12g"

_WRENCH_SUFFIXES = ("fx", "fy", "fz", "tx", "ty", "tz")
_BASE_Q = ("x", "y", "z", "qx", "qy", "qz", "qw")
_BASE_V = ("vx", "vy", "vz", "wx", "wy", "wz")


@dataclass(frozen=True)
class Samples:
    """A motion sampled on a regular time grid: ``t (M,)``, ``q (M, nq)``, ``v (M, nv)``,
    ``tau (M, nu)``, ``wrenches (M, n_soles, 6)`` (force then torque at each sole origin,
    world-aligned axes; zero without contact), ``contacts (M, n_soles)`` (0/1). The record
    both the 1 kHz file (:class:`Resampled`) and a simulation's reference
    (:class:`rh5opt.sim.reference.Reference`) are."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    wrenches: np.ndarray
    contacts: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True)
class Resampled(Samples):
    """A solution resampled on a regular time grid (the fields of :class:`Samples`, then
    names and rate). ``impulse_times (I,)`` and ``impulses (I, n_soles, 6)`` keep the
    impacts' impulses (N·s; NaN for soles without impact).
    """

    joint_names: tuple[str, ...]
    actuated_joints: tuple[str, ...]
    soles: tuple[str, ...]
    foot_labels: tuple[str, ...]
    rate: float
    impulse_times: np.ndarray
    impulses: np.ndarray

    def columns(self) -> list[str]:
        """Names of the table's columns, in order."""
        names = ["t"]
        names += [f"q_base_{c}" for c in _BASE_Q] + [f"q_{j}" for j in self.joint_names]
        names += [f"v_base_{c}" for c in _BASE_V] + [f"v_{j}" for j in self.joint_names]
        names += [f"tau_{j}" for j in self.actuated_joints]
        for label in self.foot_labels:
            names += [f"{label}_{c}" for c in _WRENCH_SUFFIXES]
        names += [f"{label}_contact" for label in self.foot_labels]
        return names

    def table(self) -> np.ndarray:
        """All columns as one (M, len(columns())) array."""
        m = self.t.shape[0]
        return np.hstack(
            [
                self.t[:, None],
                self.q,
                self.v,
                self.tau,
                self.wrenches.reshape(m, -1),
                self.contacts.astype(float),
            ]
        )


def foot_labels(soles: Sequence[str]) -> tuple[str, ...]:
    """Short column prefixes of the soles: the part before the first "_" ("FL" for
    "FL_SupportCenter") when that is unique, else the full frame names."""
    short = [s.split("_", 1)[0] for s in soles]
    if all(short) and len(set(short)) == len(short):
        return tuple(short)
    return tuple(soles)


def resample(
    solution: Solution,
    model: pin.Model,
    soles: Sequence[str],
    actuated_joints: Sequence[str] | None = None,
    *,
    rate: float = DEFAULT_RATE,
) -> Resampled:
    """Resample ``solution`` at ``rate`` Hz (see the module docstring for the rules).

    ``model`` must have a free-flyer root followed by 1-dof joints; ``soles`` name the
    solution's contact columns; ``actuated_joints`` its control columns (default: every
    joint after the root).
    """
    joint_names = _check_model(model)
    actuated = tuple(actuated_joints) if actuated_joints is not None else joint_names
    if len(actuated) != solution.nu:
        raise ValueError(f"{len(actuated)} actuated joints given for {solution.nu} control columns")
    if len(soles) != solution.n_soles:
        raise ValueError(f"{len(soles)} soles given for {solution.n_soles} contact columns")
    if solution.nx != model.nq + model.nv:
        raise ValueError(f"solution states have size {solution.nx}, the model needs {model.nq + model.nv}")
    if not rate > 0.0:
        raise ValueError(f"rate must be positive, got {rate}")
    if solution.duration <= 0.0:
        raise ValueError(f"solution of case {solution.case!r} has zero duration; nothing to resample")

    t = sample_times(solution.times, rate)
    qs, vs = solution.xs[:, : model.nq], solution.xs[:, model.nq :]
    q, v = _resample_states(solution.times, qs, vs, t)

    tau = _evaluate(
        _hold_runs(solution.times, solution.us, _control_eligible(solution)), t, solution.nu, np.nan
    )
    if np.isnan(tau).any():
        raise ValueError(
            f"the controls of case {solution.case!r} leave a gap at t = {t[np.isnan(tau).any(axis=1)][0]}"
        )

    knot_of_sample = np.searchsorted(solution.times, t, side="right") - 1
    wrenches = np.zeros((t.shape[0], solution.n_soles, 6))
    for i in range(solution.n_soles):
        pieces = _hold_runs(solution.times, solution.wrenches[:, i], _wrench_eligible(solution, i))
        wrenches[:, i] = _evaluate(pieces, t, 6, 0.0)
    contacts = solution.contacts[knot_of_sample]

    impulse_knots = np.flatnonzero(solution.kind_mask("impulse"))
    impulses = np.where(solution.contacts[impulse_knots][..., None], solution.wrenches[impulse_knots], np.nan)
    return Resampled(
        t=t,
        q=q,
        v=v,
        tau=tau,
        wrenches=wrenches,
        contacts=contacts,
        joint_names=joint_names,
        actuated_joints=actuated,
        soles=tuple(soles),
        foot_labels=foot_labels(soles),
        rate=float(rate),
        impulse_times=solution.times[impulse_knots],
        impulses=impulses,
    )


def sample_times(times: np.ndarray, rate: float) -> np.ndarray:
    """Regular samples t_0 + i/rate over [times[0], times[-1]], snapped onto knot times."""
    t0, duration = float(times[0]), float(times[-1] - times[0])
    count = int(np.floor(duration * rate + 1e-6)) + 1
    t = t0 + np.arange(count) / rate
    unique = np.unique(times)
    after = np.searchsorted(unique, t)
    right = unique[np.clip(after, 0, len(unique) - 1)]
    left = unique[np.clip(after - 1, 0, len(unique) - 1)]
    for candidate in (right, left):
        close = np.abs(candidate - t) <= SNAP_TOLERANCE
        t[close] = candidate[close]
    return t


def solution_digest(solution: Solution) -> str:
    """SHA-256 (hex) of what the 1 kHz file is computed from: the solution's ``times``,
    ``xs``, ``us``, ``contacts``, ``wrenches`` (their shapes and float64/bool bytes, NaN
    included), ``knot_kinds`` and ``robot_spec`` (the whole-robot file depends on the robot)."""
    arrays = {"times": np.ascontiguousarray(solution.times, dtype=float),
              "xs": np.ascontiguousarray(solution.xs, dtype=float),
              "us": np.ascontiguousarray(solution.us, dtype=float),
              "contacts": np.ascontiguousarray(solution.contacts, dtype=bool),
              "wrenches": np.ascontiguousarray(solution.wrenches, dtype=float)}
    header = {"shapes": {name: list(a.shape) for name, a in arrays.items()},
              "knot_kinds": list(solution.knot_kinds),
              "robot_spec": solution.robot_spec}
    digest = hashlib.sha256(json.dumps(header, sort_keys=True, default=list).encode())
    for array in arrays.values():
        digest.update(array.tobytes())
    return digest.hexdigest()


def not_converged_note(case: str, status: str) -> str:
    """The comment line that marks the CSV file of a solve that did not converge."""
    what = f"case {case!r}" if case else "this trajectory"
    return (f"# rh5opt: NOT CONVERGED - the solve of {what} stopped with status {status or 'unknown'!r}; "
            "the trajectory is not an optimum and may be infeasible")


def write_trajectory(
    resampled: Resampled,
    csv_path: str | os.PathLike[str],
    npz_path: str | os.PathLike[str],
    *,
    case: str = "",
    converged: bool = True,
    status: str = "converged",
    source_digest: str = "",
) -> tuple[Path, Path]:
    """Write the resampled trajectory as CSV (header = column names) and NPZ, atomically.

    ``converged=False`` puts :func:`not_converged_note` before the column names;
    ``source_digest``: :func:`solution_digest` of the solution ``resampled`` came from,
    stored as the NPZ's ``solution_digest`` ("" when unknown: readers treat the file as stale).
    """
    columns = resampled.columns()
    table = resampled.table()
    header = ",".join(columns)
    if not converged:
        header = not_converged_note(case, status) + "\n" + header
    with atomic_output(csv_path) as tmp:
        np.savetxt(tmp, table, delimiter=",", header=header, comments="", fmt=CSV_FORMAT)
    with atomic_output(npz_path) as tmp:
        with open(tmp, "wb") as stream:
            np.savez(
                stream,
                case=np.array(case),
                converged=np.array(bool(converged)),
                status=np.array(status),
                solution_digest=np.array(source_digest),
                rate=np.array(resampled.rate),
                columns=np.array(columns),
                t=resampled.t,
                q=resampled.q,
                v=resampled.v,
                tau=resampled.tau,
                wrenches=resampled.wrenches,
                contacts=resampled.contacts,
                joint_names=np.array(resampled.joint_names),
                actuated_joints=np.array(resampled.actuated_joints),
                soles=np.array(resampled.soles),
                foot_labels=np.array(resampled.foot_labels),
                impulse_times=resampled.impulse_times,
                impulses=resampled.impulses,
            )
    return Path(csv_path), Path(npz_path)


@dataclass(frozen=True)
class TrajectoryFile:
    """What a ``trajectory_1khz.npz`` holds (:func:`write_trajectory` writes it,
    :func:`read_trajectory` reads it): the resampled trajectory, the case, whether its solve
    converged (and its status), and :func:`solution_digest` of the solution it was resampled
    from ("" when unknown, as in files of older versions: readers treat those as stale)."""

    trajectory: Resampled
    case: str
    converged: bool
    status: str
    solution_digest: str


def read_trajectory(npz_path: str | os.PathLike[str]) -> TrajectoryFile:
    """Read a ``trajectory_1khz.npz`` written by :func:`write_trajectory`; ValueError (naming
    the file and what is wrong) for a file that is not one."""
    try:
        with np.load(npz_path, allow_pickle=False) as f:
            names = lambda key: tuple(str(n) for n in f[key])  # noqa: E731
            trajectory = Resampled(
                t=f["t"], q=f["q"], v=f["v"], tau=f["tau"], wrenches=f["wrenches"],
                contacts=f["contacts"], joint_names=names("joint_names"),
                actuated_joints=names("actuated_joints"), soles=names("soles"),
                foot_labels=names("foot_labels"), rate=float(f["rate"]),
                impulse_times=f["impulse_times"], impulses=f["impulses"])
            return TrajectoryFile(trajectory, case=str(f["case"]),
                                  converged=bool(f["converged"]), status=str(f["status"]),
                                  solution_digest=str(f["solution_digest"])
                                  if "solution_digest" in f else "")
    except (OSError, KeyError, ValueError, EOFError) as err:
        raise ValueError(f"{npz_path} is not a readable 1 kHz trajectory file: {err}") from err


def resample_for_robot(solution: Solution, robot: Any, *, rate: float = DEFAULT_RATE) -> Resampled:
    """Resample ``solution`` for an ``rh5opt.robot.Robot``: on every joint of its URDF when
    its variant locked some (``robot.locked_posture``), else on its own joints."""
    if getattr(robot, "locked_posture", None):
        from rh5opt.results.whole_robot import whole_robot_solution

        whole, full = whole_robot_solution(solution, robot)
        return resample(whole, full, list(robot.contact_frame_names), rate=rate)
    return resample(solution, robot.model, list(robot.contact_frame_names),
                    list(robot.actuated_joints), rate=rate)


def export_trajectory(
    solution: Solution, robot: Any, out_dir: str | os.PathLike[str], *, rate: float = DEFAULT_RATE
) -> tuple[Path, Path]:
    """Resample for an ``rh5opt.robot.Robot`` (:func:`resample_for_robot`) and write
    ``trajectory_1khz.csv``/``.npz``, marked when the solve did not converge."""
    resampled = resample_for_robot(solution, robot, rate=rate)
    out = Path(out_dir)
    return write_trajectory(
        resampled, out / "trajectory_1khz.csv", out / "trajectory_1khz.npz", case=solution.case,
        converged=solution.converged, status=solution.status,
        source_digest=solution_digest(solution),
    )


# ---------------------------------------------------------------------- internals
_Piece = tuple[float, float, bool, Callable[[np.ndarray], np.ndarray]]


def _check_model(model: pin.Model) -> tuple[str, ...]:
    if model.njoints < 2 or model.joints[1].shortname() != "JointModelFreeFlyer":
        raise ValueError(f"model {model.name!r} needs a free-flyer root joint for the trajectory file")
    names = []
    for j in range(2, model.njoints):
        joint = model.joints[j]
        if joint.nq != 1 or joint.nv != 1:
            raise ValueError(
                f"joint {model.names[j]!r} has nq={joint.nq}, nv={joint.nv}; only 1-dof joints are supported"
            )
        names.append(model.names[j])
    return tuple(names)


def _segments(times: np.ndarray) -> list[tuple[int, int]]:
    """Knot index ranges [a, b] of strictly increasing time (split at repeated times)."""
    bounds = [0, *(int(k) + 1 for k in np.flatnonzero(np.diff(times) == 0.0)), len(times)]
    return [(a, b - 1) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def _resample_states(
    times: np.ndarray, qs: np.ndarray, vs: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    q = np.full((t.shape[0], qs.shape[1]), np.nan)
    v = np.full((t.shape[0], vs.shape[1]), np.nan)
    segments = _segments(times)
    end = times[-1]
    for a, b in segments:
        start, stop = times[a], times[b]
        mask = (t >= start) & ((t < stop) | ((t == stop) & (stop == end)))
        if not mask.any():
            continue
        ts = t[mask]
        if a == b:  # a single knot (a zero-length segment at the very end)
            q[mask], v[mask] = qs[a], vs[a]
            continue
        seg_t = times[a : b + 1]
        position = CubicSpline(seg_t, qs[a : b + 1, :3])(ts)
        joints = CubicSpline(seg_t, qs[a : b + 1, 7:])(ts)
        quats = qs[a : b + 1, 3:7]
        quat = RotationSpline(seg_t, Rotation.from_quat(quats))(ts).as_quat()
        # q and −q are the same rotation: give each sample the sign of its nearest knot's
        # quaternion, so that knot values come back exactly and the column stays continuous.
        right = np.clip(np.searchsorted(seg_t, ts), 0, b - a)
        left = np.clip(right - 1, 0, b - a)
        nearest = np.where(np.abs(seg_t[left] - ts) < np.abs(seg_t[right] - ts), left, right)
        sign = np.sign(np.einsum("ij,ij->i", quat, quats[nearest]))
        quat *= np.where(sign == 0.0, 1.0, sign)[:, None]
        q[mask] = np.hstack([position, quat, joints])
        v[mask] = CubicSpline(seg_t, vs[a : b + 1])(ts)
    return q, v


def _control_eligible(solution: Solution) -> np.ndarray:
    """Knots whose control acts over a non-empty interval."""
    eligible = np.zeros(solution.n_knots, dtype=bool)
    eligible[:-1] = (solution.dts > 0.0) & np.all(np.isfinite(solution.us), axis=1)
    return eligible


def _wrench_eligible(solution: Solution, sole: int) -> np.ndarray:
    """Knots at which sole ``sole`` carries a contact force (not an impulse)."""
    force_kind = ~solution.kind_mask("impulse")
    finite = np.all(np.isfinite(solution.wrenches[:, sole]), axis=1)
    return force_kind & solution.contacts[:, sole] & finite


def _hold_runs(times: np.ndarray, values: np.ndarray, eligible: np.ndarray) -> list[_Piece]:
    """Pieces for interval-valued data: splines through runs of eligible knots, each run's
    last value held up to the next knot time. A run breaks at ineligible knots and after
    knots of zero duration."""
    n = len(times)
    pieces: list[_Piece] = []
    k = 0
    while k < n:
        if not eligible[k]:
            k += 1
            continue
        a = k
        while k + 1 < n and eligible[k + 1] and times[k + 1] > times[k]:
            k += 1
        b = k
        hold_end = times[b + 1] if b + 1 < n else times[b]
        closed = hold_end == times[-1]
        pieces.append(
            (float(times[a]), float(hold_end), closed, _run_evaluator(times[a : b + 1], values[a : b + 1]))
        )
        k = b + 1
    return pieces


def _run_evaluator(run_t: np.ndarray, run_values: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    last_t, last_value = float(run_t[-1]), np.array(run_values[-1], dtype=float)
    spline = CubicSpline(run_t, run_values) if len(run_t) > 1 else None

    def evaluate(ts: np.ndarray) -> np.ndarray:
        out = np.broadcast_to(last_value, (ts.shape[0], last_value.shape[0])).copy()
        inside = ts <= last_t
        if spline is not None and inside.any():
            out[inside] = spline(ts[inside])
        return out

    return evaluate


def _evaluate(pieces: list[_Piece], t: np.ndarray, width: int, default: float) -> np.ndarray:
    out = np.full((t.shape[0], width), default)
    for start, end, closed, evaluate in pieces:
        mask = (t >= start) & ((t < end) | (closed & (t == end)))
        if mask.any():
            out[mask] = evaluate(t[mask])
    return out
