"""The shipped demonstrations with every lap cut to its first seconds, for tests that run whole
jobs (``reproduce``) at tiny sizes: the same files, the same numbers, fewer rows.

A cut lap still passes every check of :func:`lmpcil.human.load_dataset` (``s`` stays on the
track; the kinematics of the columns are those of the full lap's first rows); what a job does
per lap (its figures' laps, the likeness windows, the training windows) shrinks with it.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from lmpcil.human import SHIPPED_DEMOS
from lmpcil.paper import DT


def short_demos(root: Path, seconds: float = 40.0, datasets=("D1", "D2")) -> Path:
    """Copies of the shipped ``datasets`` under ``root`` (returned), each lap its first
    ``seconds`` (``seconds / DT + 1`` samples) byte for byte."""
    rows = round(seconds / DT) + 1
    for name in datasets:
        src, dst = SHIPPED_DEMOS / name, root / name
        dst.mkdir(parents=True)
        shutil.copy(src / "meta.json", dst / "meta.json")
        for lap in sorted(src.glob("lap*.csv")):
            lines = lap.read_text().splitlines(keepends=True)
            assert len(lines) > rows + 1, f"{lap} is shorter than {seconds} s"
            (dst / lap.name).write_text("".join(lines[: rows + 1]))  # the header and `rows`
    return root
