"""The knot functions' C: CasADi's code for an SX function, its output writes made cheap.

Why: CasADi guards every write of an output, ``if (res[k]!=0) res[k][j]=aN;`` (a caller may
pass no buffer for an output it does not want), and a knot's derivative function writes
every entry of its dense blocks, most of them constant zeros: W2's double-support one
(31 441 statements) has 7 884 such writes, 6 439 of them of the variable that holds ``0.``;
J2's largest 12 696, 10 135 zeros. Each check is a branch and a reload of ``res[k]``.

What :func:`rewrite` makes of ``casadi_f0``, the one function of such a file that computes:

* **the checks hoisted**: one pointer per output, ``rh5_rK = res[K] ? res[K] :
  rh5_scratch``, and each write ``rh5_rK[j]=aN;``. A missing output is written to a scratch
  buffer as large as the largest output (outputs are only written, never read, so what
  lands there is never used);
* **the zeros written in runs**: a write of a variable assigned ``0.`` once before it (or of
  the literal ``0.``) is dropped from the body, and the entries so dropped are cleared at
  the top, a ``memset`` per run of consecutive entries of one output (W2's 6 439 zeros: 257
  runs). That needs every entry to be written once (checked; else the code is left as it
  is) and the outputs not to overlap the inputs (CasADi's own rule: its code reads inputs
  after it has written outputs). The clearing is skipped when the caller sets the bit
  ``RH5_ZEROS_KEPT`` (2^30) of CasADi's ``mem`` argument (a memory slot's index
  otherwise, never that large): it says the buffers hold what this function wrote there
  at its last call, so its constant zeros are in place (the runtime's lanes, which
  differentiate knot after knot of one structure into one buffer, rh5opt/runtime/csrc/
  solver.c; RH5-full's double support clears 21 710 entries, 170 kB, at each call);
* **cuts**: every :data:`CUT_EVERY` statements an ``asm goto`` with an empty template, which
  emits no instruction but ends a basic block. Why: without CasADi's branches the body is
  one basic block of ~30 000 statements, and gcc's register allocator, which switches to
  its cheap mode only where pseudo-registers × basic blocks reach 2^26 (``lra_simple_p``,
  set in gcc's ira.cc; CasADi's 7 884 branches reached it), then spends 4 s in LRA's
  hard-register assignment and 3 s in IRA (``-ftime-report``) where it spent 0.4 s, and no
  flag of gcc 12 trims that (the table). Only gcc builds at ``-O1`` and above see the cuts
  (``__OPTIMIZE__``): tcc and ``-O0`` have nothing to gain from them.

The arithmetic is the same operations in the same order, and no build this applies to
(:func:`applies`: ``-O0``, ``-O1``) contracts a multiply and an add into an FMA (gcc forms
FMAs in its ``widening_mul`` pass, gated by ``-fexpensive-optimizations``, on from ``-O2``;
``-O1 -march=native`` builds of these functions hold no FMA instruction), so the rewritten
code computes the bits of CasADi's (tests/test_compile_tiers.py checks both tiers, also with
outputs not asked for). At ``-O2`` and above the larger blocks could fuse other pairs, so
the code is compiled as CasADi wrote it there.

Measured (gcc 12.2, ``-O1 -march=native``, AMD EPYC, one call on random inputs, best of
200 x 100 calls, variants interleaved; compile: user+sys CPU of gcc; the shared 2-core
machine at a load of 1-3, so a column is comparable within itself, ±20 % between runs;
every variant gives the same output bits as CasADi's code):

=====================================  ==================  ==================
code (flags ``-O1 -march=native`` +)   W2 double support   J2 largest
                                       run us / compile s  run us / compile s
=====================================  ==================  ==================
CasADi's (before)                      9.8-10.5 / 7.5      16.1-16.4 / 16.4
checks hoisted (the old -O0 rewrite)   7.9-8.0 / 20.7      11.8 / 23.3
hoisted + zero runs                    6.3-6.5 / 12.3-13.3 10.5 / 4.1
 + ``-fira-algorithm=priority``        6.1 / 16.5
 + ``-fno-tree-ter``, ``-fno-ira-      6.4 / 12.1-12.3
   share-spill-slots`` or ``-fno-ira-
   hoist-pressure``
 + ``-fno-lra-remat``                  7.8 / 16.8
 + ``-fno-tree-dse -fno-dse``          6.6 / 17.1
 + a never-taken test every 128        8.4 / 21.8
 + a never-taken test every 64         6.7 / 3.3-3.6
 + cuts every 128                      6.5 / -             10.3 / 5.3
 + cuts every 64                       6.5 / 3.8           10.3 / 4.6
 + cuts every 32 (chosen)              6.3 / 2.8-4.2       10.0-10.4 / 4.9-5.7
 + cuts every 16                       -                   10.6 / 5.9
=====================================  ==================  ==================

At a load of 3 (12:00): CasADi's 12.8 us / 11.9-12.8 s against the chosen 8.1 us / 5.3-6.0 s
(W2), 19.3 us / 28.1-29.4 s against 11.6 us / 9.9-10.1 s (J2). The tiny test biped's running
derivative function: 4.5 -> 2.8 us, 5.2 -> 3.2 s.

Chosen: hoisted, zeros in runs, a cut every 32 statements: the fastest code (-35 to -40 %
per call) at about half the compile CPU of CasADi's code or less, where the hoisting alone
cost 2.8x the compile; no flag brought the hoisted code's compile down. A never-taken test
as the cut (``if (p==0) return 1;`` through a volatile pointer) costs a load and a branch
each and, at every 128 statements, still leaves gcc below the threshold of its cheap
allocator (21.8 s); the cuts' ``asm goto`` emits nothing.

Code of any other shape is left as it is (:func:`rewrite` returns None). The cache key of a
library built from rewritten code includes the sha256 of this file (:func:`key_fields`).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from pathlib import Path

#: A cut (see the module docstring) after every this many statements of the body.
CUT_EVERY = 32
#: The bit of CasADi's ``mem`` argument by which a caller says the output buffers still hold
#: this function's constant zeros (``RH5_ZEROS_KEPT`` in the C, and in rh5_runtime.h).
ZEROS_KEPT = 0x40000000

_HEAD = re.compile(r"^static int casadi_f0\(const casadi_real\*\* arg, casadi_real\*\* res, "
                   r"casadi_int\* iw, casadi_real\* w, int mem\) \{\n", re.M)
_TAIL = "  return 0;\n}\n"
_WRITE = re.compile(r"^  if \(res\[(\d+)\]!=0\) res\[(\d+)\]\[(\d+)\]=(a\d+|0\.);$", re.M)
_ASSIGNED = re.compile(r"^  (a\d+)=", re.M)
_ZERO = re.compile(r"^  (a\d+)=0\.;$", re.M)
#: The one shape of body this knows: lines of declarations, assignments and guarded writes.
_BODY = re.compile(r"(?:  (?:casadi_real a\d+(?:, a\d+)*|a\d+=[^;\n]*|"
                   r"if \(res\[\d+\]!=0\) res\[\d+\]\[\d+\]=(?:a\d+|0\.));\n)*")

_PRELUDE = """/* rh5opt.codegen.fastc: output checks hoisted, zeros cleared in runs, cuts */
#include <string.h>
#ifndef RH5_ZEROS_KEPT
#define RH5_ZEROS_KEPT 0x40000000 /* mem flag (ZEROS_KEPT): the buffers hold this function's zeros */
#endif
#if defined(__GNUC__) && !defined(__clang__) && defined(__OPTIMIZE__)
#define RH5_CUT __asm__ goto ("" :::: rh5_cut)
#define RH5_CUT_EXIT rh5_cut: return 1;
#else
#define RH5_CUT
#define RH5_CUT_EXIT
#endif
"""


def applies(flags: Sequence[str]) -> bool:
    """Whether a library built with ``flags`` is built from :func:`rewrite`'s code: when the
    last optimization level is ``-O0`` or ``-O1`` (where nothing is contracted into FMAs,
    see the module docstring)."""
    levels = [f for f in flags if f.startswith("-O")]
    return bool(levels) and levels[-1] in ("-O0", "-O1")


def key_fields(flags: Sequence[str]) -> dict[str, str]:
    """What a cache key of a library built with ``flags`` adds for the rewrite: the sha256
    of this module's source where it applies, nothing elsewhere."""
    if not applies(flags):
        return {}
    return {"fastc": hashlib.sha256(Path(__file__).read_bytes()).hexdigest()}


def source_for(code: str, flags: Sequence[str]) -> str | None:
    """The C a library of ``code`` built with ``flags`` is compiled from, if not ``code``
    itself: :func:`rewrite`'s where it :func:`applies` and knows the code's shape."""
    return rewrite(code) if applies(flags) else None


def _runs(entries: list[int]) -> list[tuple[int, int]]:
    """Sorted ``entries`` as ``(first, count)`` runs of consecutive ones."""
    runs: list[tuple[int, int]] = []
    for j in sorted(entries):
        if runs and runs[-1][0] + runs[-1][1] == j:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((j, 1))
    return runs


def rewrite(code: str) -> str | None:
    """``code`` with ``casadi_f0``'s output writes rewritten (see the module docstring), or
    None if it is not of the one shape this knows (one ``casadi_f0`` of declarations,
    assignments and guarded writes, each entry written once) or writes no output."""
    head = _HEAD.search(code)
    if head is None or _HEAD.search(code, head.end()) is not None:
        return None
    end = code.find(_TAIL, head.end())
    if end < 0:
        return None
    body = code[head.end():end]
    if _BODY.fullmatch(body) is None:
        return None
    counts: dict[str, int] = {}
    for name in _ASSIGNED.findall(body):
        counts[name] = counts.get(name, 0) + 1
    # variables that hold 0. wherever they are read: assigned once, to 0.
    zero_at = {m.group(1): m.start() for m in _ZERO.finditer(body) if counts[m.group(1)] == 1}
    zeros: dict[int, list[int]] = {}
    sizes: dict[int, int] = {}
    written: set[tuple[int, int]] = set()

    def write(m: re.Match) -> str:
        k, j, value = int(m.group(1)), int(m.group(3)), m.group(4)
        if m.group(1) != m.group(2) or (k, j) in written:
            raise ValueError  # not the known shape
        written.add((k, j))
        sizes[k] = max(sizes.get(k, 0), j + 1)
        if value == "0." or (value in zero_at and zero_at[value] < m.start()):
            zeros.setdefault(k, []).append(j)
            return "\0"  # a line to drop
        return f"  rh5_r{k}[{j}]={value};"

    try:
        lines = [line for line in _WRITE.sub(write, body).split("\n")[:-1] if line != "\0"]
    except ValueError:
        return None
    if not sizes:
        return None
    out: list[str] = []
    for i in range(0, len(lines), CUT_EVERY):
        out += lines[i:i + CUT_EVERY]
        out.append("  RH5_CUT;")
    setup = [f"  casadi_real rh5_scratch[{max(sizes.values())}];"]
    setup += [f"  casadi_real* rh5_r{k} = res[{k}] ? res[{k}] : rh5_scratch;"
              for k in sorted(sizes)]
    clears = [f"    rh5_r{k}[{first}]=0.;" if count == 1 else
              f"    memset(rh5_r{k}+{first}, 0, {count}*sizeof(casadi_real));"
              for k in sorted(zeros) for first, count in _runs(zeros[k])]
    if clears:  # skipped where the caller says its buffers still hold them (ZEROS_KEPT)
        setup += ["  if (!(mem & RH5_ZEROS_KEPT)) {", *clears, "  }"]
    start = head.start()
    return (code[:start] + _PRELUDE + code[start:head.end()] + "\n".join(setup + out)
            + "\n  return 0;\n  RH5_CUT_EXIT\n}\n" + code[end + len(_TAIL):])
