"""``rh5opt.simulate``: run a solved motion in a physics engine under joint PD at 1 kHz.

The pipeline: read the result (``solution.npz`` and its ``trajectory_1khz.npz``), build the
whole robot and its world (:mod:`rh5opt.sim.model`), the reference with its hold
(:mod:`rh5opt.sim.reference`), the gains (:mod:`rh5opt.sim.controller`) and the engine
(:mod:`rh5opt.sim.engines`); put the robot in the plan's initial state (soles on the
ground, as planned); step at the reference's rate, checking for falls
(:mod:`rh5opt.sim.falls`) after every step; then compute the metrics
(:mod:`rh5opt.sim.metrics`) and write ``sim.json``, ``sim_log.npz`` and the figures.

Every input is checked before anything is built or written: a bad input raises
ValueError (or FileNotFoundError) and leaves no file behind. Output files are written
atomically, ``sim.json`` last.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rh5opt.util.json_output import write_folder_summary
from rh5opt.sim.controller import GainRule, check_controller
from rh5opt.sim.engines import DEFAULT_ENGINE, check_engine, engine_class
from rh5opt.sim.engines.base import quaternion_matrix
from rh5opt.sim.falls import Fall, FallRules, detect_fall
from rh5opt.sim.log import LogBuilder, SimLog, build_log
from rh5opt.sim.metrics import compute_metrics
from rh5opt.sim.model import SimModel, build_sim_model, solution_surfaces
from rh5opt.sim.pushes import Push, check_pushes, push_force
from rh5opt.sim.reference import Reference, reference_from_solution

SIM_FILE = "sim.json"
LOG_FILE = "sim_log.npz"
FIGURES_DIR = "figures"
DEFAULT_HOLD_S = 1.0

#: What the thesis reports for its PyBullet runs (Section 6.1.2), keyed by case name.
THESIS_RESULTS = {
    "walk-dynamic": {"figure": "6.2", "stayed_up": True,
                     "base_position_error_range_m": [[-0.010, 0.010], [-0.010, 0.010], [0.0, 0.005]]},
    "jump-forward": {"figure": "6.4", "stayed_up": False,
                     "base_position_error_range_m": [[-0.05, 0.05], [-0.010, 0.010], None],
                     "note": "the robot tilts over the rear edge of the foot after touchdown"},
}


@dataclass
class SimResult:
    """The outcome of :func:`simulate`: ``summary`` is the content of ``sim.json``."""

    summary: dict[str, Any]
    log: SimLog
    out_dir: Path | None = None
    files: list[Path] = field(default_factory=list)

    @property
    def fell(self) -> bool:
        return bool(self.summary["fell"])

    @property
    def fall_time_s(self) -> float | None:
        return self.summary["fall_time_s"]

    @property
    def fall_reason(self) -> str | None:
        return self.summary["fall_reason"]


# ---------------------------------------------------------------------- inputs
def friction_of(solution, mu: float | None) -> float:
    """The friction coefficient: ``mu`` if given, else the solution's, else its case's."""
    if mu is not None:
        return float(mu)
    if "mu" in solution.info:
        return float(solution.info["mu"])
    from rh5opt.case.schema import load_case

    try:
        return float(load_case(solution.case).contacts.mu)
    except (ValueError, OSError):
        raise ValueError(f"the solution of case {solution.case!r} does not record its friction "
                         "coefficient and its case file cannot be found; pass mu= (--mu)") from None


def _check_hold(hold: float) -> float:
    if not (isinstance(hold, (int, float)) and math.isfinite(hold) and hold >= 0):
        raise ValueError(f"hold must be a finite number of seconds ≥ 0, got {hold!r}")
    return float(hold)


# ---------------------------------------------------------------------- the loop
def run_loop(engine, model: SimModel, reference: Reference, controller: str, pushes: list[Push],
             rules: FallRules, progress: bool = False, label: str = "",
             command: Callable[[int, float, np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
             ) -> tuple[SimLog, Any, float]:
    """Simulate ``reference`` in ``engine``; returns (log, fall or None, wall time of the loop).

    The state of sample k is checked against the fall rules with the contacts of the step
    that led to it; the simulation stops at the first fall. ``command``, if given, replaces
    the controller's feed-forward: ``command(k, t_k, q, v, v_ref)`` returns the joint
    torques of step k from the state at its start and may change ``v_ref`` (a copy of the
    joints' reference velocity of the step, the PD's damping target) in place
    (rh5opt.mpc's feedback law; its time counts in the loop's wall time).
    """
    steps = reference.n_samples - 1
    log = LogBuilder(steps, model.model.nq, model.model.nv, model.n_joints)
    foot_of = {link: i for i, links in enumerate(model.foot_links) for link in links}
    engine.reset(reference.q[0], reference.v[0])
    q, v = engine.state()
    log.t[0], log.q[0], log.v[0] = reference.t[0], q, v
    zero = np.zeros(model.n_joints)
    planned_ff = controller == "pd-ff"
    fall, done = None, 0
    next_report = 1.0
    wall = time.perf_counter()
    for k in range(steps):
        force = push_force(pushes, float(reference.t[k]))
        v_ref = reference.v[k + 1, 6:]
        if command is not None:
            v_ref = v_ref.copy()
            tau_ff = command(k, float(reference.t[k]), q, v, v_ref)
        else:
            tau_ff = reference.tau[k] if planned_ff else zero
        tau, saturated = engine.step(reference.q[k + 1, 7:], v_ref, tau_ff, force)
        contacts = engine.contacts()
        q, v = engine.state()
        log.t[k + 1], log.q[k + 1], log.v[k + 1] = reference.t[k + 1], q, v
        log.tau[k], log.saturated[k], log.push[k] = tau, saturated, force
        feet = np.array([foot_of.get(link, -1) for link in contacts.links], dtype=int)
        log.contacts(k, feet, contacts.positions, contacts.forces)
        done = k + 1
        touching = [link for link, f in zip(contacts.links, feet, strict=True) if f < 0]
        qr = reference.q[k + 1]
        fall = detect_fall(rules, float(reference.t[k + 1]), quaternion_matrix(q[3:7]),
                           quaternion_matrix(qr[3:7]), float(q[2]), float(qr[2]), touching)
        if fall is None and not np.all(np.isfinite(q)):
            fall = Fall(float(reference.t[k + 1]), "diverged", "the simulated state is not finite")
        if fall is not None:
            break
        if progress and reference.t[k + 1] - reference.t[0] >= next_report:
            print(f"rh5opt: simulate {label}: {reference.t[k + 1] - reference.t[0]:.1f} / "
                  f"{reference.end - reference.t[0]:.1f} s", file=sys.stderr, flush=True)
            next_report += 1.0
    wall = time.perf_counter() - wall
    return build_log(log, done + 1, reference, model.model, model.joint_names, model.soles), fall, wall


# ---------------------------------------------------------------------- the call
def simulate(solution_or_dir, engine: str = DEFAULT_ENGINE, controller: str = "pd", *,
             hold: float = DEFAULT_HOLD_S, pushes: Iterable[Push | str] = (), out=None,
             mu: float | None = None, gains: GainRule = GainRule(), falls: FallRules = FallRules(),
             figures: bool = True, write: bool | None = None, progress: bool = False,
             engine_settings: dict | None = None) -> SimResult:
    """Simulate a solved motion (a :class:`~rh5opt.results.solution.Solution`, a result directory
    or a ``solution.npz`` path) in ``engine`` (``"mujoco"`` or ``"pybullet"``) under
    ``controller`` (``"pd"``: the thesis's joint PD; ``"pd-ff"``: plus planned torques),
    holding the last posture for ``hold`` s afterwards, with optional ``pushes``.

    Writes ``sim.json``, ``sim_log.npz`` and (``figures``) the figures into ``out``
    (default ``RESULT_DIR/sim-<engine>``; a Solution given directly writes only with
    ``out``; ``write=False`` writes nothing). ``mu`` overrides the friction coefficient
    recorded by the solve; ``engine_settings`` overrides the engine's contact settings
    (MuJoCo: the fields of ``MujocoSettings``; PyBullet takes none). Returns a :class:`SimResult`; a fall is a result, not an error.
    """
    check_engine(engine)
    check_controller(controller)
    hold = _check_hold(hold)
    if not isinstance(gains, GainRule) or not isinstance(falls, FallRules):
        raise ValueError("gains must be a GainRule and falls a FallRules")
    from rh5opt.report import load_result

    loaded = load_result(solution_or_dir, with_robot=False)
    solution, folder, trajectory = loaded.solution, loaded.directory, loaded.trajectory_file
    pushes = check_pushes(list(pushes), float(solution.times[0]), float(solution.times[-1]) + hold)
    engine_cls = engine_class(engine)
    friction = friction_of(solution, mu)
    model = build_sim_model(solution.robot_spec, friction, surfaces=solution_surfaces(solution))
    reference = reference_from_solution(solution, model, trajectory).with_hold(hold)
    rule_gains = gains.gains(model.effort_limit)
    if write is None:
        write = out is not None or folder is not None
    out_dir = Path(out) if out is not None else (folder / f"sim-{engine}" if folder is not None else None)
    if write and out_dir is None:
        raise ValueError("a Solution given directly needs out= to write its results")
    if write and out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"the output path {out_dir} exists and is not a directory")

    sim = engine_cls(model, rule_gains, reference.dt, engine_settings)
    try:
        log, fall, wall = run_loop(sim, model, reference, controller, pushes, falls, progress,
                                   label=f"{solution.case} in {engine}")
        summary = _summary(solution, model, reference, sim, controller, rule_gains, pushes, hold,
                           falls, log, fall, wall)
    finally:
        sim.close()
    result = SimResult(summary=summary, log=log, out_dir=out_dir if write else None)
    if write:
        result.files = write_results(result, model, out_dir, figures=figures)
    return result


def _summary(solution, model: SimModel, reference: Reference, sim, controller: str, gains, pushes,
             hold: float, rules: FallRules, log: SimLog, fall, wall: float) -> dict[str, Any]:
    dt = reference.dt
    metrics = compute_metrics(log, model.foot_size, model.effort_limit, model.velocity_limit, dt)
    simulated = float(log.t[-1] - log.t[0])
    summary: dict[str, Any] = {
        "case": solution.case,
        "plan_converged": solution.converged,
        "plan_status": solution.status,
        "engine": sim.name,
        "engine_version": sim.version,
        "engine_settings": sim.settings(),
        "controller": controller,
        "gains": {"rule": gains.rule.describe(), "saturation_error_rad": gains.rule.saturation_error_rad,
                  "damping_time_s": gains.rule.damping_time_s,
                  "kp": dict(zip(model.joint_names, gains.kp.tolist(), strict=True)),
                  "kd": dict(zip(model.joint_names, gains.kd.tolist(), strict=True))},
        "sim_step_s": dt,
        "mu": model.mu,
        "gravity": model.gravity,
        "robot": model.planned.name,
        "variant": model.planned.variant,
        "locked_joints": dict(model.locked_posture),
        "reference": reference.source,
        "plan_duration_s": float(reference.plan_end - reference.t[0]),
        "hold_s": hold,
        "pushes": [p.to_dict() for p in pushes],
        "fall_rules": rules.to_dict(),
        "simulated_s": simulated,
        "fell": fall is not None,
        "fall_time_s": None if fall is None else fall.time_s,
        "fall_reason": None if fall is None else f"{fall.rule}: {fall.detail}",
        **metrics,
        "wall_time_s": wall,
        "real_time_factor": simulated / wall if wall > 0 else None,
    }
    if solution.case in THESIS_RESULTS:
        summary["thesis"] = THESIS_RESULTS[solution.case]
    return summary


def write_results(result: SimResult, model: SimModel, out_dir: Path, figures: bool = True) -> list[Path]:
    """Write the log, the figures and ``sim.json`` (last) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [result.log.save(out_dir / LOG_FILE)]
    if figures:
        from rh5opt.sim.figures import write_sim_figures

        files += write_sim_figures(result, model, out_dir / FIGURES_DIR)
    result.summary, written = write_folder_summary(out_dir, SIM_FILE, result.summary, files)
    return [*files, written]
