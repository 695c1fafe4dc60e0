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
    assert (tmp_path / "bench.json.meta.json").is_file()
    names = [r["backend"] for r in rows]
    assert names == [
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
    text = summarize(rows)
    assert "| kkt | 2 | 5 |" in text and "closed-loop step" in text
    assert "cvxpylayers / kkt" in text
