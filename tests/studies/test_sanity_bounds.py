"""Sanity bounds and honest exits: settings out of range, lap texts, overlapping training and
validation laps, sweeps that fail everywhere or are too large. Each case ends in an error that
names the option and the value, or in a result that says what happened. All fast (seconds):
nothing here trains a policy."""

from __future__ import annotations

import math
import re
import sys
import tracemalloc
from dataclasses import replace
from pathlib import Path

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.studies import sweep as sweep_mod
from lmpcil.studies.settings import (
    MAX_LAPS,
    ExperimentSettings,
    check_laps,
    parse_laps,
    select_laps,
)
from lmpcil.studies.sweep import MAX_POINTS, WARN_POINTS, load_config, run_sweep


# ------------------------------------------------------------------------------ settings
@pytest.mark.parametrize("epochs", [0, -3, 1.5, True])
def test_epochs_below_one_or_not_an_integer_are_refused(epochs):
    msg = re.escape(f"epochs must be an integer >= 1, got {epochs!r}")
    with pytest.raises(InvalidInputError, match=msg):
        ExperimentSettings(epochs=epochs)
    with pytest.raises(InvalidInputError, match=msg):  # replace() checks too (CLI --epochs)
        replace(ExperimentSettings.quick(), epochs=epochs)


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("batch_size", 0, "batch_size must be an integer >= 1, got 0"),
        ("val_windows", 0, "val_windows must be an integer >= 1, got 0"),
        ("bc_epochs", 0, "bc_epochs must be an integer >= 1, got 0"),
        ("sl_epochs", -1, "sl_epochs must be an integer >= 0, got -1"),
        ("seed", -1, "seed must be an integer >= 0, got -1"),
        ("seed", 1.0, "seed must be an integer >= 0, got 1.0"),
        ("max_batches_per_epoch", 0, "max_batches_per_epoch must be None or an integer >= 1"),
        ("lr", 0.0, "lr must be a finite number > 0, got 0.0"),
        ("lr", math.nan, "lr must be a finite number > 0, got nan"),
        ("lr_mlp", math.inf, "lr_mlp must be a finite number > 0, got inf"),
        ("lr_bc", -1e-3, "lr_bc must be a finite number > 0, got -0.001"),
        ("lr", "0.1", "lr must be a finite number > 0, got '0.1'"),
        ("lr_decay", 1.5, "lr_decay must be a finite number > 0 and <= 1, got 1.5"),
        ("lr_decay", 0.0, "lr_decay must be a finite number > 0 and <= 1, got 0.0"),
        ("window_s", 0.0, "window_s must be a finite number > 0, got 0.0"),
        ("stride_s", -5.0, "stride_s must be a finite number > 0, got -5.0"),
        ("t_start_s", -1.0, "t_start_s must be a finite number >= 0, got -1.0"),
        ("t_start_s", 10.0, "t_start_s must be smaller than window_s"),
        ("eval_laps", 1, "eval_laps must be True or False, got 1"),
        ("gradient", "adjoint", "gradient must be one of ('plant', 'model'), got 'adjoint'"),
    ],
)
def test_other_settings_out_of_range_are_refused(field, value, expected):
    with pytest.raises(InvalidInputError, match=re.escape(expected)):
        ExperimentSettings(**{field: value})


def test_default_and_quick_settings_validate():
    for s in (ExperimentSettings(), ExperimentSettings.quick()):
        assert s.epochs >= 1
        assert replace(s, lr=1, window_s=2, t_start_s=0) is not None  # ints for reals are fine
        assert replace(s, max_batches_per_epoch=None, sl_epochs=0).sl_epochs == 0


# ------------------------------------------------------------------------------ lap texts
@pytest.mark.parametrize(
    ("text", "laps"),
    [("9", [9]), ("1-2", [1, 2]), ("9,10", [9, 10]), (" 1 - 3 , 5", [1, 2, 3, 5]), (7, [7])],
)
def test_lap_texts_that_read(text, laps):
    assert parse_laps(text) == laps


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("a-b", "laps 'a-b': cannot read 'a-b'; expected lap numbers from 1"),
        ("3-1", "laps '3-1': the range '3-1' ends before it starts"),
        ("0", "laps '0': lap 0 does not exist, laps are numbered from 1"),
        ("-2", "laps '-2': cannot read '-2'"),
        ("", "laps '': cannot read ''"),
        ("1,,2", "laps '1,,2': cannot read ''"),
        ("1.5", "laps '1.5': cannot read '1.5'"),
        ("1-3,2", "laps '1-3,2' name lap(s) [2] more than once"),
    ],
)
def test_malformed_lap_texts_are_refused(text, expected):
    with pytest.raises(InvalidInputError, match=re.escape(expected)):
        parse_laps(text)


def test_a_huge_lap_range_is_refused_before_it_is_expanded():
    tracemalloc.start()  # expanding the range would allocate gigabytes
    with pytest.raises(InvalidInputError, match=r"'1-200000000' name 200000000 or more laps"):
        parse_laps("1-200000000")
    with pytest.raises(InvalidInputError, match=f"more than MAX_LAPS = {MAX_LAPS}"):
        parse_laps(f"1-{MAX_LAPS},{MAX_LAPS + 1}")  # the count is of all parts together
    with pytest.raises(InvalidInputError, match="cannot read"):
        parse_laps("1-" + "9" * 5000)  # more digits than int() reads
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 10_000_000
    assert len(parse_laps(f"1-{MAX_LAPS}")) == MAX_LAPS


@pytest.fixture(scope="module")
def d1():
    from lmpcil.human import SHIPPED_DEMOS, dataset_dir, load_dataset

    return load_dataset(dataset_dir(SHIPPED_DEMOS, "d1-static"))


def test_overlapping_train_and_validation_laps_are_refused(d1):
    msg = re.escape("lap(s) [9] of dataset D1 are both training laps [8, 9] and validation laps")
    with pytest.raises(InvalidInputError, match=msg):
        check_laps([8, 9], [9], dataset=d1)
    check_laps([8, 9], [9], allow_overlap=True, dataset=d1)
    check_laps([1, 2], [9], dataset=d1)
    with pytest.raises(InvalidInputError, match=re.escape("dataset D1 has no lap(s) [11]")):
        check_laps([11], [9], dataset=d1)
    assert [lap.number for lap in select_laps(d1, [9, 10])] == [9, 10]


def test_train_experiment_refuses_overlap_unless_allowed(d1, monkeypatch):
    from lmpcil.road import paper_track
    from lmpcil.studies import training

    settings, track = ExperimentSettings.quick(), paper_track()
    with pytest.raises(InvalidInputError, match=r"lap\(s\) \[9\] of dataset D1 are both"):
        training.train_experiment("d1-static", d1, [9], [9], settings, track, progress=False)

    class Reached(Exception):
        pass

    def stop(*args, **kwargs):
        raise Reached  # past the lap checks: training would start here

    monkeypatch.setattr(training, "_windows", stop)
    with pytest.raises(Reached):
        training.train_experiment(
            "d1-static", d1, [9], [9], settings, track, progress=False, allow_overlap=True
        )
    with pytest.raises(InvalidInputError, match="settings must be an ExperimentSettings"):
        training.train_experiment("d1-static", d1, [1], [9], {"epochs": 0}, track)


# ------------------------------------------------------------------------------ sweeps
TINY = """
[sweep]
experiment = "d1-static"
quick = true
val_laps = "9"
test_laps = "10"
{sweep}

[settings]
epochs = 1
max_batches_per_epoch = 1
val_windows = 2

[grid]
{grid}
"""


def _config(tmp_path: Path, grid: str, sweep: str = "") -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(TINY.format(grid=grid, sweep=sweep))
    return path


def test_a_sweep_whose_every_point_fails_says_so(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    out = tmp_path / "out"
    res = run_sweep(_config(tmp_path, 'laps = ["11-12", "13"]'), out, progress=False)
    assert res["all_failed"] is True and res["failed"] == 2 and res["ok"] == 0
    assert all(r["status"].startswith("failed: InvalidInputError") for r in res["rows"])
    assert "Every point failed" in (out / "REPORT.md").read_text()


def _stub_point(config, point, runs_dir):
    return {
        "index": point["index"],
        "point": point["name"],
        "settings": point["values"],
        "metrics": {"imitation_sq": 1.0, "val_loss": 1.0},
        "seconds": 0.0,
        "status": "ok",
    }


def test_a_large_grid_warns_before_it_starts(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    monkeypatch.setattr(sweep_mod, "run_point", _stub_point)  # no training
    n = WARN_POINTS + 1
    cfg = _config(tmp_path, f"seed = {list(range(n))}")
    with pytest.warns(UserWarning, match=f"{n} points .*more than WARN_POINTS = {WARN_POINTS}"):
        res = run_sweep(cfg, tmp_path / "out", progress=False)
    assert res["ok"] == n and res["failed"] == 0 and res["all_failed"] is False


def test_a_grid_over_the_cap_is_refused_unless_max_points_allows_it(tmp_path):
    grid = f"seed = {list(range(100))}\nlr = {[0.01 * (i + 1) for i in range(51)]}"
    with pytest.raises(
        InvalidInputError, match=f"the grid has 5100 points .*more than max_points = {MAX_POINTS}"
    ):
        load_config(_config(tmp_path, grid))
    cfg = load_config(_config(tmp_path, grid, sweep="max_points = 6000"))
    assert sweep_mod.grid_size(cfg) == 5100
    with pytest.raises(InvalidInputError, match="the grid has 3 points .*max_points = 2"):
        load_config(_config(tmp_path, "seed = [0, 1, 2]", sweep="max_points = 2"))
    for bad in ("0", "true", "2.5"):
        with pytest.raises(InvalidInputError, match="max_points must be an integer >= 1, got"):
            load_config(_config(tmp_path, "seed = [0]", sweep=f"max_points = {bad}"))


def test_sweep_configs_are_checked_before_any_point_runs(tmp_path):
    with pytest.raises(InvalidInputError, match=r"\[grid\] laps '9': lap\(s\) \[9\] are both"):
        load_config(_config(tmp_path, 'laps = ["1-2", "9"]'))
    cfg = load_config(_config(tmp_path, 'laps = ["9"]', sweep="allow_overlap = true"))
    assert cfg["sweep"]["allow_overlap"] is True
    with pytest.raises(InvalidInputError, match=r"\[grid\] laps: laps '1-200000000' name"):
        load_config(_config(tmp_path, 'laps = ["1-200000000"]'))
    bad_val = _config(tmp_path, "seed = [0]")
    bad_val.write_text(bad_val.read_text().replace('val_laps = "9"', 'val_laps = "a-b"'))
    with pytest.raises(InvalidInputError, match=r"\[sweep\] val_laps: laps 'a-b': cannot read"):
        load_config(bad_val)
    with pytest.raises(
        InvalidInputError,
        match=r"grid point batch_size=0 are invalid: batch_size must be an integer >= 1",
    ):
        load_config(_config(tmp_path, "batch_size = [0, 1]"))
    with pytest.raises(InvalidInputError, match=r"in both \[settings\] and \[grid\]"):
        load_config(_config(tmp_path, "val_windows = [1, 2]"))
