"""Helpers of the cost-Hessian factor tests (``tests/mpc/test_cost_hessian_factors.py``,
``tests/problems/test_cost_hessian_factors_lane.py``): a layer's answers and gradients with
``H``'s factors (``condense.CostHessian``) and with them switched off (the dense ``dH``)."""

from __future__ import annotations

import torch

import lmpcil.mpc.condense as condense_module
from lmpcil.mpc._kernels import kernels


def counting(monkeypatch):
    """Counters of the two VJP kernels' calls: ``{"outer": n, "dense": n}``."""
    k = kernels()
    calls = {"outer": 0, "dense": 0}
    outer, dense = k.cost_h_outer_vjp, k.cost_hg_vjp

    def count_outer(*a):
        calls["outer"] += 1
        return outer(*a)

    def count_dense(*a):
        calls["dense"] += 1
        return dense(*a)

    monkeypatch.setattr(k, "cost_h_outer_vjp", count_outer)
    monkeypatch.setattr(k, "cost_hg_vjp", count_dense)
    return calls


def grads(mpc, x0, theta, loss, runtime=None):
    x0 = x0.clone().requires_grad_(True)
    if isinstance(theta, dict):
        theta = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
        leaves = [x0, *theta.values()]
    else:
        theta = theta.clone().requires_grad_(True)
        leaves = [x0, theta]
    res = mpc(x0, theta, runtime) if runtime is not None else mpc(x0, theta)
    return res, torch.autograd.grad(loss(res), leaves)


def both(monkeypatch, mpc, x0, theta, loss):
    """The factored and the dense run: ``(res, grads)`` of each, with the kernels' counts."""
    calls = counting(monkeypatch)
    fact = grads(mpc, x0, theta, loss)
    assert calls["outer"] > 0 and calls["dense"] == 0, calls
    with monkeypatch.context() as m:
        m.setattr(condense_module, "CostHessian", lambda *a: None)  # the factors off
        calls.update(outer=0, dense=0)
        dense = grads(mpc, x0, theta, loss)
        assert calls["outer"] == 0 and calls["dense"] > 0, calls
    return fact, dense


def assert_same(fact, dense):
    torch.testing.assert_close(fact[0].u, dense[0].u, rtol=0, atol=0)
    for a, b in zip(fact[1], dense[1], strict=True):
        assert b.abs().max() > 1e-6  # every input moves the loss
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12 * max(1.0, float(b.abs().max())))
