"""Sweeps: a small grid in process, a failing point, resume after an interruption, Ray.

The in-process tests never import Ray. The tests marked ``ray`` start a local Ray instance
(two worker processes) and are skipped where Ray is not installed.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.studies.sweep import (
    CONDITION_METRICS,
    LEARNED_METRICS,
    ROW_METRICS,
    grid_points,
    load_config,
    run_sweep,
)

TINY = """
[sweep]
experiment = "d1-static"
quick = true
val_laps = "9"
test_laps = "10"
metric = "imitation_sq"

[settings]
epochs = 1
max_batches_per_epoch = 1
val_windows = 2

[grid]
{grid}
"""


def _config(tmp_path: Path, grid: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(TINY.format(grid=grid))
    return path


def test_config_errors(tmp_path):
    with pytest.raises(InvalidInputError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(InvalidInputError, match="unknown field"):
        load_config(_config(tmp_path, "learning_rate = [0.1]"))
    with pytest.raises(InvalidInputError, match="non-empty list"):
        load_config(_config(tmp_path, "lr = 0.1"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid\nlr = [")
    with pytest.raises(InvalidInputError, match="not valid TOML"):
        load_config(bad)
    cfg = load_config(_config(tmp_path, 'lr = [0.1, 0.3]\nlaps = ["1-2", "3-4"]'))
    names = [p["name"] for p in grid_points(cfg)]
    assert len(names) == 4 and len(set(names)) == 4 and names[0].startswith("000_lr=0.1")


def test_sweep_in_process_with_a_failing_point(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # in process: Ray is never imported
    cfg = _config(tmp_path, 'laps = ["1-2", "11-12"]')
    out = tmp_path / "out"
    res = run_sweep(cfg, out, progress=False)
    ok, bad = res["rows"]
    assert ok["status"] == "ok" and bad["status"].startswith("failed: InvalidInputError")
    assert "no lap(s) [11, 12]" in bad["status"] and bad["metrics"] is None
    run = out / "runs" / ok["point"]
    for name in ("config.json", "checkpoint.pt", "metrics.json", "loss.png", "lap.png", "row.json"):
        assert (run / name).is_file(), name
    assert not (out / "runs" / bad["point"]).exists()
    saved = json.loads((out / "results.json").read_text())
    assert [r["status"] for r in saved["rows"]] == [ok["status"], bad["status"]]
    assert ok["metrics"]["imitation_sq"] > 0 and ok["seconds"] > 0
    # the metrics load_config lets REPORT.md plot
    assert set(ok["metrics"]) == set(ROW_METRICS) | set(LEARNED_METRICS["d1-static"])
    report = (out / "REPORT.md").read_text()
    assert "1 ok, 1 failed" in report and (out / "sweep.png").is_file()
    with pytest.raises(InvalidInputError, match="--resume"):
        run_sweep(cfg, out, progress=False)
    with pytest.raises(InvalidInputError, match="lmpcil\\[sweep\\]"):  # a cluster needs Ray
        run_sweep(cfg, tmp_path / "other", address="127.0.0.1:6379", progress=False)


@pytest.fixture(scope="module")
def whole_sweep(tmp_path_factory) -> tuple[Path, dict]:
    """A three-point sweep, run once in process without interruption (its config, its
    result): what the resumed sweep and the sweep on Ray must both give."""
    tmp = tmp_path_factory.mktemp("sweep")
    cfg = _config(tmp, "lr = [0.05, 0.1, 0.2]")
    return cfg, run_sweep(cfg, tmp / "whole", progress=False)


@pytest.mark.integration  # kills a running `lmpcil sweep` process: fault injection
def test_interrupted_sweep_resumes_to_the_same_table(tmp_path, whole_sweep):
    cfg, whole = whole_sweep
    out = tmp_path / "cut"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lmpcil.cli",
            "sweep",
            "--config",
            str(cfg),
            "--out",
            str(out),
            "--no-progress",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not list((out / "runs").glob("[!.]*/row.json")):
            time.sleep(0.2)
    finally:
        proc.kill()
        proc.wait()
    done = list((out / "runs").glob("[!.]*/row.json"))
    assert 1 <= len(done) < 3, "the sweep should have been cut after its first point"
    first = json.loads(done[0].read_text())
    resumed = run_sweep(cfg, out, resume=True, progress=False)
    assert [r["metrics"] for r in resumed["rows"]] == [r["metrics"] for r in whole["rows"]]
    assert [r["status"] for r in resumed["rows"]] == ["ok"] * 3
    kept = next(r for r in resumed["rows"] if r["point"] == first["point"])
    assert kept["seconds"] == first["seconds"]  # not rerun


def test_ray_failure_falls_back_in_process(tmp_path, monkeypatch, capsys):
    import lmpcil.studies.parallel as par

    def broken(workers, address):
        raise RuntimeError("raylet did not start")

    monkeypatch.setattr(par, "ray_session", broken)
    monkeypatch.setattr(par, "ray_available", lambda: True)  # Ray installed, but broken
    res = run_sweep(_config(tmp_path, "lr = [0.1]"), tmp_path / "o", workers=2, progress=False)
    assert res["backend"] == "in-process (Ray failed to start)"
    assert res["rows"][0]["status"] == "ok"
    assert "Ray did not start" in capsys.readouterr().out


@pytest.mark.integration
@pytest.mark.ray
def test_sweep_on_local_ray_equals_in_process(tmp_path, whole_sweep):
    pytest.importorskip("ray")
    cfg, local = whole_sweep  # the same grid in process, shared with the resume test
    on_ray = run_sweep(cfg, tmp_path / "b", workers=2, progress=False)
    assert on_ray["backend"].startswith("ray")
    assert [r["metrics"] for r in on_ray["rows"]] == [r["metrics"] for r in local["rows"]]


def _twice(x):
    if x < 0:
        raise ValueError("negative")
    return 2 * x


def test_executor_in_process(monkeypatch):
    from lmpcil.studies.parallel import Executor, TaskFailure, default_workers

    monkeypatch.setitem(sys.modules, "ray", None)
    assert default_workers() == (os.cpu_count() or 1)  # no Ray: local worker processes
    seen = []
    with Executor(1) as ex:
        out = ex.map(
            [(_twice, (1,), {}), (_twice, (-1,), {}), (_twice, (3,), {})],
            capture=True,
            on_result=lambda i, r: seen.append(i),
        )
        assert out[0] == 2 and out[2] == 6 and isinstance(out[1], TaskFailure)
        assert "negative" in out[1].error and seen == [0, 1, 2]
        with pytest.raises(ValueError, match="negative"):
            ex.map([(_twice, (-1,), {})])
    with pytest.raises(InvalidInputError, match="workers"):
        Executor(0)
    with pytest.raises(InvalidInputError, match="lmpcil\\[sweep\\]"):
        Executor(2, address="127.0.0.1:6379")  # a cluster needs Ray
    # more workers without Ray: a pool of local processes, the same answers and failures
    with Executor(2) as ex:
        assert ex.backend == "processes (local, 2)"
        seen = []
        out = ex.map(
            [(math.sqrt, (4.0,), {}), (math.sqrt, (-1.0,), {}), (math.factorial, (5,), {})],
            capture=True,
            on_result=lambda i, r: seen.append(i),
        )
        assert out[0] == 2.0 and out[2] == 120 and isinstance(out[1], TaskFailure)
        assert "math domain error" in out[1].error and sorted(seen) == [0, 1, 2]
        with pytest.raises(ValueError, match="math domain"):
            ex.map([(math.sqrt, (-1.0,), {})])


def test_sweep_grids_over_conditions(tmp_path, monkeypatch):
    """A grid over named conditions: each point is evaluated under its own."""
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(InvalidInputError, match='eval_plant = "commonroad"'):
        load_config(_config(tmp_path, 'condition = ["low-friction"]'))
    with pytest.raises(InvalidInputError, match="unknown condition 'icy'"):
        load_config(_config(tmp_path, 'condition = ["icy"]'))
    cfg = _config(tmp_path, 'condition = ["nominal", "narrow-lane"]')
    res = run_sweep(cfg, tmp_path / "out", progress=False)
    nominal, narrow = res["rows"]
    assert nominal["status"] == narrow["status"] == "ok"
    assert nominal["settings"] == {"condition": "nominal"}
    for row in (nominal, narrow):
        assert {"max_deviation_m", "infeasible", "start_outside_lane"} <= set(row["metrics"])
        assert set(row["metrics"]) == set(ROW_METRICS) | set(CONDITION_METRICS)
    # the same trained policy (same seed) under another lane: the windows start the same
    assert narrow["metrics"]["val_loss"] == nominal["metrics"]["val_loss"]
    saved = json.loads((tmp_path / "out" / "runs" / narrow["point"] / "config.json").read_text())
    assert saved["experiment"] == "d1-static"


def test_resume_takes_only_complete_points(tmp_path):
    """A point counts as done only when its run directory is complete (the manifest checks
    and lists row.json); a bare row.json (an interrupted or hand-made point) runs again."""
    from lmpcil import _io
    from lmpcil.studies.sweep import _complete_row

    runs = tmp_path / "runs"
    (runs / "p0").mkdir(parents=True)
    _io.write_json(runs / "p0" / "row.json", {"point": "p0"})
    assert _complete_row(runs, {"name": "p0"}) is None
    with _io.output_dir(runs / "p1", "train") as tmp:
        _io.write_json(tmp / "row.json", {"point": "p1"})
    assert _complete_row(runs, {"name": "p1"}) == {"point": "p1"}
    _io.write_json(runs / "p1" / "row.json", {"point": "edited"})
    assert _complete_row(runs, {"name": "p1"}) is None  # changed since it was written
