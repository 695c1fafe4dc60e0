"""The Ecosystem page's (docs/ecosystem.md) self-contained Python examples run as written: the
Gymnasium episode, the centreline fit and the Minari dataset's environment. The others need
what a test does not have (a stable-baselines3 install, a user's scenario file) or are run by
their own tests (the Minari round trip: tests/human/test_minari.py; a CommonRoad scenario read
and driven: tests/road/test_commonroad.py)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

PAGE = Path(__file__).resolve().parents[1] / "docs" / "ecosystem.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", PAGE.read_text(encoding="utf-8"), re.S)


def _block(marker: str) -> str:
    found = [b for b in _blocks() if marker in b]
    assert len(found) == 1, f"expected one example with {marker!r} on {PAGE.name}"
    return found[0]


@pytest.mark.parametrize(
    ("marker", "needs", "prints"),
    [
        ("run_episode(LaneKeepingEnv(", "gymnasium", None),
        ("Track.from_polyline(", None, (3.5, 4.0)),
        ("recover_environment(", "minari", None),
    ],
    ids=["gymnasium-episode", "centreline-fit", "minari-environment"],
)
def test_example_runs(marker, needs, prints, tmp_path):
    if needs:
        pytest.importorskip(needs)
    res = subprocess.run(
        [sys.executable, "-c", _block(marker)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    if prints:  # the fitted road's width range, and that it varies
        found = re.search(r"\(([\d.e+-]+), ([\d.e+-]+)\) True", res.stdout)
        assert found, res.stdout
        got = (float(found.group(1)), float(found.group(2)))
        assert got == pytest.approx(prints, abs=1e-3), res.stdout
