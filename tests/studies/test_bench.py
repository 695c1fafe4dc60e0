"""Smoke test of ``lmpcil.bench``: a tiny grid writes well-formed rows (no timing checks)."""

from __future__ import annotations

import json

import torch

from lmpcil.studies.bench import ROW_KEYS, run_benchmark, summarize


def test_tiny_benchmark_rows(tmp_path):
    out = tmp_path / "bench.json"
    threads = torch.get_num_threads()
    rows = run_benchmark(
        out,
        batches=(2,),
        horizons=(5,),
        repeats=1,
        backends=("kkt", "kkt-torch", "osqp.nn.torch"),
        progress=False,
        closed_loop_steps=5,
        budget_s=0.5,
        train_steps=4,
    )
    assert torch.get_num_threads() == threads
    assert json.loads(out.read_text()) == rows
    meta = json.loads((tmp_path / "bench.json.meta.json").read_text())
    assert len(meta["run_id"]) == 32 and {r["run_id"] for r in rows} == {meta["run_id"]}
    names = [r["backend"] for r in rows]
    declared = [n for n in names if n.startswith(("declared-", "grad-"))]
    assert [n for n in names if n not in declared] == [
        "kkt",
        "kkt-torch",
        "osqp.nn.torch",
        "kkt-closed-loop-step",
        "plant-step",
        "kinematic-car",
        "osqp-sparse-vs-condensed",
        "train-step-kkt",
        "train-step-cvxpylayers",
    ]
    assert names[6 : 6 + len(declared)] == declared  # after the kinematic car
    by = {r["backend"]: r for r in rows}
    for case in ("pendulum", "kinematic-car"):
        for jac in ("casadi", "torch", "nlp"):
            r = by[f"declared-step-{case}-{jac}"]
            assert r["median_ms"] > 0 and r["p90_ms"] >= r["median_ms"]
        for jac in ("auto", "torch"):
            assert by[f"declared-fwd-bwd-{case}-{jac}"]["backward_ms"] > 0
    for suffix in ("", "-pendulum", "-kinematic-car"):
        for loop in ("rti", "sqp"):
            assert by[f"grad-map-{loop}{suffix}"]["grad_rel_err"] < 1e-6, (loop, suffix)
    assert by["grad-map-sqp"]["grad_rel_err_vs_nlp"] < 1e-6
    # the QP's gradient is not the map's where the model or x0 moves the linearization
    assert by["grad-qp-rti-pendulum"]["grad_rel_err"] > 1e-4
    rows = [r for r in rows if r["backend"] not in declared]
    for row in rows:
        assert set(ROW_KEYS) <= set(row)
    for row in rows[:7]:
        assert row["forward_ms"] is not None and row["forward_ms"] > 0
    assert rows[5]["backward_ms"] > 0
    assert all(r["step_ms"] > 0 for r in rows[7:])
    for row in rows[:3]:
        assert "error" not in row
        assert row["batch"] == 2 and row["horizon"] == 5 and row["repeats"] >= 1
        assert row["backward_ms"] > 0
        assert row["grad_rel_err"] < 1e-3
    assert rows[3]["backward_ms"] is None and rows[3]["p90_ms"] >= rows[3]["forward_ms"]
    assert rows[4]["backward_ms"] is None
    text = summarize(list(by.values()))
    assert "whole map" in text and "declared pendulum" in text
    assert "| kkt | 2 | 5 |" in text and "closed-loop step" in text
    assert "cvxpylayers / kkt" in text
