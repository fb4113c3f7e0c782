"""Parameter studies: many solves of edited cases, on a local pool or a Dask cluster.

- :mod:`.grid`: ``--vary KEY=VALUES`` axes (ranges ``a:b:step``, comma lists) and ``--set``;
- :mod:`.spec`: :class:`StudyPoint` (a case with key paths edited, and a stable id) and
  :class:`Study`; :func:`grid_study` builds one from a case and axes;
- :mod:`.table54`: the thesis's Table 5.4 (:func:`table_5_4`) with its cells;
- :mod:`.worker`: what a worker runs for one point (:func:`~.worker.solve_point`);
- :mod:`.backends`: the local process pool and the Dask ``distributed`` backend;
- :mod:`.runner`: :func:`run_study` (validate, compile once, fan out, write each point as
  it finishes, resume);
- :mod:`.records`, :mod:`.outputs`: a point's record; ``study.json``, ``.csv``, ``.md`` and
  the figure;
- :mod:`.command`: ``rh5opt study``.

Example::

    from rh5opt.study import Axis, grid_study, run_study, table_5_4

    run = run_study(table_5_4(), "results/study-table-5.4", workers=2)
    study = grid_study("J1", [Axis(("phases[1].height",), (0.05, 0.10, 0.20))])
    run = run_study(study, "results/j1-heights", scheduler="tcp://10.0.0.5:8786")
"""

from rh5opt.study.grid import Axis, grid, parse_set, parse_vary
from rh5opt.study.runner import StudyInterrupted, StudyRun, run_study
from rh5opt.study.spec import Study, StudyPoint, grid_study
from rh5opt.study.table54 import table_5_4

__all__ = ["Axis", "Study", "StudyInterrupted", "StudyPoint", "StudyRun", "grid", "grid_study",
           "parse_set", "parse_vary", "run_study", "table_5_4"]
