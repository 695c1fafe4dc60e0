"""Smoke test of the QP-versus-NLP study (lmpcil.compare) at a tiny size."""

from __future__ import annotations

import json

import pytest

from lmpcil.studies.compare import CompareSettings, run_comparison


def test_tiny_comparison_writes_report(tmp_path):
    pytest.importorskip("casadi")
    tmp_path = tmp_path / "compare"  # a new directory: an existing one is refused
    res = run_comparison(tmp_path, settings=CompareSettings.tiny(), progress=False)
    data = json.loads((tmp_path / "results.json").read_text())
    for key in ("open_loop", "gradients", "closed_loop", "learning", "timing"):
        assert key in data and key in res
    for pair in ("rti_vs_nlp", "sqp_vs_nlp"):
        assert set(data["open_loop"][pair]) >= {"max_abs_u0_diff", "max_abs_d_diff"}
    # the converged QP-SQP and the NLP solve the same problem
    assert data["open_loop"]["sqp_vs_nlp"]["max_abs_u0_diff"] < 1e-6
    assert data["open_loop"]["sqp_vs_nlp"]["max_abs_d_diff"] < 1e-6
    for pair in ("rti_vs_nlp", "sqp_vs_nlp", "rti_vs_sqp", "nlp_vs_fd", "sqp_vs_fd", "rti_vs_fd"):
        assert data["gradients"][pair]["max"] >= 0
    assert data["gradients"]["nlp_vs_fd"]["max"] < 1e-5
    assert set(data["closed_loop"]) == {"qp_rti", "qp_sqp", "nlp"}
    for name in ("qp_rti", "nlp"):
        learned = data["learning"][name]
        assert set(learned["learned"]) == {"W_d", "W_th", "W_dd", "dbar"}
        assert learned["final_loss"] >= 0 and learned["seconds_per_step"] > 0
    assert set(data["timing"]) >= {"qp_rti", "qp_sqp", "nlp"}
    assert all(t["solve_ms"] > 0 and t["gradient_ms"] > 0 for t in data["timing"].values())
    # one edge state with active lane rows, one interior state without
    active = [s["nlp_active_lane_rows"] for s in data["open_loop"]["states"]]
    assert min(active) == 0 < max(active)
    # the second declared instance (kinematic car): converged QP-SQP = NLP, RTI close
    second = data["second_instance"]
    if "skipped" not in second:
        assert second["problem"] == "kinematic_car"
        assert second["sqp_vs_nlp"]["max_abs_u0_diff"] < 1e-9
        assert second["rti_vs_nlp"]["max_abs_u0_diff"] < 1e-2
        assert second["nlp_status"] == ["solved"] * second["states"]
        assert max(second["nlp_active_rows"]["lane"]) > 0
    report = (tmp_path / "REPORT.md").read_text()
    assert "## Timing" in report and "rti_vs_nlp" in report
    assert "## Second instance" in report
    assert (tmp_path / "open_loop.png").stat().st_size > 0
    assert (tmp_path / "closed_loop.png").stat().st_size > 0


def test_compare_instance_on_any_problem():
    pytest.importorskip("casadi")
    kc = pytest.importorskip("lmpcil.problems.kinematic_car")
    import torch

    from lmpcil.road import load_track
    from lmpcil.studies.compare import compare_instance

    problem = kc.kinematic_car_problem(load_track(), horizon=8)
    x0 = torch.zeros(2, 5, dtype=torch.float64)
    x0[:, kc.V] = 12.0
    x0[1, kc.D], x0[1, kc.TH] = 1.0, 0.05
    out = compare_instance(problem, x0)  # theta and runtime: the declared defaults
    assert out["states"] == 2 and out["horizon"] == 8
    assert out["sqp_vs_nlp"]["max_abs_u0_diff"] < 1e-9
    assert out["rti_vs_nlp"]["max_abs_u0_diff"] >= out["sqp_vs_nlp"]["max_abs_u0_diff"]
    assert set(out["nlp_active_rows"]) == {c.name for c in problem.constraints}
    assert len(out["sqp_vs_nlp"]["per_state_u0"]) == 2
