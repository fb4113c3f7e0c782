"""Solution: validation of the knot conventions, save/load round trip, corrupt files."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from rh5opt.results.solution import Solution


def small_solution() -> Solution:
    """Five knots: contact, contact, impulse, contact, terminal; 2 soles, nx = 5, nu = 2."""
    rng = np.random.default_rng(0)
    times = np.array([0.0, 0.01, 0.02, 0.02, 0.03])
    us = rng.normal(size=(4, 2))
    us[2] = np.nan
    contacts = np.array([[1, 1], [1, 0], [0, 1], [1, 1], [1, 1]], dtype=bool)
    wrenches = np.where(contacts[..., None], rng.normal(size=(5, 2, 6)), np.nan)
    return Solution(
        case="W2",
        robot_spec={
            "name": "rh5",
            "variant": "fixed-arms",
            "soles": ["FL_SupportCenter", "FR_SupportCenter"],
            "foot_size": [0.2, 0.08],
            "locked": None,
            "posture": {"BodyPitch": 0.2},
        },
        times=times,
        xs=rng.normal(size=(5, 5)),
        us=us,
        knot_kinds=["contact", "contact", "impulse", "contact", "terminal"],
        contacts=contacts,
        wrenches=wrenches,
        status="converged",
        converged=True,
        cost=1581.85,
        iterations=25,
        info={"solver": "fddp", "cost_log": np.array([3.0, 2.0, 1.5]), "stop": np.float64(1e-8)},
    )


def test_round_trip_keeps_every_field(tmp_path: Path) -> None:
    original = small_solution()
    path = original.save(tmp_path / "solution.npz")
    assert path.is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["solution.npz"]  # no temporary file left
    loaded = Solution.load(path)
    for name in ("times", "xs", "us", "contacts", "wrenches"):
        assert np.array_equal(getattr(loaded, name), getattr(original, name), equal_nan=True), name
    assert loaded.contacts.dtype == bool
    for name in ("case", "robot_spec", "knot_kinds", "status", "converged", "cost", "iterations"):
        assert getattr(loaded, name) == getattr(original, name), name
    assert loaded.info == {"solver": "fddp", "cost_log": [3.0, 2.0, 1.5], "stop": 1e-8}
    assert loaded.duration == pytest.approx(0.03)
    assert loaded.dts.tolist() == pytest.approx([0.01, 0.01, 0.0, 0.01])


def test_saving_over_an_existing_file_replaces_it(tmp_path: Path) -> None:
    first = small_solution()
    first.save(tmp_path / "solution.npz")
    second = Solution(**{**first.__dict__, "cost": 2.5})
    second.save(tmp_path / "solution.npz")
    assert Solution.load(tmp_path / "solution.npz").cost == 2.5


def test_a_failed_save_leaves_no_file_behind(tmp_path: Path) -> None:
    broken = small_solution()
    broken.info["bad"] = object()
    with pytest.raises(ValueError, match="info cannot be stored"):
        broken.save(tmp_path / "solution.npz")
    assert list(tmp_path.iterdir()) == []


def test_a_corrupt_file_is_a_clear_error(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip archive at all")
    with pytest.raises(ValueError, match="not a readable solution file"):
        Solution.load(garbage)
    good = small_solution().save(tmp_path / "solution.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="not a readable solution file"):
        Solution.load(truncated)
    with pytest.raises(FileNotFoundError):
        Solution.load(tmp_path / "missing.npz")


def test_a_file_with_missing_fields_names_them(tmp_path: Path) -> None:
    good = small_solution().save(tmp_path / "solution.npz")
    with np.load(good) as archive:
        fields = {name: archive[name] for name in archive.files if name not in ("wrenches", "cost")}
    partial = tmp_path / "partial.npz"
    np.savez(partial, **fields)
    with pytest.raises(ValueError, match="missing field\\(s\\) wrenches, cost"):
        Solution.load(partial)
    other = tmp_path / "other.npz"
    np.savez(
        other, **{**fields, "wrenches": np.zeros(3), "cost": np.array(1.0), "format": np.array("something")}
    )
    with pytest.raises(ValueError, match="format 'something'"):
        Solution.load(other)
    wrong_shape = tmp_path / "wrong_shape.npz"
    np.savez(wrong_shape, **{**fields, "wrenches": np.zeros((5, 2, 3)), "cost": np.array(1.0)})
    with pytest.raises(ValueError, match="invalid solution: Solution.wrenches has shape \\(5, 2, 3\\)"):
        Solution.load(wrong_shape)
    assert zipfile.is_zipfile(partial)


def test_validation_of_the_knot_conventions() -> None:
    base = small_solution().__dict__
    with pytest.raises(ValueError, match="knot_kinds has 4 entries, expected 5"):
        Solution(**{**base, "knot_kinds": base["knot_kinds"][:4]})
    with pytest.raises(ValueError, match="unknown knot kind 'impuls' of knot 2; did you mean 'impulse'"):
        Solution(**{**base, "knot_kinds": ["contact", "contact", "impuls", "contact", "terminal"]})
    with pytest.raises(ValueError, match="impulse knot 2 must have duration 0"):
        Solution(**{**base, "times": np.array([0.0, 0.01, 0.02, 0.03, 0.04])})
    with pytest.raises(ValueError, match="knot 0 of kind 'contact' has duration 0"):
        Solution(**{**base, "times": np.array([0.0, 0.0, 0.02, 0.02, 0.03])})
    with pytest.raises(ValueError, match="must not decrease"):
        Solution(**{**base, "times": np.array([0.0, 0.01, 0.02, 0.02, 0.015])})
    with pytest.raises(ValueError, match="us has shape \\(5, 2\\), expected \\(4, any\\)"):
        Solution(**{**base, "us": np.zeros((5, 2))})
    us = base["us"].copy()
    us[1, 0] = np.nan
    with pytest.raises(ValueError, match="us\\[1\\] of a 'contact' knot"):
        Solution(**{**base, "us": us})
    wrenches = base["wrenches"].copy()
    wrenches[3, 1, 2] = np.nan
    with pytest.raises(ValueError, match="wrenches\\[3, 1\\] is not finite although sole 1 is in contact"):
        Solution(**{**base, "wrenches": wrenches})
    kinds = ["contact", "flight", "impulse", "contact", "terminal"]
    with pytest.raises(ValueError, match="flight knot 1 has soles in contact"):
        Solution(**{**base, "knot_kinds": kinds})
    # A terminal knot may lack its wrenches, and may be followed by a knot at the same
    # time (problems solved in sequence).
    wrenches = base["wrenches"].copy()
    wrenches[4] = np.nan
    Solution(**{**base, "wrenches": wrenches})
    Solution(**{**base, "knot_kinds": ["contact", "contact", "terminal", "contact", "terminal"]})
