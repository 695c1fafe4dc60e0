"""Fault injection from outside: ``lmpcil train``, ``lap``, ``evaluate`` and ``demos generate``
interrupted at random moments (SIGINT and SIGKILL from the test), and two commands racing on
one ``--out``.

After every interrupt the target is either absent or complete and valid (its manifest checks,
a reader accepts it), never something in between; after SIGINT nothing is left behind at all
(the partial output is removed); after SIGKILL only a hidden ``.NAME.partial-*`` directory or
``.NAME.*.tmp`` file may remain, which no reader takes for an output.

The moments are drawn from a seeded generator over the length of a complete run of the same
command (measured first): half anywhere in it (the imports, the computation, the writing),
half in its last quarter, where the files are written.
``LMPCIL_FAULT_TRIALS`` sets the interrupts per command (default 4: two of each signal);
``LMPCIL_FAULT_REPORT=FILE`` appends the outcomes as JSON lines.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lmpcil import _io
from lmpcil.errors import IncompleteOutputError
from lmpcil.human import SHIPPED_DEMOS

TRIALS = int(os.environ.get("LMPCIL_FAULT_TRIALS", "4"))

pytestmark = pytest.mark.integration


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "lmpcil.cli", *args]


def _command(name: str, out: Path, run: Path | None = None) -> list[str]:
    if name == "lap":
        return _cmd("lap", "--out", str(out), "--laps", "0.05", "--no-progress")
    if name == "demos":
        return _cmd(
            "demos", "generate", "--out", str(out), "--datasets", "D1", "--laps", "1",
            "--plant", "nonlinear", "--no-progress",
        )  # fmt: skip
    if name == "train":
        return _cmd(
            "train", "--experiment", "bc", "--quick", "--epochs", "1", "--laps", "1",
            "--val-laps", "9", "--data", str(SHIPPED_DEMOS / "D1"), "--out", str(out),
            "--no-progress",
        )  # fmt: skip
    assert name == "evaluate" and run is not None
    return _cmd("evaluate", "--run", str(run), "--laps", "10", "--out", str(out))


def _target(name: str, out: Path) -> Path:
    return out / "D1" if name == "demos" else out


def _check(name: str, out: Path) -> str:
    """'absent' or 'complete'; fails the test on anything in between."""
    target = _target(name, out)
    if name == "demos":
        png = out / "D1.png"
        if png.exists():
            raw = png.read_bytes()
            assert raw[:8] == b"\x89PNG\r\n\x1a\n" and raw[-8:-4] == b"IEND", "truncated PNG"
            assert target.exists(), "the plot without its dataset"
    if not target.exists():
        return "absent"
    if name == "evaluate":
        data = json.loads(target.read_text())  # a whole JSON file or nothing
        assert "human" in data and "run" in data
        return "complete"
    kind = {"lap": "lap", "train": "train", "demos": "demos generate"}[name]
    _io.verify_manifest(target, kind=kind)
    if name == "demos":
        from lmpcil.human import load_dataset

        assert len(load_dataset(target).laps) == 1
    if name == "train":
        from lmpcil.road import load_track
        from lmpcil.studies.runs import load_run

        load_run(target, load_track())
    return "complete"


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def _report(record: dict) -> None:
    path = os.environ.get("LMPCIL_FAULT_REPORT")
    if path:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(record) + "\n")


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> tuple[Path, float]:
    """One complete `lmpcil train` run (the one `evaluate` reads) and its wall time."""
    out = tmp_path_factory.mktemp("base") / "run"
    t0 = time.perf_counter()
    proc = subprocess.run(_command("train", out), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, time.perf_counter() - t0


@pytest.mark.parametrize("name", ["lap", "demos", "train", "evaluate"])
def test_interrupted_commands_leave_complete_output_or_none(name, tmp_path, trained_run):
    run, train_s = trained_run
    rng = np.random.default_rng(["lap", "demos", "train", "evaluate"].index(name) + 23)
    # the length of a complete run of this command
    if name == "train":
        full_s = train_s
    else:
        base = tmp_path / "base" / ("e.json" if name == "evaluate" else "out")
        t0 = time.perf_counter()
        proc = subprocess.run(
            _command(name, base, run), capture_output=True, text=True, timeout=600
        )
        full_s = time.perf_counter() - t0
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert _check(name, base) == "complete"
    outcomes = []
    for k in range(TRIALS):
        sig = signal.SIGINT if k % 2 == 0 else signal.SIGKILL
        # half the moments anywhere in the run, half in its last quarter (the writing)
        lo, hi = (0.15, 1.0) if k % 4 < 2 else (0.75, 1.05)
        at = float(rng.uniform(lo, hi)) * full_s
        parent = tmp_path / f"t{k}"
        parent.mkdir()
        out = parent / ("e.json" if name == "evaluate" else "out")
        proc = subprocess.Popen(
            _command(name, out, run), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        time.sleep(at)
        finished_first = proc.poll() is not None
        if not finished_first:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=600)
        state = _check(name, out)
        where = out if name == "demos" else out.parent  # where the partial outputs are built
        left = _leftovers(where) if where.exists() else []
        if sig == signal.SIGINT or finished_first:
            assert left == [], f"SIGINT at {at:.2f} s left {left}"
        else:
            assert all(".partial-" in n or n.endswith(".tmp") for n in left), left
            for n in left:  # a reader never takes a partial directory for an output
                p = where / n
                if p.is_dir() and not (p / "manifest.json").exists():
                    with pytest.raises(IncompleteOutputError):
                        _io.verify_manifest(p)
        if state == "absent" and not finished_first:
            assert proc.returncode != 0
        record = {
            "command": name,
            "signal": "none (finished first)" if finished_first else sig.name,
            "at_s": round(at, 3),
            "full_s": round(full_s, 3),
            "returncode": proc.returncode,
            "target": state,
            "leftovers": left,
        }
        outcomes.append(record)
        _report(record)
        if sig == signal.SIGINT and not finished_first and proc.returncode == 130:
            assert b"interrupted" in err
    assert len(outcomes) == TRIALS


def test_two_laps_racing_on_one_out(tmp_path):
    """Two `lmpcil lap` on one --out at once: one writes it, the other says so (exit 2), and
    the target is one whole run, never a mix of both."""
    out = tmp_path / "lap"
    procs = [
        subprocess.Popen(
            _command("lap", out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    res = [p.communicate(timeout=600) + (p.returncode,) for p in procs]
    codes = sorted(r[2] for r in res)
    assert codes == [0, 2], res
    loser = next(r for r in res if r[2] == 2)
    assert "already exists" in loser[1] or "another process" in loser[1]
    assert sum("wrote" in r[0] for r in res) == 1
    assert _check("lap", out) == "complete"
