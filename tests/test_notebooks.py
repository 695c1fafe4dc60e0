"""The example notebooks: plain-text sources (jupytext percent files, ``notebooks/NN_name.py``,
the only copy; no ``.ipynb`` is committed), linted, and executed top to bottom (at a small size)
against the installed package. The docs build executes and renders the same files."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))


def _read(path: Path):
    jupytext = pytest.importorskip("jupytext", reason="notebooks extra not installed")
    return jupytext.read(path, fmt="py:percent")


def test_notebooks_exist():
    assert len(NOTEBOOKS) >= 4


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_reads_as_cells(path):
    """Each file is a percent-format notebook: a markdown title cell, then code and markdown."""
    nb = _read(path)
    kinds = [c.cell_type for c in nb.cells]
    assert kinds[0] == "markdown" and nb.cells[0].source.startswith("# "), path.name
    assert kinds.count("code") >= 2 and kinds.count("markdown") >= 1, kinds
    assert all(c.source.strip() for c in nb.cells), "an empty cell"


def test_every_notebook_opens_with_the_same_set_up_cell():
    """One set-up convention: the first code cell (inline figures, one thread, the small-size
    switch of the tests) is the same in every notebook."""
    first = {
        p.name: next(c for c in _read(p).cells if c.cell_type == "code").source for p in NOTEBOOKS
    }
    reference = first[NOTEBOOKS[0].name]
    assert reference.startswith("%matplotlib inline\n") and "SMALL = " in reference
    assert {n: s for n, s in first.items() if s != reference} == {}


def test_notebooks_are_linted():
    """ruff checks and formats the notebooks' code as any other source (E402: a cell imports
    what it first needs)."""
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff not installed")
    files = [str(p) for p in NOTEBOOKS]
    config = ["--config", "lint.extend-per-file-ignores = {'notebooks/*.py' = ['E402']}"]
    check = subprocess.run(
        [ruff, "check", *config, *files], cwd=ROOT, capture_output=True, text=True
    )
    assert check.returncode == 0, check.stdout[-3000:]
    fmt = subprocess.run(
        [ruff, "format", "--check", *files], cwd=ROOT, capture_output=True, text=True
    )
    assert fmt.returncode == 0, fmt.stdout[-3000:]


@pytest.mark.integration
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_executes(path, monkeypatch):
    """Executed from its .py source at a small size, in memory (nothing is written), without
    errors, and with at least one figure."""
    nbclient = pytest.importorskip("nbclient", reason="notebooks extra not installed")
    monkeypatch.setenv("LMPCIL_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = _read(path)
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code)
    outputs = [o for c in code for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "a notebook shows a plot"
    assert os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"
