"""Clear error messages for bad names given by a user.

Every place in rh5opt that looks a user-given name up (robot, variant, joint, frame,
case, cost term, ...) raises the ValueError built here, so that all such messages read
alike: they name the bad value, suggest the closest valid ones, and list the valid
values when there are few enough to read.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

#: Above this many valid values the message lists only a first few of them.
MAX_LISTED = 30
_SHOWN_WHEN_TOO_MANY = 10


def close_matches(name: str, valid: Iterable[str], n: int = 3, cutoff: float = 0.6) -> list[str]:
    """Return up to ``n`` valid names closest to ``name``, best first.

    Matching ignores case (so ``"RH5"`` suggests ``"rh5"``) but returns the valid names
    spelled as they are.
    """
    by_lower: dict[str, str] = {}
    for v in valid:
        by_lower.setdefault(str(v).lower(), str(v))
    hits = difflib.get_close_matches(str(name).lower(), list(by_lower), n=n, cutoff=cutoff)
    return [by_lower[h] for h in hits]


def unknown_name_error(
    kind: str,
    name: object,
    valid: Iterable[str],
    *,
    context: str | None = None,
    max_listed: int = MAX_LISTED,
) -> ValueError:
    """Build (not raise) the ValueError for an unknown ``name`` of the given ``kind``.

    ``kind`` is a singular noun such as ``"joint"`` or ``"robot"``; ``context`` optionally
    says where the name was looked up (``"robot 'rh5'"``). Example message::

        unknown variant 'jmp' of robot 'rh5'; did you mean 'jump'? Valid variant names
        (3): 'fixed-arms', 'jump', 'full'.

    Valid values are listed in the order given (put the most useful first).
    """
    valid_list = list(dict.fromkeys(str(v) for v in valid))  # unique, in the given order
    where = f" of {context}" if context else ""
    message = f"unknown {kind} {str(name)!r}{where}"
    suggestions = close_matches(str(name), valid_list)
    if suggestions:
        message += "; did you mean " + " or ".join(repr(s) for s in suggestions) + "?"
    else:
        message += "."
    if not valid_list:
        message += f" There is no valid {kind}."
    elif len(valid_list) <= max_listed:
        listed = ", ".join(repr(v) for v in valid_list)
        message += f" Valid {kind} names ({len(valid_list)}): {listed}."
    else:
        shown = ", ".join(repr(v) for v in valid_list[:_SHOWN_WHEN_TOO_MANY])
        message += f" There are {len(valid_list)} valid {kind} names: {shown}, ..."
    return ValueError(message)
