"""A nonlinear row group's matrix on the inputs by the compiled kernel
(``_kernels.nonlinear_rows``: ``hx G_k`` over ``G_k``'s nonzero columns, plus ``hu`` on
``u_k``'s columns, without gathering ``G``'s stages) against the torch path (gathers and
batched products, ``fast_paths(False)``), to 1e-12: two groups, one on the states only at
stages 1.. with the terminal state, one reading the inputs at every other stage; the condensed
rows and bounds, then the layer's answers and gradients (in ``x0`` and a learnable weight).
The kernel is not used where the rows need a gradient (``grad="map"``).
"""

from __future__ import annotations

import pytest
import torch
from conftest import F64

from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Nonlinear,
    Parameter,
)
from lmpcil.mpc._kernels import kernels
from lmpcil.mpc.ops import fast_paths

pytest.importorskip("numba")

N = 10


def _ode(x, u, p, mx):
    px, py, th, v = mx.unstack(x)
    a, om = mx.unstack(u)
    return mx.stack([v * mx.cos(th), v * mx.sin(th), om, a])


def _clearance(x, u, p, mx):
    px, py, _, _ = mx.unstack(x)
    return mx.stack([(px - 3.0) ** 2 + (py - 0.7) ** 2, (px - 5.0) ** 2 + (py + 0.7) ** 2])


def _lateral(x, u, p, mx):
    _, _, th, v = mx.unstack(x)
    _, om = mx.unstack(u)
    return mx.stack([v * om + 0.1 * mx.sin(th)])


def problem() -> MPCProblem:
    return MPCProblem(
        name="rows_kernel",
        dynamics=Dynamics(states=("px", "py", "th", "v"), inputs=("a", "om"), ode=_ode, dt=0.1),
        horizon=N,
        cost=(
            LSQ("lane", states=("py",), weight="w_py", stages=slice(1, None)),
            LSQ("speed", states=("v",), weight=1.0, reference=8.0),
            LSQ("effort", inputs=("a", "om"), weight=0.1),
        ),
        constraints=(
            Box("accel", inputs=("a",), lower=-3.0, upper=3.0),
            Nonlinear("clear", h=_clearance, rows=2, lower=0.49, stages=slice(1, None)),
            Nonlinear(
                "lateral",
                h=_lateral,
                rows=1,
                lower=-1.5,
                upper=1.5,
                stages=slice(0, N, 2),
                uses_inputs=True,
            ),
        ),
        parameters=(Parameter("w_py", 1.0, kind="learnable"),),
    )


def _x0(batch: int = 6):
    gen = torch.Generator().manual_seed(2)
    x0 = torch.zeros(batch, 4, dtype=F64)
    x0[:, 1] = 0.3 * torch.randn(batch, generator=gen, dtype=F64)
    x0[:, 3] = 8.0 + torch.rand(batch, generator=gen, dtype=F64)
    return x0


def _count(monkeypatch) -> list:
    k, calls = kernels(), []
    inner = k.nonlinear_rows

    def counted(*a):
        calls.append(1)
        return inner(*a)

    monkeypatch.setattr(k, "nonlinear_rows", counted)
    return calls


def test_the_kernels_rows_are_the_torch_paths(monkeypatch):
    mpc = LinearizedMPC(problem(), LayerConfig(jacobians="torch"))
    x0, theta = _x0(), torch.full((6, 1), 2.0, dtype=F64)
    xr, p = mpc.resolve(x0, theta)
    xbar, ubar = mpc.linearization_point(xr, p)
    gen = torch.Generator().manual_seed(5)
    ubar = ubar + 0.5 * torch.randn(ubar.shape, generator=gen, dtype=F64)
    calls = _count(monkeypatch)
    fast = mpc.condense(xr, xbar, ubar, p)
    assert len(calls) == 2  # both groups
    with fast_paths(False):
        slow = mpc.condense(xr, xbar, ubar, p)
    assert len(calls) == 2
    for name in ("C", "lower", "upper"):
        a, b = getattr(fast, name), getattr(slow, name)
        assert torch.isfinite(b).any()
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12, msg=name)


def test_the_layers_answers_and_gradients_are_the_torch_paths(monkeypatch):
    mpc = LinearizedMPC(problem(), LayerConfig(sqp_iters=2))
    x0 = _x0()
    out = []
    calls = _count(monkeypatch)
    for fast in (True, False):
        xr = x0.clone().requires_grad_(True)
        th = torch.full((6, 1), 2.0, dtype=F64, requires_grad=True)
        with fast_paths(fast):
            res = mpc(xr, th)
            grads = torch.autograd.grad((res.u**2).sum() + res.x[..., 1].sum(), [xr, th])
        out.append((res, grads))
        if fast:
            assert calls
    active = out[0][0].info.active
    assert active["clear"].any() and active["lateral"].any()  # both groups at their bounds
    torch.testing.assert_close(out[0][0].u, out[1][0].u, rtol=0, atol=1e-10)
    for a, b in zip(out[0][1], out[1][1], strict=True):
        assert b.abs().max() > 1e-6
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_the_kernel_is_not_used_where_the_rows_need_a_gradient(monkeypatch):
    from lmpcil.mpc.config import MapGradient

    mpc = LinearizedMPC(problem(), LayerConfig(grad=MapGradient()))
    x0 = _x0(2).requires_grad_(True)
    calls = _count(monkeypatch)
    with torch.no_grad():
        mpc(x0, torch.full((2, 1), 2.0, dtype=F64))
    assert calls  # without a gradient it serves
    calls.clear()
    res = mpc(x0, torch.full((2, 1), 2.0, dtype=F64))
    assert not calls  # the rows' Jacobians carry x0's gradient here
    (g,) = torch.autograd.grad(res.u.sum(), [x0])
    assert torch.isfinite(g).all() and g.abs().max() > 0
