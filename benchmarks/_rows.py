"""What the before/after benchmark scripts share: the commit of the checkout whose package
ran, and appending a row to a JSON list (``benchmarks/layer_before_after.py``,
``first_call.py``, ``peers_interleaved.py``)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path


def checkout_commit(package_file) -> str:
    """The short commit of the git checkout holding ``package_file`` (``lmpcil.__file__``:
    with ``PYTHONPATH`` at another checkout, that one's)."""
    where = Path(package_file).resolve().parent
    out = subprocess.run(
        ["git", "-C", str(where), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return out.stdout.strip()


def append_row(path, row: dict) -> None:
    """Add ``row`` to the JSON list in ``path`` (created if absent) and print it."""
    path = Path(path)
    rows = json.loads(path.read_text(encoding="utf-8")) if path.exists() else []
    path.write_text(json.dumps([*rows, row], indent=1) + "\n", encoding="utf-8")
    print(json.dumps(row))
