"""What each source file imports is stored by the file's contents (rh5opt.codegen.sources):
a warm run parses nothing, an edited file is parsed again (never a stale closure)."""

from __future__ import annotations

from pathlib import Path

import pytest

from rh5opt.codegen import sources
from rh5opt.codegen.cache import CACHE_DIR_ENV


def _package(root: Path, a_imports: str) -> Path:
    pkg = root / "rh5opt"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text(f"import {a_imports}\n")
    (pkg / "b.py").write_text("X = 1\n")
    (pkg / "c.py").write_text("from . import b\n")
    return pkg


def _names(paths, pkg: Path) -> list[str]:
    return sorted(str(p.relative_to(pkg)) for p in paths)


def test_imports_are_stored_by_content_and_edits_are_parsed_again(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "cache"))
    sources.forget_parsed_imports()
    pkg = _package(tmp_path / "src", "rh5opt.b")
    assert _names(sources.source_closure(["rh5opt.a"], pkg), pkg) == ["__init__.py", "a.py", "b.py"]
    assert list((tmp_path / "cache" / "sources").glob("*.json"))

    def no_parsing(*args, **kwargs):
        raise AssertionError("parsed a file whose imports are stored")

    sources.forget_parsed_imports()  # as a new process: only the store on disk is known
    with monkeypatch.context() as m:
        m.setattr(sources.ast, "parse", no_parsing)
        assert _names(sources.source_closure(["rh5opt.a"], pkg), pkg) == ["__init__.py", "a.py",
                                                                           "b.py"]
        (pkg / "a.py").write_text("import rh5opt.c\n")  # the same path, new contents
        with pytest.raises(AssertionError, match="parsed a file"):
            sources.source_closure(["rh5opt.a"], pkg)
    assert _names(sources.source_closure(["rh5opt.a"], pkg), pkg) == ["__init__.py", "a.py",
                                                                       "b.py", "c.py"]
    sources.forget_parsed_imports()
