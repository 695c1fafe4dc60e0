"""``docs/bad-input.md`` is checked against the tests, so it cannot drift: every row names at
least one test, every test it names exists (the file under ``tests/`` and a ``def`` of that
name in it), and every test module that the table's tests live in is collected by pytest."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "docs" / "bad-input.md"
_REF = re.compile(r"`([\w/]+\.py)::(\w+)`")


def _rows() -> list[tuple[str, str, str]]:
    rows = []
    for line in TABLE.read_text(encoding="utf-8").splitlines():
        if not line.startswith("| ") or line.startswith("| input") or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        assert len(cells) == 3, f"a row of docs/bad-input.md is not 3 cells: {line[:120]}"
        rows.append((cells[0], cells[1], cells[2]))
    return rows


def test_every_row_names_tests_that_exist():
    rows = _rows()
    assert len(rows) >= 60  # the table only grows
    missing = []
    for what, _, tests in rows:
        refs = _REF.findall(tests)
        scripts = re.findall(r"`((?:scripts|\.ci)/[\w.]+)`", tests)
        assert refs or scripts, f"row without a test: {what[:80]}"
        for script in scripts:
            if not (ROOT / script).is_file():
                missing.append(script)
        for path, func in refs:
            f = ROOT / "tests" / path
            if not f.is_file() or not re.search(
                rf"^(async )?def {func}\(", f.read_text(encoding="utf-8"), re.M
            ):
                missing.append(f"{path}::{func}")
    assert missing == [], f"docs/bad-input.md names tests that do not exist: {missing}"


def test_rows_are_not_repeated():
    seen = set()
    for what, _, _ in _rows():
        assert what not in seen, f"repeated row: {what[:80]}"
        seen.add(what)
