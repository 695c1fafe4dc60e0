"""The markdown tables and numbers of every report (the reproduction's, the QP-vs-NLP study's,
the benchmark's and the sweep's): one number format, one table layout.

>>> header("metric", "BC")
['| metric | BC |', '|---|---|']
>>> row("imitation_sq", fmt(1.23456), fmt({"mean": 1.5, "sd": 0.25}))
'| imitation_sq | 1.235 | 1.5 +- 0.25 |'
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any


def fmt(value: Any, digits: int = 4, sci: bool = False) -> str:
    """``value`` as a table cell.

    ``None`` and non-finite floats are ``"-"``; a ``{"mean", "sd"}`` mapping is
    ``"mean +- sd"`` (the sd to 2 digits); a float has ``digits`` significant digits, in
    scientific notation with ``digits - 2`` decimals when ``sci`` and ``|value|`` is below
    1e-3 or from 1e4 on; anything else is ``str(value)``.
    """
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, Mapping) and "mean" in value:
        return f"{fmt(value['mean'], digits)} +- {fmt(value.get('sd'), 2)}"
    if isinstance(value, float):
        if sci and value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e4):
            return f"{value:.{max(digits - 2, 0)}e}"
        return f"{value:.{digits}g}"
    return str(value)


def row(*cells: Any) -> str:
    """One table row (cells as given, strings or anything ``str`` accepts)."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def header(*columns: Any) -> list[str]:
    """The header row and the separator of a table with these columns."""
    return [row(*columns), "|---" * len(columns) + "|"]


__all__ = ["fmt", "header", "row"]
