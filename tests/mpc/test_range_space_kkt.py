"""The reduced KKT solve by the compiled range-space method (``_kernels.kkt_range_space``, the
first try of :func:`lmpcil.mpc.kkt.reduced_kkt_solve_numpy`) against the LU path
(``kkt._lu_kkt_solve_numpy``), to 1e-10 of the solution's scale: on random systems with
general and bound rows, active and inactive, of several sizes, and on the QPs of the
randomized suite's generator at their known active sets; the elements it does not certify
(dependent active rows, a singular ``H``, a NaN) go to the LU path, which reports them as
before. Through the layer: answers and gradients with the kernel and without it to 1e-10 on
a declared problem and the soft double integrator (hard twin and soft QP), at points with
active rows.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _hessian_factors import grads
from _random_qp import random_qp
from test_bound_elimination import _system
from test_cost_kernel import _inputs
from test_cost_kernel import problem as kernel_problem
from test_soft_twin import TARGET, X0, cart

from lmpcil.mpc import LayerConfig, LinearizedMPC, kkt

pytest.importorskip("numba")


def _both(H, C, active, top, bottom):
    solve = kkt._range_space()
    x, y, ok = solve(*(np.ascontiguousarray(t) for t in (H, C, active, top, bottom)))
    x0, y0, info0 = kkt._lu_kkt_solve_numpy(H, C, active, top, bottom)
    return (x, y, ok), (x0, y0, info0)


def _close(a, b):
    scale = max(1.0, float(np.abs(b).max(initial=0.0)))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("size", [(9, 14), (20, 30), (40, 45)])
def test_the_range_space_solve_equals_the_lu_path(seed, size):
    n, m = size
    H, C, active, top, bottom = _system(seed, n=n, m=m)
    (x, y, ok), (x0, y0, info0) = _both(H, C, active, top, bottom)
    assert ok.all() and (info0 == 0).all()
    _close(x, x0)
    _close(y, y0)


@pytest.mark.parametrize("seed", range(8))
def test_the_random_qps_at_their_active_sets(seed):
    H, g, C, lower, upper, v, yv, lo, up = (t.numpy() for t in random_qp(seed, batch=6, n=10))
    active = lo | up
    bnd = np.where(up, upper, np.where(lo, lower, 0.0))
    (x, y, ok), (x0, y0, _) = _both(H, C, active, -g, np.where(active, bnd, 0.0))
    assert ok.all()
    _close(x, x0)
    _close(y, y0)
    _close(x, v)  # the known solution
    _close(y, yv)


def test_what_it_does_not_certify_goes_to_lu_and_is_reported_as_before():
    rng = np.random.default_rng(2)
    M = rng.normal(size=(6, 6, 6))
    H = M @ M.transpose(0, 2, 1) / 6 + 0.5 * np.eye(6)
    C = rng.normal(size=(6, 8, 6))  # general rows: independent
    active = np.zeros((6, 8), dtype=bool)
    active[:, :3] = True
    top, bottom = rng.normal(size=(6, 6)), rng.normal(size=(6, 8)) * active
    C[0, 1] = 2.0 * C[0, 0]  # element 0: two active rows dependent
    H[1] = np.diag([1.0, 1.0, 0.0, 1.0, 1.0, 1.0])  # element 1: H singular
    top[2, 0] = np.nan  # element 2: NaN data
    solve = kkt._range_space()
    _, _, ok = solve(*(np.ascontiguousarray(t) for t in (H, C, active, top, bottom)))
    assert not ok[:3].any() and ok[3:].all()
    x, y, info = kkt.reduced_kkt_solve_numpy(H, C, active, top, bottom)
    x0, y0, info0 = kkt._lu_kkt_solve_numpy(H, C, active, top, bottom)
    np.testing.assert_array_equal(info, info0)
    assert info[0] != 0  # dependent rows: singular, as the LU path says
    fine = [1, 3, 4, 5]
    np.testing.assert_allclose(x[fine], x0[fine], rtol=0, atol=1e-10)
    np.testing.assert_allclose(y[fine], y0[fine], rtol=0, atol=1e-10)
    assert np.isnan(x[2]).any()


@pytest.mark.parametrize("case", ["declared", "soft"])
def test_the_layer_with_and_without_the_kernel(monkeypatch, case):
    if case == "declared":
        mpc = LinearizedMPC(kernel_problem(), LayerConfig(sqp_iters=3))
        x0, theta = _inputs(6)
        x0 = 3.0 * x0

        def loss(res):
            return (res.u**2).sum() + res.x[..., 0].sum()

    else:
        mpc = LinearizedMPC(cart(), LayerConfig())
        x0, theta = X0, TARGET

        def loss(res):
            return res.u.sum() + 0.5 * res.x[..., 0].sum()

    calls = []
    inner = kkt._range_space

    def counted():
        calls.append(1)
        return inner()

    monkeypatch.setattr(kkt, "_range_space", counted)
    fast = grads(mpc, x0, theta, loss)
    assert calls
    monkeypatch.setattr(kkt, "_range_space", lambda: None)
    slow = grads(mpc, x0, theta, loss)
    assert any(bool(a.any()) for a in fast[0].info.active.values())
    torch.testing.assert_close(fast[0].u, slow[0].u, rtol=0, atol=1e-10)
    for a, b in zip(fast[1], slow[1], strict=True):
        assert b.abs().max() > 1e-6
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10 * max(1.0, float(b.abs().max())))
