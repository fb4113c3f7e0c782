"""Physics-simulator validation of planned motions (thesis Section 6.1).

``rh5opt.sim.simulate(result_dir, engine="mujoco"|"pybullet", controller="pd"|"pd-ff")``
runs a solved motion on the whole robot under joint PD at 1 kHz on a ground plane and
reports whether it stayed up, how well it tracked, and what its feet did. The engine
packages are imported only when a simulation runs (``pip install 'rh5opt[sim]'``).

Layout: :mod:`~rh5opt.sim.model` (robot and world), :mod:`~rh5opt.sim.reference` (the
1 kHz reference), :mod:`~rh5opt.sim.controller` (PD law, gain rule), :mod:`~rh5opt.sim.pushes`,
:mod:`~rh5opt.sim.falls`, :mod:`~rh5opt.sim.log`, :mod:`~rh5opt.sim.metrics`,
:mod:`~rh5opt.sim.figures`, :mod:`~rh5opt.sim.statics` (quasi-static standing),
:mod:`~rh5opt.sim.runner` (the pipeline), :mod:`~rh5opt.sim.engines` (one adapter per
engine), :mod:`rh5opt.cli.simulate` (``rh5opt simulate``).
"""

from rh5opt.util.lazy import lazy_getattr

#: Public names -> the module that defines them; imported on first use, so that importing
#: ``rh5opt.cli.simulate`` (which every ``rh5opt`` command does) stays cheap.
_EXPORTS = {
    "CONTROLLERS": "rh5opt.sim.controller", "GainRule": "rh5opt.sim.controller",
    "ENGINES": "rh5opt.sim.engines", "FallRules": "rh5opt.sim.falls",
    "Push": "rh5opt.sim.pushes", "parse_push": "rh5opt.sim.pushes",
    "SimResult": "rh5opt.sim.runner", "simulate": "rh5opt.sim.runner",
    "standing_solution": "rh5opt.sim.statics",
}
__all__ = sorted(_EXPORTS)

__getattr__ = lazy_getattr(__name__, _EXPORTS)
