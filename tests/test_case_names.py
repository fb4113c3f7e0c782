"""Case names and paths are told apart (rh5opt.case.schema.resolve_case_path), with messages
that say what was tried."""

from __future__ import annotations

from pathlib import Path

import pytest

from rh5opt.case.schema import CaseError, load_case, resolve_case_path, shipped_cases
from rh5opt.cli import main

SHORT = Path(__file__).parent / "data" / "walk-short.toml"


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_a_folder_or_file_named_like_a_shipped_case_does_not_shadow_it(workdir: Path) -> None:
    (workdir / "squats").mkdir()
    (workdir / "W2").write_text("not a case")
    assert resolve_case_path("squats") == shipped_cases()["squats"]
    assert resolve_case_path("W2") == shipped_cases()["walk-dynamic"]


def test_a_path_to_a_directory_is_named_as_a_directory(workdir: Path) -> None:
    (workdir / "squats").mkdir()
    with pytest.raises(CaseError, match=r"case file './squats' is a directory, not a TOML file\."
                                        r" The shipped case 'squats' is named without a path"):
        resolve_case_path("./squats")
    with pytest.raises(CaseError, match="is a directory"):
        resolve_case_path(workdir / "squats")  # a PathLike is always a path


def test_a_missing_toml_path_says_which_path_was_tried(workdir: Path) -> None:
    with pytest.raises(CaseError) as caught:
        resolve_case_path("squats.toml")
    message = str(caught.value)
    assert message.startswith("case file 'squats.toml' does not exist (tried the path "
                              f"'{workdir / 'squats.toml'}').")
    assert "rh5opt solve squats." in message
    with pytest.raises(CaseError, match=r"case file 'cases/mine.toml' does not exist") as caught:
        resolve_case_path("cases/mine.toml")
    assert "shipped" not in str(caught.value)


def test_an_unknown_name_lists_the_shipped_ones_and_what_else_was_tried(workdir: Path) -> None:
    with pytest.raises(CaseError, match=r"unknown case 'walk-dynamc'; did you mean 'walk-dynamic'"
                                        r".*No file 'walk-dynamc' exists here either"):
        resolve_case_path("walk-dynamc")
    (workdir / "mycases").mkdir()
    with pytest.raises(CaseError, match=r"unknown case 'mycases'.*There is a directory 'mycases'"
                                        r" here, but a case file is a TOML file"):
        resolve_case_path("mycases")
    with pytest.raises(CaseError, match="the case name is empty"):
        resolve_case_path("  ")


def test_an_existing_file_without_suffix_is_a_path(workdir: Path) -> None:
    (workdir / "mine").write_text(SHORT.read_text())
    assert resolve_case_path("mine") == Path("mine")
    assert load_case("mine").name == "walk-short"


def test_cli_solve_squats_beside_a_squats_folder_solves_the_shipped_case(workdir: Path, capsys) -> None:
    """The size guard, run on the resolved case before anything is built, shows which case
    was taken (a tiny memory limit refuses it by name)."""
    (workdir / "squats").mkdir()
    assert main(["solve", "squats", "--max-memory-gb", "0.001", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error: case 'squats' is too large: 198 knots")
    assert list((workdir / "squats").iterdir()) == [] and not (workdir / "results").exists()
