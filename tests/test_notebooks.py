"""The notebooks under notebooks/ run from top to bottom, each in a fresh kernel.

With nbclient and ipykernel installed (the ``[test]`` extra) each notebook runs in its own
Jupyter kernel, as a user runs it; without them its code cells are executed in order in a
fresh namespace (the skip-free fallback, said in the test's output). Each notebook ends with
a cell of assertions on what it computed. They are committed without outputs (checked
here), run in a temporary folder (their files land there) and use small problems whose
knot structures the rest of the suite compiles anyway (W2's and J2's).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
#: Seconds a cell may take before nbclient gives up (a cold compile of the knots included).
CELL_TIMEOUT = 900


def _have_kernel() -> bool:
    try:
        import ipykernel  # noqa: F401
        import nbclient  # noqa: F401
        import nbformat  # noqa: F401
    except ImportError:
        return False
    return True


def test_notebooks_are_committed_without_outputs() -> None:
    assert len(NOTEBOOKS) >= 5, [p.name for p in NOTEBOOKS]
    for path in NOTEBOOKS:
        for i, cell in enumerate(json.loads(path.read_text())["cells"]):
            if cell["cell_type"] == "code":
                assert cell["outputs"] == [] and cell["execution_count"] is None, f"{path.name} cell {i}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    if _have_kernel():
        import nbformat
        from nbclient import NotebookClient

        notebook = nbformat.read(path, as_version=4)
        NotebookClient(notebook, timeout=CELL_TIMEOUT, kernel_name="python3",
                       resources={"metadata": {"path": str(tmp_path)}}).execute()
        errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs
                  if o.get("output_type") == "error"]
        assert not errors, errors
        for cell in notebook.cells:  # an animation ending a cell is shown inline, embedded
            if cell.cell_type == "code" and ".animate(" in cell.source.splitlines()[-1]:
                html = [o["data"].get("text/html", "") for o in cell.outputs if "data" in o]
                assert any("base64," in h and ("<img" in h or "<video" in h) for h in html), cell.outputs
        return
    warnings.warn("nbclient/ipykernel not installed: the notebook's code cells run in one namespace")
    import matplotlib

    matplotlib.use("Agg")
    namespace: dict = {"__name__": "__main__"}
    for i, cell in enumerate(json.loads(path.read_text())["cells"]):
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), f"{path.name}[cell {i}]", "exec"), namespace)
