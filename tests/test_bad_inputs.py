"""The bad-input corpus (tests/data/bad/manifest.toml): every input gives its message.

Case files, URDFs, solution files and command lines run through ``rh5opt.cli.main`` in
process (exit status, ``rh5opt: error:`` and no traceback, the message fragment, and no
output written for input that is bad before the run starts); broken cache entries run
through ``rh5opt.codegen.compile_function`` in a private cache (a CacheRebuildWarning with
the message, then a library that evaluates right).
"""

from __future__ import annotations

import json
import shutil
import sys
import warnings
from pathlib import Path

import casadi
import pytest

from rh5opt.cli import main

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DATA = Path(__file__).parent / "data"
BAD = DATA / "bad"
REPO = Path(__file__).resolve().parents[1]
ENTRIES = tomllib.loads((BAD / "manifest.toml").read_text(encoding="utf-8"))["input"]


def _id(entry: dict) -> str:
    return entry.get("id") or entry["file"]


def _expand(text: str, tmp: Path) -> str:
    """``text`` with {bad}, {data}, {repo}, {tmp} and {cases} (how many names a case may be
    given by: the shipped cases and their aliases) filled in."""
    from rh5opt.case.schema import ALIASES, shipped_cases

    return text.format(bad=BAD, data=DATA, repo=REPO, tmp=tmp, cases=len(shipped_cases()) + len(ALIASES))


def test_the_corpus_is_large_and_every_file_in_it_is_listed() -> None:
    kinds = {e["kind"] for e in ENTRIES}
    assert kinds == {"case", "urdf", "solution", "cli", "cache"}
    assert len(ENTRIES) >= 30
    listed = {e["file"] for e in ENTRIES if "file" in e}
    present = {str(p.relative_to(BAD)) for p in BAD.rglob("*")
               if p.is_file() and p.name not in ("manifest.toml", "make_solutions.py")}
    assert present == listed
    assert len({_id(e) for e in ENTRIES}) == len(ENTRIES)


def _command(entry: dict, tmp: Path) -> tuple[list[str], Path | None]:
    kind = entry["kind"]
    if kind == "case":
        out = tmp / "out"
        return ["solve", str(BAD / entry["file"]), "--out", str(out), "--max-iter", "0",
                "--no-outputs", "--quiet"], out
    if kind == "urdf":
        return ["info", str(BAD / entry["file"])], None
    if kind == "solution":
        folder = tmp / "run"
        folder.mkdir()
        shutil.copy(BAD / entry["file"], folder / "solution.npz")
        return ["report", str(folder), "--no-figures"], None
    for name in entry.get("files", []):
        (tmp / name).write_text("a file\n")
    for name in entry.get("dirs", []):
        (tmp / name).mkdir()
    return [_expand(a, tmp) for a in entry["args"]], tmp / "out"


@pytest.mark.parametrize("entry", [e for e in ENTRIES if e["kind"] != "cache"], ids=_id)
def test_bad_input_gives_its_message(entry: dict, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    for name, value in entry.get("env", {}).items():
        monkeypatch.setenv(name, _expand(value, tmp_path))
    args, out = _command(entry, tmp_path)
    before = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    code = main(args)
    captured = capsys.readouterr()
    err = captured.err
    assert code == entry["exit"], err
    assert "Traceback" not in err and "Traceback" not in captured.out
    lines = [line for line in err.splitlines() if line.startswith("rh5opt: error:")]
    assert len(lines) == 1, err
    assert _expand(entry["message"], tmp_path) in lines[0]
    after = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    if entry.get("writes"):
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "error" and summary["converged"] is False
    else:  # bad input loses nothing and writes nothing
        assert after == before


def _probe() -> casadi.Function:
    x = casadi.SX.sym("x", 2)
    return casadi.Function("corpus_probe", [x], [casadi.vertcat(casadi.sin(x[0]) * x[1], x[0] ** 2)])


@pytest.mark.filterwarnings("default::rh5opt.codegen.build.CacheRebuildWarning")
@pytest.mark.parametrize("entry", [e for e in ENTRIES if e["kind"] == "cache"], ids=_id)
def test_broken_cache_entry_is_rebuilt_with_its_message(entry: dict, tmp_path: Path, monkeypatch) -> None:
    from rh5opt.codegen import CacheRebuildWarning, compile_function

    monkeypatch.setenv("RH5OPT_CACHE_DIR", str(tmp_path / "cache"))
    compile_function(_probe(), verbose=False)
    [library] = (tmp_path / "cache" / "codegen").glob("corpus_probe-*.so")
    metadata = library.with_suffix(".json")
    plant = entry["plant"]
    if plant == "library":
        library.write_bytes((BAD / entry["file"]).read_bytes())
    elif plant == "metadata":
        metadata.write_bytes((BAD / entry["file"]).read_bytes())
    elif plant == "metadata-patch":
        sidecar = json.loads(metadata.read_text())
        sidecar.update(json.loads((BAD / entry["file"]).read_text()))
        metadata.write_text(json.dumps(sidecar))
    else:
        assert plant == "remove-library"
        library.unlink()
    with pytest.warns(CacheRebuildWarning) as caught:
        f = compile_function(_probe(), verbose=False)
    assert any(entry["message"] in str(w.message) for w in caught), [str(w.message) for w in caught]
    assert f.class_name() == "External"
    assert f([0.5, 3.0]).full().ravel().tolist() == \
        pytest.approx([3.0 * 0.479425538604203, 0.25], rel=1e-15)
