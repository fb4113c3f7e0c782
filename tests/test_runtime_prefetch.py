"""The backward pass's cache warming of the next knot's inputs (backward.c, prefetch_knot)
is in the compiled code.

It once was not: prefetch_knot was a function of its own whose only effects were
__builtin_prefetch's, which gcc's IPA pure-const analysis does not count as side effects,
so it was marked const and every call deleted as dead code (no prefetch instruction in the
whole library). Now inlined, and warming with volatile loads (marked by an asm comment in
the assembly): W2's backward pass took ~12 % less time, then ~9 % less again (issue 25).
Compiles backward.c to assembly with the runtime's own compiler and flags (about a second).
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

#: The machines where backward.c marks its cache-warming loads (WARM_MARK).
MARKED = ("x86_64", "amd64", "i386", "i686", "aarch64", "arm64")
MARK = "rh5 cache-warming load"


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


def test_the_backward_pass_keeps_its_cache_warming_loads():
    if platform.machine().lower() not in MARKED:
        pytest.skip(f"backward.c has no asm comment syntax for {platform.machine()}")
    count = _backward_assembly().count(MARK)
    # prefetch_knot warms Lzz, Lz and D, Jq, Jv (or Fz): one loop each at least
    assert count >= 4, f"{count} cache-warming loads in backward.c's code"
