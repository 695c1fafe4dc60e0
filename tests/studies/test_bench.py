"""Smoke test of ``lmpcil.bench``: a tiny grid writes well-formed rows (no timing checks)."""

from __future__ import annotations

import json

import pytest
import torch

from lmpcil.studies.bench import ROW_KEYS, run_benchmark, summarize
from lmpcil.studies.bench.declared import _case_inputs, _user_cases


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
    from lmpcil.mpc.native import c_compiler

    compiled = ("compiled",) if c_compiler() is not None else ()
    for case in ("pendulum", "kinematic-car", "cartpole", "obstacles-hard", "obstacles-soft"):
        for jac in ("auto", "torch", *compiled):
            r = by[f"declared-fwd-bwd-{case}-{jac}"]
            assert r["forward_ms"] > 0 and r["backward_ms"] > 0
            per = (r["forward_ms"] + r["backward_ms"]) * 1e3 / (r["batch"] * r["horizon"])
            assert r["us_per_element_stage"] == pytest.approx(per)
            assert r["horizon"] == {"cartpole": 25, "obstacles-hard": 30}.get(case, r["horizon"])
            assert ("soft_over_hard" in r) == (case == "obstacles-soft")
            assert r.get("soft_over_hard", 1.0) > 0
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
    assert "obstacles-soft-auto B=2 N=30" in text and "us per element and stage" in text
    assert "soft / hard" in text


def test_summary_compares_declared_rows_with_the_paper_model():
    rows = [
        {
            "backend": "kkt",
            "batch": 128,
            "horizon": 20,
            "forward_ms": 20.0,
            "backward_ms": 5.6,
            "grad_rel_err": 1e-9,
        },
        {
            "backend": "declared-fwd-bwd-cartpole-auto",
            "batch": 128,
            "horizon": 25,
            "forward_ms": 30.0,
            "backward_ms": 2.0,
            "us_per_element_stage": 10.0,
        },
    ]
    text = summarize(rows)
    assert "the paper model (kkt, B=128, N=20): 10.0 us per element and stage" in text
    assert "cartpole-auto B=128 N=25" in text and "1.00x the paper model's" in text


def test_obstacle_starts_feasible_hard_and_slack_free_soft():
    """At the bench's batch-128 starts every hard obstacle QP is solved (some clearance rows
    active) and the soft problem's slacks are 0, its plan the hard one's; the cart-pole's
    boxes hold too."""
    cases = {c.name: c for c in _user_cases()}
    res = {}
    for name in ("cartpole", "obstacles-hard", "obstacles-soft"):
        x0, theta, runtime = _case_inputs(cases[name], 128)
        with torch.no_grad():
            res[name] = cases[name].layer()(x0, theta, runtime)
        assert set(res[name].info.status) == {"solved"}, name
    hard, soft = res["obstacles-hard"], res["obstacles-soft"]
    assert 0 < int(hard.info.active["clearance"].flatten(1).any(1).sum()) < 128
    assert float(soft.info.slacks["clearance"].abs().max()) < 1e-9
    assert torch.allclose(soft.u, hard.u, atol=1e-8)
    cart = res["cartpole"]
    assert (
        float(cart.u.abs().max()) <= 8.0 + 1e-9
        and float(cart.x[:, 1:, 0].abs().max()) <= 0.5 + 1e-9
    )


def test_the_training_step_is_timed_after_an_untimed_one(track, monkeypatch):
    """One step first, not timed (imports, caches, compiled kernels), then ``repeats`` timed."""
    import lmpcil.learning as learning
    from lmpcil.studies.bench.extras import training_step_times

    calls = []
    inner = learning.rollout

    def counted(*args, **kwargs):
        calls.append(1)
        return inner(*args, **kwargs)

    monkeypatch.setattr(learning, "rollout", counted)
    rows = training_step_times(track, diffs=("kkt",), batch=2, steps=3, t_start=1, repeats=2)
    assert len(calls) == 3 and rows[0]["repeats"] == 2 and rows[0]["step_ms"] > 0
