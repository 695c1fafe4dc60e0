"""The cost's ``(H, g)`` by one compiled kernel per batch and its closed-form vector-Jacobian
product (``condense._CostKernel``), its rows' weights and residuals gathered from the
parameters by one autograd node (``_cost_params._CostParams``), against the torch path
(``fast_paths(False)``: gathers and batched products, differentiated by autograd), to 1e-12:
on a declared problem whose cost has state rows (with per-stage weights and references, some
stages left out), input rows, input rate rows with a previous input, and a term mixing a state
and an input; the values, then the gradients of a random functional of ``(H, g)`` in the
weights, the references, the previous input and ``x0``. The kernel is not used where ``G``
itself needs a gradient (``grad="map"``).
"""

from __future__ import annotations

import pytest
import torch
from conftest import F64

import lmpcil.mpc.condense as condense_module
from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem, Parameter
from lmpcil.mpc.ops import fast_paths

pytest.importorskip("numba")

N = 9


def _ode(x, u, p, mx):
    px, v, th = mx.unstack(x)
    a, om = mx.unstack(u)
    return mx.stack([v * mx.cos(th), a - 0.1 * v, om + 0.2 * mx.sin(px)])


def problem() -> MPCProblem:
    return MPCProblem(
        name="cost_kernel",
        dynamics=Dynamics(states=("px", "v", "th"), inputs=("a", "om"), ode=_ode, dt=0.1),
        horizon=N,
        cost=(
            LSQ("pos", states=("px",), weight="w_pos", reference="ref", stages=slice(1, None)),
            LSQ("mixed", states=("th",), inputs=("om",), weight=0.3, stages=slice(0, N, 2)),
            LSQ("effort", inputs=("a",), weight=0.05),
            LSQ("rate", inputs=("a", "om"), weight="w_rate", rate=True, previous="u_prev"),
        ),
        constraints=(Box("accel", inputs=("a",), lower=-2.0, upper=2.0),),
        parameters=(
            Parameter("w_pos", 1.0, kind="learnable", shape=(N, 1)),
            Parameter("ref", 0.5, kind="learnable", shape=(N, 1)),
            Parameter("w_rate", 0.2, kind="learnable"),
            Parameter("u_prev", (0.0, 0.0), kind="learnable", shape=(2,)),
        ),
    )


def _inputs(batch: int = 5):
    gen = torch.Generator().manual_seed(3)
    x0 = torch.randn(batch, 3, generator=gen, dtype=F64) * 0.5
    theta = {
        "w_pos": 0.5 + torch.rand(batch, N, 1, generator=gen, dtype=F64),
        "ref": torch.randn(batch, N, 1, generator=gen, dtype=F64),
        "w_rate": 0.1 + torch.rand(batch, generator=gen, dtype=F64),
        "u_prev": torch.randn(batch, 2, generator=gen, dtype=F64),
    }
    return x0, theta


def _condensed(mpc, x0, theta, fast: bool):
    x0 = x0.clone().requires_grad_(True)
    theta = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
    with fast_paths(fast):
        xr, p = mpc.resolve(x0, theta)
        xbar, ubar = mpc.linearization_point(xr, p, None)
        gen = torch.Generator().manual_seed(1)
        ubar = ubar + 0.3 * torch.randn(ubar.shape, generator=gen, dtype=F64)
        qp = mpc.condense(xr, xbar.detach(), ubar.detach(), p)
    return qp, x0, theta


def test_the_kernel_equals_the_torch_path_in_values_and_gradients(monkeypatch):
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0, theta = _inputs()
    used = []
    inner = condense_module._CostKernel.apply

    def counted(*args):
        used.append(1)
        return inner(*args)

    monkeypatch.setattr(condense_module._CostKernel, "apply", counted)
    gathered = []
    inner_rows = condense_module.cost_rows

    def rows(*args):
        out = inner_rows(*args)
        gathered.append(out is not None)
        return out

    monkeypatch.setattr(condense_module, "cost_rows", rows)
    fast, xf, tf = _condensed(mpc, x0, theta, True)
    assert used and gathered == [True]  # the kernel built this one, from one gather node
    used.clear()
    slow, xs, ts = _condensed(mpc, x0, theta, False)
    assert not used  # and the torch path that one
    torch.testing.assert_close(fast.H, slow.H, rtol=0, atol=1e-12)
    torch.testing.assert_close(fast.g, slow.g, rtol=0, atol=1e-12)
    gen = torch.Generator().manual_seed(7)
    dH = torch.randn(fast.H.shape, generator=gen, dtype=F64)
    dg = torch.randn(fast.g.shape, generator=gen, dtype=F64)
    leaves_f, leaves_s = [xf, *tf.values()], [xs, *ts.values()]
    grads_f = torch.autograd.grad(
        (fast.H * dH).sum() + (fast.g * dg).sum(), leaves_f, retain_graph=True
    )
    grads_s = torch.autograd.grad(
        (slow.H * dH).sum() + (slow.g * dg).sum(), leaves_s, retain_graph=True
    )
    for name, a, b in zip(["x0", *theta], grads_f, grads_s, strict=True):
        assert b.abs().max() > 1e-3, name  # every input moves the cost
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12, msg=name)
    # only H taking a gradient (g's None), and only g
    (a,) = torch.autograd.grad((fast.H * dH).sum(), [tf["w_rate"]], retain_graph=True)
    (b,) = torch.autograd.grad((slow.H * dH).sum(), [ts["w_rate"]], retain_graph=True)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    (a,) = torch.autograd.grad((fast.g * dg).sum(), [tf["ref"]])
    (b,) = torch.autograd.grad((slow.g * dg).sum(), [ts["ref"]])
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_the_layers_answers_and_gradients_are_the_torch_paths():
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0, theta = _inputs()
    out = []
    for fast in (True, False):
        xr = x0.clone().requires_grad_(True)
        th = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
        with fast_paths(fast):
            res = mpc(xr, th)
            grads = torch.autograd.grad(res.u.sum(), [xr, *th.values()])
        out.append((res.u.detach(), grads))
    torch.testing.assert_close(out[0][0], out[1][0], rtol=0, atol=1e-10)
    for a, b in zip(out[0][1], out[1][1], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_the_kernel_is_not_used_where_G_needs_a_gradient(monkeypatch):
    from lmpcil.mpc.config import MapGradient

    mpc = LinearizedMPC(problem(), LayerConfig(grad=MapGradient()))

    inner = condense_module._CostKernel.apply
    calls = []

    def checked(*args):  # (ws, rs, wu, ru, Gf, cp): the no-grad SQP iterations may use it
        assert not args[4].requires_grad, "the kernel ran on a G that needs a gradient"
        calls.append(1)
        return inner(*args)

    monkeypatch.setattr(condense_module._CostKernel, "apply", checked)
    x0, theta = _inputs(2)
    th = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
    res = mpc(x0, th)
    (g,) = torch.autograd.grad(res.u.sum(), [th["ref"]])
    assert torch.isfinite(g).all() and g.abs().max() > 0


def test_only_x0_taking_a_gradient_leaves_the_weights_out_of_the_backward():
    """Parameters without a gradient and ``x0`` with one: the rows' weights take none (no
    factored Hessian is kept for the KKT backward, ``H`` takes no gradient), and the
    gradient in ``x0`` is the torch path's."""
    mpc = LinearizedMPC(problem(), LayerConfig())
    x0, theta = _inputs()
    out = []
    for fast in (True, False):
        xr = x0.clone().requires_grad_(True)
        with fast_paths(fast):
            xs, p = mpc.resolve(xr, theta)
            xbar, ubar = mpc.linearization_point(xs, p, None)
            qp = mpc.condense(xs, xbar.detach(), ubar.detach(), p)
            (gx,) = torch.autograd.grad((qp.g * qp.g).sum(), xr)
        out.append((qp, gx))
    fast_qp, slow_qp = out[0][0], out[1][0]
    assert fast_qp.hess is None and not fast_qp.H.requires_grad
    torch.testing.assert_close(fast_qp.g, slow_qp.g, rtol=0, atol=1e-12)
    torch.testing.assert_close(out[0][1], out[1][1], rtol=0, atol=1e-12)
    assert float(out[0][1].abs().max()) > 0
