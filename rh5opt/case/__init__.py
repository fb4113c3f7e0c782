"""The case description: what a case file says and how big it is.

- :mod:`.schema` -- :class:`Case` (a motion stated in TOML: robot, phases, solver, limits),
  :func:`load_case`, the key-path edits (``Case.get/set/with_overrides``), every numeric
  key's range (``RANGES``) and :class:`CaseError`;
- :mod:`.size` -- a case's size estimated before anything is built, and the limits it must
  stay within (:class:`SizeLimits`).
"""

from rh5opt.case.schema import RANGES, Case, CaseError, load_case, shipped_cases

__all__ = ["RANGES", "Case", "CaseError", "load_case", "shipped_cases"]
