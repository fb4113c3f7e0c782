"""Write the executed copies of notebooks/*.ipynb that the documentation renders.

The notebooks under ``notebooks/`` are committed without outputs (tests/test_notebooks.py
checks it, and runs each in its own kernel). The site shows them with their outputs, the
animations included, so this script runs each once in a fresh Jupyter kernel, in a
temporary folder (the files a notebook writes land there), and writes the executed copy to
``docs/notebooks/<name>.ipynb`` atomically. The site build only renders these copies: it
never runs a notebook. tests/test_docs.py fails, naming the notebook, when a copy's cells
differ from its source, so a notebook edited without rerunning this script cannot ship
stale outputs::

    python docs/hooks/execute_notebooks.py               # all of them (rh5opt installed)
    python docs/hooks/execute_notebooks.py gait_design   # one
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ROOT / "notebooks"
COPIES = ROOT / "docs" / "notebooks"
#: Seconds a cell may take (a cold compile of the knots included), as tests/test_notebooks.py.
CELL_TIMEOUT = 900


def execute(source: Path, target: Path) -> None:
    """Run ``source`` top to bottom in a fresh kernel and write it, with outputs, to ``target``."""
    from rh5opt.util.atomic import write_text_atomic

    notebook = nbformat.read(source, as_version=4)
    with tempfile.TemporaryDirectory() as work:
        NotebookClient(notebook, timeout=CELL_TIMEOUT, kernel_name="python3",
                       resources={"metadata": {"path": work}}).execute()
    errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs
              if o.get("output_type") == "error"]
    if errors:
        raise RuntimeError(f"{source.name}: a cell raised {errors[0].get('ename')}: "
                           f"{errors[0].get('evalue')}")
    for cell in notebook.cells:  # wall-clock stamps would change every copy on every run
        cell.metadata.pop("execution", None)
    write_text_atomic(target, nbformat.writes(notebook))


def main(names: list[str]) -> int:
    sources = sorted(SOURCES.glob("*.ipynb"))
    known = {p.stem: p for p in sources}
    for name in names:
        if name not in known:
            print(f"unknown notebook {name!r}; known: {', '.join(known)}", file=sys.stderr)
            return 2
    COPIES.mkdir(parents=True, exist_ok=True)
    for source in ([known[n] for n in names] if names else sources):
        print(f"running {source.name} ...", flush=True)
        execute(source, COPIES / source.name)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
