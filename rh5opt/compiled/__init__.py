"""Problems compiled for the solvers: the one problem every solver and the C runtime run.

- :mod:`.description` -- a :class:`~rh5opt.problem.Problem` as data (structures, which knot
  has which, parameter rows, bounds by the one rule), read by everything below and by the
  exported C program;
- :mod:`.problem` -- :class:`CompiledProblem`, the compiled knots (a
  :class:`~rh5opt.solvers.problem.KnotProblem`);
- :mod:`.window` -- :class:`CompiledWindow`, a receding horizon's chain of its knots;
- :mod:`.constrained` -- :class:`ConstrainedProblem`, its barrier terms as hard constraints
  for the augmented-Lagrangian solver;
- :mod:`.native` -- the one binding of all of them to the C runtime.
"""

from rh5opt.compiled.constrained import ConstrainedProblem
from rh5opt.compiled.description import ProblemDescription, describe
from rh5opt.compiled.problem import CompiledProblem
from rh5opt.compiled.window import CompiledWindow
from rh5opt.knots.compiled import knot_flags

__all__ = ["CompiledProblem", "CompiledWindow", "ConstrainedProblem", "ProblemDescription",
           "describe", "knot_flags"]
