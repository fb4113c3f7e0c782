"""The documentation site: it builds with no warning, and it covers what it must.

``mkdocs build --strict`` (mkdocs.yml) runs once for the module, into a temporary folder:
every warning fails it — a broken link or anchor, an API object mkdocstrings cannot find,
a case-file key the generated table cannot explain (docs/hooks/generate.py). On the
built site: the CLI page has a section for every subcommand of the argument parser
(walked here, nested ones included), the API page one for every public name of
``rh5opt``, and the notebook pages are the executed copies of the current notebooks. The
output-file reference is checked against files rh5opt writes for the tiny test robot.
The docs dependencies are in the ``test`` extra, so nothing here is skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
TINY = REPO / "tests" / "data" / "tiny-biped.toml"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The site built by ``mkdocs build --strict`` from this checkout."""
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
                          cwd=REPO, env=env, capture_output=True, text=True)
    said = [line for line in (done.stdout + done.stderr).splitlines()
            if line.startswith(("WARNING", "ERROR", "Aborted", "Traceback")) or "Error" in line]
    assert done.returncode == 0, "\n".join(said) or done.stderr[-3000:]
    return out


def _page(site: Path, name: str) -> str:
    return (site / name / "index.html").read_text()


def _subcommands(parser: argparse.ArgumentParser, words=("rh5opt",)):
    """Every subcommand below ``parser`` as its words, depth first (argparse keeps them in
    its private ``_SubParsersAction``: there is no public listing)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*words, name)
                yield from _subcommands(sub, (*words, name))


def test_every_subcommand_has_a_section_in_the_cli_page(site: Path) -> None:
    from rh5opt.cli import build_parser

    commands = list(_subcommands(build_parser()))
    assert len(commands) >= 12, commands  # info, solve, list, ..., mpc
    page = _page(site, "reference/cli")
    missing = [" ".join(c) for c in commands if f'id="{"-".join(c)}"' not in page]
    assert not missing, f"the CLI page has no section for {missing}"


def _documented_path(name: str) -> str:
    """Where the API page documents ``rh5opt.<name>``: the object's own module path."""
    import rh5opt

    value = getattr(rh5opt, name)
    if name == "__version__":
        return "rh5opt.__version__"
    if isinstance(value, type(rh5opt)):
        return value.__name__
    return f"{value.__module__}.{value.__qualname__}"


def test_every_public_name_has_a_section_in_the_api_page(site: Path) -> None:
    import rh5opt

    names = set(rh5opt.__all__) | {n for n in vars(rh5opt) if not n.startswith("_")
                                   and n not in ("os", "version", "PackageNotFoundError")
                                   and not isinstance(vars(rh5opt)[n], type(rh5opt))}
    assert {"solve", "load", "Plan", "load_robot", "simulate", "mpc"} <= names
    page = _page(site, "reference/api")
    missing = {n: _documented_path(n) for n in sorted(names)
               if f'id="{_documented_path(n)}"' not in page}
    assert not missing, f"the API page has no section for {missing}"


def test_the_case_file_page_lists_every_key_of_the_schema(site: Path) -> None:
    from rh5opt.case import schema

    page = _page(site, "guide/cases")
    tables = {"top": schema.TOP_KEYS, "robot": schema.ROBOT_KEYS, "contacts": schema.CONTACT_KEYS,
              "costs": schema.COST_KEYS, "solver": schema.SOLVER_KEYS,
              "sequence": schema.SEQUENCE_KEYS, "limits": schema.LIMIT_KEYS, "mpc": schema.MPC_KEYS,
              **{f"phases-{kind}": keys for kind, keys in schema.PHASE_KEYS.items()}}
    for table, keys in tables.items():
        start = page.index(f'id="keys-{table}"')
        section = page[start:page.find("<h3", start + 1)]
        rows = set(re.findall(r"<tr>\s*<td><code>([a-z_]+)</code></td>", section))
        assert rows == set(keys), (table, sorted(rows ^ set(keys)))
    assert "(0, 1]" in page and ">s<" in page  # a phase's dt: its range and unit


def test_notebook_pages_render_the_executed_copies_of_the_current_notebooks(site: Path) -> None:
    sources = sorted((REPO / "notebooks").glob("*.ipynb"))
    copies = sorted((REPO / "docs" / "notebooks").glob("*.ipynb"))
    assert [p.name for p in copies] == [p.name for p in sources]
    rerun = "rerun `python docs/hooks/execute_notebooks.py {}`"
    for source, copy in zip(sources, copies):
        wanted = [(c["cell_type"], "".join(c["source"])) for c in json.loads(source.read_text())["cells"]]
        cells = json.loads(copy.read_text())["cells"]
        assert [(c["cell_type"], "".join(c["source"])) for c in cells] == wanted, \
            f"docs/notebooks/{copy.name} is not the executed {source.name}: " + rerun.format(source.stem)
        code = [c for c in cells if c["cell_type"] == "code"]
        assert all(c["execution_count"] is not None for c in code), rerun.format(source.stem)
        assert not [o for c in code for o in c["outputs"] if o["output_type"] == "error"]
        assert any("image/png" in o.get("data", {}) for c in code for o in c["outputs"]), copy.name
        page = _page(site, f"notebooks/{source.stem}")
        assert page.count("data:image/png;base64,") >= 1, copy.name
    gait = _page(site, "notebooks/gait_design")
    assert "data:image/gif;base64," in gait  # the animation, inline


def test_readme_is_a_front_page_starting_with_the_two_commands() -> None:
    readme = (REPO / "README.md").read_text().splitlines()
    assert len(readme) <= 150, len(readme)
    start = readme.index("```bash")
    assert [line for line in readme[:start] if line.strip()] == ["# rh5opt"]
    assert readme[start + 1:start + 4] == ["pip install -e . && rh5opt solve walk-dynamic",
                                           'pip install -e ".[test]" && python -m pytest -q', "```"]


def test_readme_links_lead_to_files_of_the_repository() -> None:
    """README.md is read on the forge, outside the site: its relative links are checked here
    (the site build checks the pages' own)."""
    readme = (REPO / "README.md").read_text()
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme)
    assert len(links) >= 15, links
    broken = [link for link in links if "://" not in link and not (REPO / link).exists()]
    assert not broken, f"README.md links to {broken}, which do not exist"


# --- the output-file reference against real output files -----------------------------------


def _documented_keys(page: str) -> dict[str, set[str]]:
    """The keys docs/reference/outputs.md lists for each file (first column of its tables)."""
    keys: dict[str, set[str]] = {}
    current = None
    for line in page.splitlines():
        heading = re.fullmatch(r"## `([a-z]+\.json)`", line)
        if heading:
            current = keys.setdefault(heading.group(1), set())
        elif current is not None and line.startswith("| `"):
            current.update(re.findall(r"`([a-z_0-9]+)`", line.split(" | ")[0]))
    return keys


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> dict[str, dict]:
    """summary.json, analysis.json, sim.json, mpc.json and study.json of the tiny biped."""
    import rh5opt
    from rh5opt.pipeline import solve_case
    from rh5opt.study import Axis, grid_study, run_study

    root = tmp_path_factory.mktemp("outputs")
    solve_case(TINY, root / "plan", verbose=False)
    rh5opt.simulate(root / "plan", "mujoco", hold=0.05, out=root / "sim", figures=False)
    rh5opt.mpc(TINY, "mujoco", horizon=0.09, hold=0.05, plan=root / "plan", out=root / "mpc",
               figures=False, pd_baseline=False)
    run_study(grid_study(str(TINY), [Axis(("phases[1].height",), (0.01,))], {"solver.max_iter": 3}),
              root / "study", workers=1, progress=False, figure=False)
    files = {"summary.json": root / "plan" / "summary.json", "analysis.json": root / "plan" / "analysis.json",
             "sim.json": root / "sim" / "sim.json", "mpc.json": root / "mpc" / "mpc.json",
             "study.json": root / "study" / "study.json"}
    return {name: json.loads(path.read_text()) for name, path in files.items()}


def test_the_output_reference_lists_every_key_of_every_output_file(outputs) -> None:
    documented = _documented_keys((REPO / "docs" / "reference" / "outputs.md").read_text())
    assert set(documented) == set(outputs)
    for name, data in outputs.items():
        undocumented = sorted(set(data) - documented[name])
        assert not undocumented, f"docs/reference/outputs.md does not list {name}'s keys {undocumented}"
    record = outputs["study.json"]["records"][0]
    page = (REPO / "docs" / "reference" / "outputs.md").read_text()
    listed = page[page.index("Each record:"):]
    assert not [k for k in record if f"`{k}`" not in listed], sorted(record)
