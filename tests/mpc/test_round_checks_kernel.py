"""The polish round's tests by one compiled pass per element (``_kernels.round_checks``,
used by :func:`lmpcil.mpc.polish._round_checks` where numba is present) against their NumPy
version (``polish._round_checks_numpy``): the same flags, and the same ``wrong``, ``worst``
and violation rows to round-off, on random rounds with active and inactive rows, infinite
bounds, points that violate rows, duals of the wrong sign, and non-finite points; and the
KKT optimality error by its compiled pass (``_kernels.optimality_error``) against NumPy on
the same rounds. Through the layer: the same answers and gradients with the kernels and
without them.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _hessian_factors import grads
from test_cost_kernel import _inputs
from test_cost_kernel import problem as kernel_problem
from test_soft_twin import TARGET, X0, cart

from lmpcil.mpc import LayerConfig, LinearizedMPC, kkt, polish
from lmpcil.mpc.polish import EXACT_TOL, LSQ_CERTIFY_TOL, ActiveSetRule

pytest.importorskip("numba")


def _round(seed: int, batch: int = 40, n: int = 12, m: int = 30):
    """A polish round's data: random PD ``H``, rows with infinite bounds here and there, a
    point near the bounds, an active set with duals of both signs, a few broken elements."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(batch, n, n))
    H = a @ a.transpose(0, 2, 1) + n * np.eye(n)
    g = rng.normal(size=(batch, n))
    C = rng.normal(size=(batch, m, n))
    v = rng.normal(size=(batch, n))
    cv = np.einsum("bij,bj->bi", C, v)
    lower = cv - rng.uniform(-0.1, 1.0, size=(batch, m))
    upper = cv + rng.uniform(-0.1, 1.0, size=(batch, m))
    lower[rng.random((batch, m)) < 0.2] = -np.inf
    upper[rng.random((batch, m)) < 0.2] = np.inf
    up = (rng.random((batch, m)) < 0.2) & np.isfinite(upper)
    lo = (rng.random((batch, m)) < 0.2) & ~up & np.isfinite(lower)
    y = np.where(up | lo, rng.normal(size=(batch, m)), 0.0)
    # elements whose point meets the KKT conditions on the set: stationarity and its rows
    for b in range(0, batch, 4):
        upper[b] = np.where(up[b], cv[b], np.abs(upper[b] - cv[b]) + cv[b] + 0.1)
        lower[b] = np.where(lo[b], cv[b], cv[b] - np.abs(cv[b] - lower[b]) - 0.1)
        y[b] = np.where(up[b], np.abs(y[b]), np.where(lo[b], -np.abs(y[b]), 0.0))
        g[b] = -(H[b] @ v[b]) - C[b].T @ y[b]
    v[3, 2], y[5, 7], v[6, 0] = np.nan, np.inf, -np.inf  # non-finite points
    return H, g, C, lower, upper, np.isfinite(upper), np.isfinite(lower), lo, up, v, y


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("exact", [None, EXACT_TOL])
def test_the_kernel_gives_the_numpy_tests(seed, exact):
    data = _round(seed)
    rule = ActiveSetRule()
    stat_tol = LSQ_CERTIFY_TOL if exact is None else exact
    row_tol = rule.feas_tol if exact is None else exact
    got = polish._round_checks(*data, rule, exact)
    ref = polish._round_checks_numpy(*data, rule.feas_tol, stat_tol, row_tol)
    ok = ref[0]
    assert ok.any() and not ok.all()  # both kinds of element are tested
    assert ref[3].any() and (~ref[1]).any()  # duals of the wrong sign, non-finite points
    for a, b in zip(got[:4], ref[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(got[4:], ref[4:], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_the_optimality_kernel_gives_the_numpy_error(seed, monkeypatch):
    H, g, C, lower, upper, _, _, _, _, v, y = _round(seed)
    got = kkt._optimality_error_numpy(v, y, H, g, C, lower, upper)
    monkeypatch.setattr(kkt, "_optimality_kernel", lambda: None)
    with np.errstate(all="ignore"):  # NumPy on the broken points
        ref = kkt._optimality_error_numpy(v, y, H, g, C, lower, upper)
    assert np.isnan(ref).any() and np.isfinite(ref).any()  # broken points and whole ones
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    small = ref < 1e-8  # the elements built at their KKT point
    assert small.any()
    np.testing.assert_array_equal(got < 1e-8, small)


@pytest.mark.parametrize("case", ["declared", "soft"])
def test_the_layer_is_the_same_with_and_without_the_kernel(monkeypatch, case):
    if case == "declared":
        mpc = LinearizedMPC(kernel_problem(), LayerConfig(sqp_iters=3))
        x0, theta = _inputs(12)
        x0 = 3.0 * x0  # the acceleration at its bounds

        def loss(res):
            return (res.u**2).sum() + res.x[..., 0].sum()

    else:  # the soft double integrator: the hard twin's rounds and the soft QP's
        mpc = LinearizedMPC(cart(), LayerConfig())
        x0, theta = X0, TARGET

        def loss(res):
            return res.u.sum() + 0.5 * res.x[..., 0].sum()

    calls = []
    inner = polish._checks_kernel

    def counted():
        calls.append(1)
        return inner()

    monkeypatch.setattr(polish, "_checks_kernel", counted)
    res_k, g_k = grads(mpc, x0, theta, loss)
    assert calls
    assert any(bool(a.any()) for a in res_k.info.active.values())  # rows at their bounds
    monkeypatch.setattr(polish, "_checks_kernel", lambda: None)
    monkeypatch.setattr(kkt, "_optimality_kernel", lambda: None)
    res_n, g_n = grads(mpc, x0, theta, loss)
    torch.testing.assert_close(res_k.u, res_n.u, rtol=0, atol=1e-12)
    for a, b in zip(g_k, g_n, strict=True):
        assert b.abs().max() > 1e-6
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10 * max(1.0, float(b.abs().max())))
