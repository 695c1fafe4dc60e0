"""The condensed Hessian's positive-definiteness check (``condense._check_positive_definite``).

``H = 2 (M'WM + Su' Wu Su)`` has ``lambda_min >= 2 min(wu) sigma_min(Su)^2`` where the input
rows span every input, and ``lambda_max <= trace(H)``: where that bounds the condition number
below ``SAFE_CONDITION`` the layer skips the Cholesky factorization. Checked: such a call
factorizes nothing, and its ``H`` is indeed positive definite at random positive weights; a
zero input weight, a tiny one (no bound), or a problem whose input rows leave an input out,
factorizes; and zero weights still raise the named error. (A wild linearization whose state
rows swamp the input weights factorizes too: ``test_statuses``.)
"""

from __future__ import annotations

import pytest
import torch
from conftest import F64

from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem, Parameter
from lmpcil.mpc.errors import InvalidInputError

N = 8


def _ode(x, u, p, mx):
    px, v = mx.unstack(x)
    a, b = mx.unstack(u)
    return mx.stack([v + 0.1 * b, a - 0.2 * v])


def problem(both_inputs: bool = True) -> MPCProblem:
    """A 2-state, 2-input system; an effort weight on ``a`` and a rate weight (with a previous
    input) on ``b``, or (``both_inputs=False``) no input row on ``b``."""
    cost = [
        LSQ("pos", states=("px",), weight=1.0, reference=1.0, stages=slice(1, None)),
        LSQ("effort", inputs=("a",), weight="w_a"),
    ]
    if both_inputs:
        cost.append(LSQ("rate", inputs=("b",), weight="w_b", rate=True, previous="b_prev"))
    else:  # w_b weighs the position instead: no row on b
        cost.append(LSQ("pos_b", states=("px",), weight="w_b", stages=slice(N, None)))
    return MPCProblem(
        name="pd_check",
        dynamics=Dynamics(states=("px", "v"), inputs=("a", "b"), ode=_ode, dt=0.1),
        horizon=N,
        cost=tuple(cost),
        constraints=(Box("accel", inputs=("a",), lower=-1.0, upper=1.0),),
        parameters=(
            Parameter("w_a", 0.1, kind="learnable"),
            Parameter("w_b", 0.1, kind="learnable"),
            Parameter("b_prev", 0.0, shape=(1,)),
        ),
    )


def _count(monkeypatch) -> list:
    calls: list = []
    inner = torch.linalg.cholesky_ex

    def counted(*a, **k):
        calls.append(1)
        return inner(*a, **k)

    monkeypatch.setattr(torch.linalg, "cholesky_ex", counted)
    return calls


def _theta(w_a, w_b):
    return {"w_a": torch.tensor(w_a, dtype=F64), "w_b": torch.tensor(w_b, dtype=F64)}


def test_input_rows_that_span_the_inputs_need_no_factorization(monkeypatch):
    mpc = LinearizedMPC(problem(), LayerConfig())
    assert mpc.compiled.inputs_span
    gen = torch.Generator().manual_seed(0)
    x0 = torch.randn(5, 2, generator=gen, dtype=F64)
    w_a = (1e-3 + torch.rand(5, generator=gen, dtype=F64)).tolist()
    w_b = (1e-3 + torch.rand(5, generator=gen, dtype=F64)).tolist()
    calls = _count(monkeypatch)
    xr, p = mpc.resolve(x0, _theta(w_a, w_b))
    xbar, ubar = mpc.linearization_point(xr, p)
    qp = mpc.condense(xr, xbar, ubar, p)
    assert not calls  # skipped
    monkeypatch.undo()
    assert not torch.linalg.cholesky_ex(qp.H).info.any()  # and H is positive definite
    res = mpc(x0, _theta(w_a, w_b))
    assert all(s == "solved" for s in res.info.status)


def test_a_zero_input_weight_or_an_input_without_rows_factorizes(monkeypatch):
    x0 = torch.zeros(2, 2, dtype=F64)
    mpc = LinearizedMPC(problem(), LayerConfig())
    calls = _count(monkeypatch)
    mpc(x0, _theta([0.1, 0.0], [0.1, 0.1]))  # w_a = 0 in element 1: the state rows decide
    assert calls
    calls.clear()
    mpc(x0, _theta([0.1, 1e-12], [0.1, 0.1]))  # positive, but no bound on the condition
    assert calls
    lone = LinearizedMPC(problem(both_inputs=False), LayerConfig())
    assert not lone.compiled.inputs_span
    calls.clear()
    res = lone(x0, _theta([0.1, 0.1], [0.1, 0.1]))  # b has no input row: the state rows decide
    assert calls and all(s == "solved" for s in res.info.status)


def test_zero_weights_still_raise_the_named_error():
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0 = torch.zeros(2, 2, dtype=F64)
    with pytest.raises(InvalidInputError, match="not positive definite") as exc:
        mpc(x0, _theta([0.1, 0.0], [0.1, 0.0]))
    assert "[1]" in str(exc.value)
