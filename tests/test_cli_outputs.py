"""The command line's outputs: refused when they exist (before any work), replaced with
``--overwrite`` only once complete, and a run evaluated only on the data it was trained for
unless ``--other-data`` says otherwise (the report then names the difference)."""

from __future__ import annotations

import json

import pytest

from lmpcil import _io
from lmpcil.cli import main
from lmpcil.human import SHIPPED_DEMOS
from lmpcil.road import Segment, Track, load_track


@pytest.fixture(scope="module")
def run(bc_run):
    return bc_run  # the suite's one trained run (conftest)


def test_a_run_records_what_it_was_trained_for(run):
    m = _io.verify_manifest(run, kind="train", required=("config.json", "checkpoint.pt"))
    assert {"config.json", "checkpoint.pt", "metrics.json", "loss.png", "lap.png"} <= set(
        m["files"]
    )
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["lane_width_m"] == 4.5
    assert cfg["track"]["length_m"] == pytest.approx(load_track().length)
    assert len(cfg["track"]["curvature_samples"]) == 64


def test_train_refuses_an_existing_out_before_training(run, capsys):
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    rc = main(["train", "--experiment", "bc", "--quick", "--out", str(run), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "already exists" in err and str(run) in err and "--overwrite" in err
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before


def test_evaluate_refuses_an_existing_out_and_a_directory(run, tmp_path, capsys):
    out = tmp_path / "e.json"
    out.write_text("{}")
    rc = main(["evaluate", "--run", str(run), "--laps", "10", "--out", str(out)])
    assert rc == 2 and "already exists" in capsys.readouterr().err
    assert out.read_text() == "{}"
    evdir = tmp_path / "evdir"
    evdir.mkdir()
    rc = main(["evaluate", "--run", str(run), "--laps", "10", "--out", str(evdir), "--overwrite"])
    assert rc == 2 and "is a directory" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.json", "evdir"]  # no evdir.tmp


def test_evaluate_on_other_data_is_refused_or_named(run, tmp_path, capsys):
    out = tmp_path / "e.json"
    args = ["evaluate", "--run", str(run), "--laps", "10", "--data", str(SHIPPED_DEMOS / "D2")]
    rc = main([*args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "4.5 m lane" in err and "8 m lane" in err and "--other-data" in err
    assert not out.exists()
    rc = main([*args, "--out", str(out), "--other-data"])
    assert rc == 0
    data = json.loads(out.read_text())
    assert len(data["other_data"]) == 1 and "8 m lane" in data["other_data"][0]


def test_evaluate_on_a_mirrored_track_is_refused(run, tmp_path, capsys):
    paper = load_track()
    mirror = Track(
        [Segment(s.kind, s.length, -s.kappa_start, -s.kappa_end) for s in paper.segments],
        name="mirror",
    )
    path = mirror.save(tmp_path / "mirror.json")
    rc = main(
        ["evaluate", "--run", str(run), "--laps", "10", "--track", str(path), "--out",
         str(tmp_path / "e.json")]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "mirror" in err
    assert not (tmp_path / "e.json").exists()


def test_lap_overwrite_replaces_only_when_complete(tmp_path, capsys):
    out = tmp_path / "lap"
    args = ["lap", "--out", str(out), "--laps", "0.02", "--no-progress", "--controllers",
            "baseline"]  # fmt: skip
    assert main(args) == 0
    first = (out / "manifest.json").read_text()
    assert main(args) == 2 and "already exists" in capsys.readouterr().err
    assert (out / "manifest.json").read_text() == first
    assert main([*args, "--overwrite"]) == 0
    _io.verify_manifest(out, kind="lap", required=("lap.png", "metrics.json"))
    assert [p.name for p in tmp_path.iterdir()] == ["lap"]


# ------------------------------------------------------------------------------------------
# honest exits
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "extra, words",
    [
        (["--epochs", "0"], "epochs must be an integer >= 1, got 0"),
        (["--epochs", "-3"], "epochs must be an integer >= 1, got -3"),
        (["--laps", "9", "--val-laps", "9"], "both training laps"),
        (["--laps", "1-200000000"], "more than MAX_LAPS"),
    ],
)
def test_train_refuses_bad_counts_before_writing(tmp_path, capsys, extra, words):
    out = tmp_path / "run"
    rc = main(
        ["train", "--experiment", "bc", "--quick", "--data", str(SHIPPED_DEMOS / "D1"),
         "--out", str(out), "--no-progress", *extra]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and words in err and "Traceback" not in err
    assert not out.exists()


def test_a_sweep_whose_every_point_failed_exits_non_zero(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # in this process
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(
        '[sweep]\nexperiment = "d1-static"\nquick = true\nval_laps = "9"\ntest_laps = "10"\n'
        "[settings]\nepochs = 1\nmax_batches_per_epoch = 1\nval_windows = 2\n"
        '[grid]\nlaps = ["11-12", "13"]\n'
    )
    rc = main(["sweep", "--config", str(cfg), "--out", str(tmp_path / "s"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and "every point of the sweep failed (2 of 2)" in err


def test_evaluate_windows_below_one_is_refused(run, tmp_path, capsys):
    rc = main(
        ["evaluate", "--run", str(run), "--condition", "displaced", "--windows", "0", "--out",
         str(tmp_path / "w.json")]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "windows (--windows) must be an integer >= 1" in err and "got 0" in err
    assert not (tmp_path / "w.json").exists()


def test_evaluate_a_condition_named_twice_is_refused(run, tmp_path, capsys):
    out = tmp_path / "c.json"
    rc = main(
        ["evaluate", "--run", str(run), "--condition", "nominal", "displaced", "nominal",
         "--laps", "10", "--out", str(out)]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "--condition names nominal more than once" in err
    assert not out.exists()


def test_evaluate_records_the_windows_asked_and_run(run, tmp_path, capsys):
    out = tmp_path / "w.json"
    rc = main(
        ["evaluate", "--run", str(run), "--condition", "nominal", "--windows", "1000000",
         "--laps", "10", "--plant", "nonlinear", "--out", str(out)]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 0, err
    rec = json.loads(out.read_text())["conditions"]["nominal"]["bc"]
    assert rec["windows_requested"] == 1000000
    assert 10 < rec["windows"] < 1000  # every window lap 10 holds, at a 1 s stride
    assert f"--windows 1000000 asked, the laps hold {rec['windows']}" in err
    # --windows without --condition would be ignored: refused
    rc = main(["evaluate", "--run", str(run), "--windows", "3", "--out", str(tmp_path / "x.json")])
    assert rc == 2 and "--windows sets the windows per --condition" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_evaluate_on_a_training_lap_says_so(run, tmp_path, capsys):
    out = tmp_path / "t.json"
    rc = main(["evaluate", "--run", str(run), "--laps", "1", "--plant", "nonlinear",
               "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "note: lap(s) [1] of --laps are laps the run was trained on" in err
    assert json.loads(out.read_text())["laps_trained_on"] == [1]
    out2 = tmp_path / "u.json"
    assert main(["evaluate", "--run", str(run), "--laps", "10", "--plant", "nonlinear",
                 "--out", str(out2)]) == 0  # fmt: skip
    assert "trained on" not in capsys.readouterr().err
    assert json.loads(out2.read_text())["laps_trained_on"] == []


@pytest.mark.parametrize("kind", ["d1-static", "bc"])
@pytest.mark.parametrize("plant", ["nonlinear", "commonroad"])
def test_a_closed_loop_of_no_windows_is_empty(kind, plant):
    import torch

    from lmpcil.studies.evaluation import closed_loop_eval
    from lmpcil.studies.training import make_policy
    from lmpcil.vehicle import VehicleParams
    from lmpcil.vehicle.plant import make_plant

    track = load_track()
    policy = make_policy(kind, track, 4.5, VehicleParams())
    x0 = torch.zeros(0, 6, dtype=torch.float64)
    xs, ay, u = closed_loop_eval(policy, make_plant(plant, track), x0, 5, 4.5, return_inputs=True)
    assert xs.shape == (0, 6, 6) and ay.shape == (0, 6) and u.shape == (0, 5)
