"""A motion sampled at the frames of an animation (or the steps of the viewer's slider).

A :class:`Track` holds, per frame time, the configuration to draw and what the overlays
need: the soles in contact, their contact forces and CoPs (world frame), the CoM and the
phase name. :func:`plan_track` samples a :class:`~rh5opt.results.solution.Solution`,
:func:`sim_track` a simulation log.

Sampling a plan: knot ``k`` holds over ``[t_k, t_{k+1})``. The configuration is interpolated
between the knots on the configuration manifold (``pinocchio.interpolate``: linear in the
joints, geodesic in the base orientation); at an impact time (an impulse knot and its
successor share the time) the post-impact knot is used. Forces, CoPs and contacts are those
of the knot interval that holds the frame (they are piecewise constant in the discrete
model); the final knot takes the values of the one before when its own are not computed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from rh5opt.analysis.stability import MIN_NORMAL_FORCE, center_of_pressure
from rh5opt.results.solution import Solution
from rh5opt.viz.simlog import SimLog


@dataclass(frozen=True)
class Track:
    """Frames of one motion: ``times (n,)``, ``qs (n, nq)``, ``com (n, 3)``; per sole
    ``contacts (n, s)``, ``forces (n, s, 3)`` (N, zero off contact) and ``cops (n, s, 3)``
    (NaN where the sole carries no load), or None where the source does not have them."""

    label: str
    times: np.ndarray
    qs: np.ndarray
    com: np.ndarray
    contacts: np.ndarray | None
    forces: np.ndarray | None
    cops: np.ndarray | None
    phases: list[str] | None = None

    @property
    def n_frames(self) -> int:
        return int(self.times.shape[0])


def frame_times(duration: float, fps: float, start: float = 0.0, *, include_end: bool = False) -> np.ndarray:
    """Frame times ``start + i / fps`` covering ``[start, start + duration]``: at least
    ``duration × fps`` frames (``floor(duration × fps) + 1``); with ``include_end`` the final
    time is appended when it is not one of them."""
    if not fps > 0 or not np.isfinite(fps):
        raise ValueError(f"fps must be a positive number, not {fps!r}")
    count = int(np.floor(duration * fps + 1e-9)) + 1
    times = start + np.arange(count) / fps
    if include_end and start + duration - times[-1] > 1e-9:
        times = np.append(times, start + duration)
    return times


def _knot_of(times: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the knot interval holding each time (the last knot at a repeated time)."""
    return np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)


def _com(model: pin.Model, qs: np.ndarray) -> np.ndarray:
    data = model.createData()
    return np.array([pin.centerOfMass(model, data, q, False) for q in qs])


def plan_track(solution: Solution, model: pin.Model, cop_world: np.ndarray, times: np.ndarray) -> Track:
    """Sample ``solution`` at ``times`` (s, from its first knot on).

    ``cop_world (N+1, s, 3)`` are the knots' CoPs (``StabilityReport.cop_world``).
    """
    knot_times = solution.times
    t = np.clip(np.asarray(times, dtype=float), knot_times[0], knot_times[-1])
    k = _knot_of(knot_times, t)
    qs_knots = solution.xs[:, : model.nq]
    qs = np.empty((t.size, model.nq))
    for n, (kn, tn) in enumerate(zip(k, t, strict=True)):
        if kn + 1 < len(knot_times) and knot_times[kn + 1] > knot_times[kn]:
            alpha = (tn - knot_times[kn]) / (knot_times[kn + 1] - knot_times[kn])
            qs[n] = pin.interpolate(model, qs_knots[kn], qs_knots[kn + 1], float(alpha))
        else:
            qs[n] = qs_knots[kn]
    # the forces of the last knot interval also hold at the final knot (often not computed)
    values = k.copy()
    last = len(knot_times) - 1
    if not np.isfinite(np.where(solution.contacts[last][:, None], solution.wrenches[last], 0.0)).all():
        values[values == last] = max(last - 1, 0)
    contacts = solution.contacts[values]
    forces = np.where(contacts[..., None], np.nan_to_num(solution.wrenches[values, :, :3]), 0.0)
    return Track(
        label="plan",
        times=t,
        qs=qs,
        com=_com(model, qs),
        contacts=contacts,
        forces=forces,
        cops=np.asarray(cop_world)[values],
        phases=[solution.knot_phases[i] for i in k] if solution.knot_phases is not None else None,
    )


def sim_track(log: SimLog, model: pin.Model, soles: tuple[str, ...], times: np.ndarray) -> Track:
    """Sample a simulation log at ``times`` (the sample at or just before each time)."""
    t = np.asarray(times, dtype=float)
    index = np.clip(np.searchsorted(log.t, t + 1e-9, side="right") - 1, 0, log.t.size - 1)
    qs = log.q[index]
    contacts = forces = cops = None
    if log.wrenches is not None and log.wrenches.shape[1] == len(soles):
        wrenches = log.wrenches[index]
        contacts = log.contacts[index] if log.contacts is not None else np.abs(wrenches[..., 2]) > MIN_NORMAL_FORCE
        forces = np.where(contacts[..., None], wrenches[..., :3], 0.0)
        data = model.createData()
        ids = [model.getFrameId(s) for s in soles]
        positions = np.empty((t.size, len(soles), 3))
        for n, q in enumerate(qs):
            pin.framesForwardKinematics(model, data, q)
            positions[n] = [data.oMf[i].translation for i in ids]
        _, offset, normal = center_of_pressure(wrenches, np.broadcast_to(np.eye(3), (*wrenches.shape[:2], 3, 3)))
        loaded = contacts & (normal > MIN_NORMAL_FORCE)
        cops = np.where(loaded[..., None], positions + offset, np.nan)
    return Track(
        label=f"simulation ({log.engine})",
        times=t,
        qs=qs,
        com=_com(model, qs),
        contacts=contacts,
        forces=forces,
        cops=cops,
    )
