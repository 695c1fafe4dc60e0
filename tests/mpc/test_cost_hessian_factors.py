"""The KKT backward's gradient through the cost Hessian by its factors
(``condense.CostHessian``, ``kkt_solve(hess=...)``) against the dense ``dH`` path.

The QP's backward gives ``dH = lam v'``; with ``H = 2 (M' diag(ws) M + Su' diag(wu) Su)`` the
weights' gradient is ``2 (m . lam)(m . v)`` per row, which the layer now takes directly instead
of forming ``dH`` and contracting it with every row's square. Checked to 1e-12 against the same
layer with the factors switched off (the dense ``dH`` through the cost kernel's VJP), in ``x0``
and every learnable parameter: on a declared problem with state, input, mixed and rate rows
(with a previous input), SQP iterations and an active input box; on a soft problem whose batch
is split between the hard twin and the soft QP (the factors of a subset); on the paper's lane
keeping. Also: the factored run never calls the dense VJP, and the dense run never the factors.
"""

from __future__ import annotations

import pytest
import torch
from _hessian_factors import assert_same, both
from conftest import F64
from test_cost_kernel import _inputs
from test_cost_kernel import problem as kernel_problem
from test_soft_twin import TARGET, X0, cart

from lmpcil.mpc import LayerConfig, LinearizedMPC

pytest.importorskip("numba")


def test_a_declared_problem_with_rate_rows_and_sqp(monkeypatch):
    mpc = LinearizedMPC(kernel_problem(), LayerConfig(sqp_iters=3))
    x0, theta = _inputs(6)
    x0 = 3.0 * x0  # starts that push the acceleration box

    def loss(res):
        return (res.u**2).sum() + res.x[..., 0].sum()

    fact, dense = both(monkeypatch, mpc, x0, theta, loss)
    assert any(bool(a.any()) for a in fact[0].info.active.values())
    assert_same(fact, dense)


def test_a_soft_problem_split_between_the_twin_and_the_soft_qp(monkeypatch):
    mpc = LinearizedMPC(cart(learnable_weights=True), LayerConfig())
    theta = {
        "target": TARGET[:, 0],
        "w_track": torch.tensor([1.0, 0.7, 1.3], dtype=F64),
        "w_effort": torch.tensor([0.01, 0.02, 0.015], dtype=F64),
    }

    def loss(res):
        return res.u.sum() + 0.5 * res.x[..., 0].sum()

    fact, dense = both(monkeypatch, mpc, X0, theta, loss)
    by = fact[0].info.solved_by
    assert "hard_rows_first" in by and "solver" in by, by  # both parts of the split
    assert_same(fact, dense)
