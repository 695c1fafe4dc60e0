"""The d3rlpy rows in the reproduction's tables, verdicts and report, the notes when they are
not run, and ``lmpcil baselines`` beside a finished run (``lmpcil.studies.offline``)."""

from __future__ import annotations

import importlib.util
import json
import os
import re

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.studies.offline import NOT_INSTALLED, merge_offline
from lmpcil.studies.report import report_markdown
from lmpcil.studies.reproduction import _with_offline, verdicts

HAVE_D3RLPY = importlib.util.find_spec("d3rlpy") is not None
needs_d3rlpy = pytest.mark.skipif(not HAVE_D3RLPY, reason="the 'baselines' extra (d3rlpy)")


def _results(mpc=(1.0, 0.1), bc=(3.0, 0.5)):
    row = {
        k: {"mean": m, "sd": s}
        for k, (m, s) in {"imitation_sq": mpc, "safety_violations": (0.0, 0.0),
                          "comfort": (30.0, 1.0)}.items()
    }  # fmt: skip
    other = {
        k: {"mean": m, "sd": s}
        for k, (m, s) in {"imitation_sq": bc, "safety_violations": (2.0, 1.0),
                          "comfort": (30.5, 1.0)}.items()
    }  # fmt: skip
    tables = {p: {"mpc_bco": dict(row), "bc": dict(other)} for p in ("commonroad", "nonlinear")}
    return {"table2": tables, "d2": json.loads(json.dumps(tables))}


def test_the_rows_join_the_tables_and_the_verdicts():
    per_seed = [{"imitation_sq": v, "safety_violations": 40.0, "comfort": 31.0} for v in
                (5.0, 5.2, 5.4)]  # fmt: skip
    rows = {
        "table2": {"commonroad": {"d3rlpy_bc": per_seed}},
        "lr": {"D1:d3rlpy_bc": {"lr": 1e-3, "search": [{"lr": 1e-3, "val_loss": 0.9}]}},
        "steps": {"d3rlpy_bc": 10},
    }
    before = _results()
    merged = merge_offline(before, rows)
    assert "d3rlpy_bc" not in before["table2"]["commonroad"]  # the input left as it was
    row = merged["table2"]["commonroad"]["d3rlpy_bc"]
    assert row["imitation_sq"]["mean"] == pytest.approx(5.2)
    assert row["imitation_sq"]["sd"] == pytest.approx(0.2)
    mine = [v for v in merged["verdicts"] if v["other"] == "d3rlpy_bc"]
    assert {v["metric"]: v["verdict"] for v in mine} == {
        "imitation_sq": "win",  # 1.0 +- 0.1 against 5.2 +- 0.2
        "safety_violations": "win",  # 0 against 40, no spread
        "comfort": "tie",
    }
    assert len(verdicts(before)) < len(merged["verdicts"])
    with pytest.raises(InvalidInputError, match="has no plant 'mars'"):
        merge_offline(before, {"table2": {"mars": {"d3rlpy_bc": per_seed}}})


def test_without_the_rows_the_results_say_why(monkeypatch):
    from lmpcil.studies import offline, reproduction

    res = _with_offline({"x": 1}, {"note": NOT_INSTALLED}, 1)
    assert res["offline"]["note"] == NOT_INSTALLED and res["x"] == 1
    data = (None, None, None, None)
    off = reproduction._offline(False, data, None, [0], True, False, None)
    assert "not asked for" in off["note"]
    monkeypatch.setattr(offline, "offline_available", lambda: False)
    assert reproduction._offline(None, data, None, [0], True, False, None)["note"] == NOT_INSTALLED

    def fails(*a, **k):
        raise RuntimeError("d3rlpy broke")

    monkeypatch.setattr(offline, "offline_available", lambda: True)
    monkeypatch.setattr(offline, "offline_rows", fails)
    note = reproduction._offline(None, data, None, [0], True, False, None)["note"]
    assert note.startswith("d3rlpy baselines failed (RuntimeError: d3rlpy broke")  # run kept


@needs_d3rlpy
def test_the_report_shows_the_rows_and_says_how_they_were_trained():
    from pathlib import Path

    full = Path(__file__).resolve().parents[2] / "results" / "reproduce-full" / "results.json"
    results = json.loads(full.read_text())
    per_seed = [dict(results["per_seed"][0]["table2"]["commonroad"]["bc"]) for _ in range(3)]
    rows = {
        "table2": {p: {"d3rlpy_td3bc": per_seed} for p in results["table2"]},
        "lr": {"D1:d3rlpy_td3bc": {"lr": 3e-4, "search": [{"lr": 3e-4, "val_loss": 1.5}]}},
        "steps": {"d3rlpy_td3bc": 5000},
    }
    text = report_markdown(merge_offline(results, rows))
    assert "d3rlpy TD3+BC" in text and "gradient steps: d3rlpy_td3bc 5000" in text
    assert "| commonroad | MPC-BCO | d3rlpy TD3+BC |" in text
    assert NOT_INSTALLED not in text
    assert NOT_INSTALLED in report_markdown({**results, "offline": {"note": NOT_INSTALLED}})


def test_baselines_beside_refuses_results_it_cannot_stand_beside(tmp_path):
    from pathlib import Path

    from lmpcil.errors import DataFormatError, MissingFileError
    from lmpcil.studies.offline import baselines_beside

    full = Path(__file__).resolve().parents[2] / "results" / "reproduce-full" / "results.json"
    with pytest.raises(MissingFileError, match="does not exist"):
        baselines_beside(tmp_path / "none.json", tmp_path / "out")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(DataFormatError, match="is not JSON"):
        baselines_beside(bad, tmp_path / "out")
    bad.write_text(json.dumps({"table2": {}}))
    with pytest.raises(DataFormatError, match="no d2, settings, seeds"):
        baselines_beside(bad, tmp_path / "out")
    results = json.loads(full.read_text())
    for edit, says in (
        ({"data": "my/demos"}, "trained on the shipped data"),
        ({"settings": {**results["settings"], "epochs_x": 1}}, "not ExperimentSettings' fields"),
    ):
        bad.write_text(json.dumps({**results, **edit}))
        with pytest.raises((InvalidInputError, DataFormatError), match=re.escape(says)):
            baselines_beside(bad, tmp_path / "out")
    with pytest.raises(InvalidInputError, match="is a full run; give no --quick"):
        baselines_beside(full, tmp_path / "out", quick=True)
    assert sorted(os.listdir(tmp_path)) == ["bad.json"]  # nothing written
