"""Results: a solve's outcome and everything read or written from it.

- :mod:`.solution` -- :class:`Solution`, the solution file (``solution.npz``);
- :mod:`.run_dir` -- an output folder's lifecycle (previous run aside, running, finished,
  interrupted);
- :mod:`.trajectory` -- the 1 kHz file for the robot, written and read as one record
  (:class:`TrajectoryFile`); :mod:`.whole_robot` -- the plan on every joint of the robot.

:mod:`rh5opt.report` derives the outputs of a result folder (analysis, figures, the 1 kHz
file) and reads a result folder back (:func:`rh5opt.report.load_result`).

Imported on first use of each (the trajectory module loads SciPy).
"""
