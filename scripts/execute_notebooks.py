"""Execute the notebooks at their quick sizes and save them with their outputs (plots included),
so that they show the method working on GitHub and in the docs.

Run after the generators (scripts/make_*notebook*.py):  python scripts/execute_notebooks.py
[NAME ...]. The test suite executes each again at a small size, in memory.
"""

import os
import sys
import time
from pathlib import Path

import nbclient
import nbformat

ROOT = Path(__file__).resolve().parents[1]


def main(names: list[str]) -> None:
    os.environ.pop("LMPCIL_NOTEBOOK_SMALL", None)
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    paths = sorted((ROOT / "notebooks").glob("*.ipynb"))
    if names:
        paths = [p for p in paths if p.name in names or p.stem in names]
    for path in paths:
        t0 = time.perf_counter()
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                cell.outputs, cell.execution_count = [], None
        client = nbclient.NotebookClient(
            nb,
            timeout=1800,
            kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}},
        )
        client.execute()
        nbformat.write(nb, path)
        print(f"executed {path.name} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
