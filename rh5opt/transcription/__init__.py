"""Direct multiple-shooting transcription of a :class:`~rh5opt.problem.Problem`, solved by Ipopt.

The cross-check of the FDDP solvers (same problem, same costs, a different method), and the
way to impose contact stability (friction cone, CoP) and joint limits as hard constraints::

    from rh5opt.transcription import solve_ipopt
    r = solve_ipopt(problem)                                  # penalized, Gauss-Newton
    h = solve_ipopt(problem, hard_constraints=True, warm_start=r)
"""

from rh5opt.transcription.ipopt import STATUS, IpoptResult, solve_ipopt
from rh5opt.transcription.stages import HESSIANS

__all__ = ["HESSIANS", "STATUS", "IpoptResult", "solve_ipopt"]
