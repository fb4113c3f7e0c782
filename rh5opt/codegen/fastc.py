"""The fast tier's C: CasADi's code for an SX function, its output checks hoisted.

Why: CasADi guards every write of an output, ``if (res[k]!=0) res[k][j]=aN;`` (a caller may
pass no buffer for an output it does not want). A knot's derivative function writes every
entry of its dense blocks, so W2's double-support one has 7 884 such branches, and at
``-O0`` each is a basic block gcc allocates registers over. Measured with gcc 12 on it
(39 211 instructions, 1 028 kB of C; user CPU, the 2-core machine loaded): 2.75 s whole,
2.0 s with the checks hoisted (-27 %); its value function (84 checks) gains nothing.

How: the body of ``casadi_f0`` gets one pointer per output, ``rh5_r[k] = res[k] ? res[k] :
rh5_scratch``, and its writes become ``rh5_r[k][j]=aN;``: a missing output is written to a
scratch buffer the size of the largest output (outputs are only written, never read, so
what lands there is never used). The arithmetic is the same operations in the same order,
so an ``-O0`` build (which contracts nothing across statements) computes the same bits
(tests/test_compile_tiers.py). Only ``-O0`` builds use it (:func:`applies`): an optimizing
build may fuse multiplies and adds within a basic block, and removing the branches makes
the blocks larger, which could change the rounding of the optimized tier.

Code of any other shape is left as it is (:func:`rewrite` returns None). The cache key of a
library built from rewritten code includes the sha256 of this file (:func:`key_fields`).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from pathlib import Path

_HEAD = re.compile(r"^static int casadi_f0\(const casadi_real\*\* arg, casadi_real\*\* res, "
                   r"casadi_int\* iw, casadi_real\* w, int mem\) \{\n", re.M)
_WRITE = re.compile(r"^  if \(res\[(\d+)\]!=0\) res\[(\d+)\]\[(\d+)\]=", re.M)
_TAIL = "  return 0;\n}\n"


def applies(flags: Sequence[str]) -> bool:
    """Whether a library built with ``flags`` is built from :func:`rewrite`'s code: when the
    last optimization level is ``-O0``."""
    levels = [f for f in flags if f.startswith("-O")]
    return bool(levels) and levels[-1] == "-O0"


def key_fields(flags: Sequence[str]) -> dict[str, str]:
    """What a cache key of a library built with ``flags`` adds for the rewrite: the sha256
    of this module's source where it applies, nothing elsewhere."""
    if not applies(flags):
        return {}
    return {"fastc": hashlib.sha256(Path(__file__).read_bytes()).hexdigest()}


def rewrite(code: str) -> str | None:
    """``code`` with the output checks of ``casadi_f0`` hoisted (see the module
    docstring), or None if it is not of the one shape this knows or has no checks."""
    head = _HEAD.search(code)
    if head is None or _HEAD.search(code, head.end()) is not None:
        return None
    end = code.find(_TAIL, head.end())
    if end < 0:
        return None
    body = code[head.end():end]
    sizes: dict[int, int] = {}
    for match in _WRITE.finditer(body):
        k, k2, j = (int(g) for g in match.groups())
        if k != k2:
            return None
        sizes[k] = max(sizes.get(k, 0), j + 1)
    if not sizes:
        return None
    body = _WRITE.sub(lambda m: f"  rh5_r[{m.group(1)}][{m.group(3)}]=", body)
    if "res[" in body:
        return None  # another use of the outputs: not the known shape
    n_out = max(sizes) + 1
    setup = (f"  casadi_real rh5_scratch[{max(sizes.values())}];\n"
             f"  casadi_real* rh5_r[{n_out}];\n"
             + "".join(f"  rh5_r[{k}] = res[{k}] ? res[{k}] : rh5_scratch;\n"
                       for k in range(n_out)))
    return code[:head.end()] + setup + body + code[end:]
