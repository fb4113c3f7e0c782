"""The backward pass's prefetches of the next knot's inputs (backward.c, warm_init and
warm_step) are in the compiled code.

They once were not: they were issued by a function of its own whose only effects were
__builtin_prefetch's, which gcc's IPA pure-const analysis does not count as side effects,
so it was marked const and every call deleted as dead code (no prefetch instruction in the
whole library). Now they are, spread over the knot's work: W2's backward pass took ~12 %
less time, ~20 % less once spread (issue 25). Compiles backward.c to assembly with the
runtime's own compiler and flags (about a second).
"""

from __future__ import annotations

import platform
import subprocess
import tempfile
from pathlib import Path

import pytest

from rh5opt.codegen.compiler import find_compiler
from rh5opt.runtime import library
from rh5opt.runtime.library import compiler_present, load_library

pytestmark = pytest.mark.skipif(not compiler_present(), reason="no C compiler here")

#: The mnemonic of a data prefetch per machine (x86: prefetcht0/1/2, AArch64: prfm).
PREFETCH = {"x86_64": "prefetch", "amd64": "prefetch", "i386": "prefetch", "i686": "prefetch",
            "aarch64": "prfm", "arm64": "prfm"}


def _backward_assembly() -> str:
    cc, reason = find_compiler()
    assert cc is not None, reason
    flags = load_library().flags  # the flags the loaded runtime was built with
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in library.source_files().items():
            Path(tmp, name).write_text(text, encoding="utf-8")
        out = Path(tmp, "backward.s")
        cmd = [*cc.command, "-std=gnu99", *flags, "-S", f"-I{tmp}", "-o", str(out),
               str(Path(tmp, "backward.c"))]
        subprocess.run(cmd, check=True, capture_output=True)
        return out.read_text()


def test_the_backward_pass_keeps_its_prefetches():
    mnemonic = PREFETCH.get(platform.machine().lower())
    if mnemonic is None:
        pytest.skip(f"no prefetch mnemonic known for {platform.machine()}")
    lines = [line.split() for line in _backward_assembly().splitlines()]
    count = sum(1 for words in lines if words and words[0].startswith(mnemonic))
    # warm_step, inlined where the factored and the dense pass call it
    assert count >= 2, f"{count} {mnemonic} instructions in backward.c's code"
