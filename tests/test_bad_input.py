"""Bad input found by trying the package as a new user: each gets a specific, actionable error.

* ``lmpcil evaluate --run DIR`` with a missing or incomplete run directory names the directory
  and the missing files (no traceback).
* A track file whose lap does not close is rejected with its end-point gap and heading change.
* Negative (or NaN) cost weights given directly as ``theta`` name the cost term, the parameter
  and the batch element; all-zero weights (a singular condensed Hessian) name the elements and
  the weights instead of failing later in the solver or the backward pass.
"""

from __future__ import annotations

import json

import pytest
import torch
from conftest import F64

from lmpcil._io import write_manifest
from lmpcil.cli import main
from lmpcil.errors import DataFormatError, InvalidInputError
from lmpcil.problems.lane_keeping import QPMPC
from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization
from lmpcil.road import Segment, Track, load_track


def test_evaluate_names_a_missing_run_directory(tmp_path, capsys):
    rc = main(["evaluate", "--run", str(tmp_path / "nope"), "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "run directory" in err and "does not exist" in err and "nope" in err
    assert "Traceback" not in err


def test_evaluate_names_what_an_incomplete_run_lacks(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"experiment": "d1-static"}))
    rc = main(["evaluate", "--run", str(run), "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "incomplete" in err and "checkpoint.pt" in err and "metrics.json" in err
    (run / "checkpoint.pt").write_text("not a checkpoint")
    (run / "metrics.json").write_text("{}")
    # all three files, but never completed (no manifest): not a run
    rc = main(["evaluate", "--run", str(run), "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "no manifest.json" in err and "not a complete lmpcil output" in err
    # completed by a manifest, but the checkpoint is not one
    write_manifest(run, "train")
    rc = main(["evaluate", "--run", str(run), "--out", str(tmp_path / "e.json")])
    assert rc == 2 and "is not an lmpcil checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "e.json").exists()


def test_track_file_that_does_not_close_is_rejected(tmp_path):
    arc = Track([Segment("arc", 10.0, 0.01, 0.01)], name="arc")
    path = arc.save(tmp_path / "arc.json")
    with pytest.raises(DataFormatError, match="does not close") as exc:
        Track.load(path)
    msg = str(exc.value)
    assert "m from the start" in msg and "heading change is 5.73 deg" in msg
    good = load_track().save(tmp_path / "lap.json")  # the shipped lap still loads
    assert abs(Track.load(good).length - 1200.0) < 1e-9


def _mpc_and_theta(track, values):
    mpc = QPMPC(track, parametrization=Parametrization(learnable=("W_d", "dbar", "W_th", "W_dd")))
    theta = torch.tensor(values, dtype=F64)
    x0 = torch.zeros(len(values), 6, dtype=F64)
    x0[:, 2] = 50.0
    return mpc, x0, theta


def test_negative_weight_names_term_parameter_and_element():
    track = load_track()
    mpc, x0, theta = _mpc_and_theta(track, [[1.0, 0.0, 1.0, 1.0], [1.0, 0.0, 1.0, -0.5]])
    with pytest.raises(InvalidInputError) as exc:
        mpc(x0, theta)
    msg = str(exc.value)
    assert "'steer_rate'" in msg and "'W_dd'" in msg and "batch element 1" in msg
    assert "softplus" in msg


def test_zero_weights_name_the_singular_hessian():
    track = load_track()
    mpc, x0, theta = _mpc_and_theta(track, [[1.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(InvalidInputError, match="not positive definite") as exc:
        mpc(x0, theta)
    msg = str(exc.value)
    assert "[1]" in msg and "W_dd=0" in msg


def test_missing_track_file_names_it(tmp_path, capsys):
    from lmpcil.errors import MissingFileError

    with pytest.raises(MissingFileError, match="does not exist") as exc:
        Track.load(tmp_path / "nope.json")
    assert isinstance(exc.value, FileNotFoundError)  # callers catching the builtin still work
    rc = main(["lap", "--track", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "nope.json" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
