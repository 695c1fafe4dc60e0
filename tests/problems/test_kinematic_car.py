"""The second instance: a kinematic car with speed as a state, two inputs and a nonlinear
comfort row, every Jacobian by torch.func (lmpcil.problems.kinematic_car).

* Gradients of the layer against central finite differences, at a batch where the lane, the
  acceleration limit and the nonlinear comfort row are active for some stages and not others
  (asserted). For ``theta`` the finite differences run through the layer itself (reset before
  each evaluation: the cold linearization point does not depend on ``theta``); for ``x0`` they
  run through the condensed QP at a fixed linearization point (the layer treats that point as a
  constant, see :mod:`lmpcil.mpc.layer`).
* A closed loop on a finer simulator (the same model, 4 RK4 substeps).
* Ground truth: closed-loop demonstrations made by this MPC with a known lateral weight are
  learned back by backpropagation through time, from a wrong initial weight.
"""

from __future__ import annotations

import math

import pytest
import torch
from _gradcheck import central_difference
from conftest import F64

from lmpcil.mpc import Dynamics, LayerConfig, LinearizedMPC
from lmpcil.mpc.backends import make_backend
from lmpcil.mpc.qp import kkt_solve
from lmpcil.problems.kinematic_car import D, V, kinematic_car_problem

N = 20


def _batch():
    # s, d, th, v, delta: near the left edge heading out (lane), braking hard from 18 m/s to
    # 8 m/s (accel), cornering at the comfort limit (comfort), and a quiet one.
    x0 = torch.tensor(
        [
            [300.0, 1.8, 0.04, 12.0, 0.0],
            [100.0, 0.0, 0.0, 18.0, 0.0],
            [600.0, -0.5, 0.02, 16.0, 0.026],
            [820.0, 0.3, 0.0, 12.0, 0.0],
        ],
        dtype=F64,
    )
    theta = {
        "W_d": torch.tensor([2.0, 1.0, 1.0, 0.5], dtype=F64),
        "d_ref": torch.tensor([2.6, 0.0, -1.0, 0.5], dtype=F64),
    }
    v_ref = torch.tensor([12.0, 8.0, 16.0, 12.0], dtype=F64).view(4, 1, 1).expand(4, N, 1)
    runtime = {"v_ref": v_ref.clone(), "a_prev": torch.zeros(4, 1, dtype=F64)}
    return x0, theta, runtime


def _layer(track, **cfg):
    return LinearizedMPC(kinematic_car_problem(track, horizon=N), LayerConfig(solver="daqp", **cfg))


def test_constraints_active_at_the_test_batch_and_solution_certified(track):
    mpc = _layer(track)
    x0, theta, runtime = _batch()
    res = mpc(x0, theta, runtime)
    assert res.info.status == ["solved"] * 4
    act = res.info.active
    for name in ("lane", "accel", "comfort"):
        assert act[name].any(), name
        assert not act[name].all(), name
    assert not act["comfort"][3].any() and not act["lane"][3].any()
    assert res.u.shape == (4, N, 2) and res.x.shape == (4, N + 1, 5)


def test_theta_gradients_match_central_differences(track):
    mpc = _layer(track)
    x0, theta, runtime = _batch()
    w = torch.randn(4, N, 2, generator=torch.Generator().manual_seed(0), dtype=F64)
    th = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
    mpc.reset()
    res = mpc(x0, th, runtime)
    loss = (res.u * w).sum() + res.x[..., D].pow(2).sum()
    grads = torch.autograd.grad(loss, list(th.values()))
    worst = 0.0
    for name, g in zip(theta, grads, strict=True):

        def cold(value, name=name):
            mpc.reset()
            r = mpc(x0, {**theta, name: value}, runtime)
            return float((r.u * w).sum() + r.x[..., D].pow(2).sum())

        fd = central_difference(cold, theta[name], 1e-6)  # each element alone
        worst = max(worst, float(((fd - g).abs() / fd.abs().clamp(min=1.0)).max()))
    assert worst < 1e-6, worst


def test_x0_gradient_matches_central_differences_at_a_fixed_linearization(track):
    mpc = _layer(track)
    x0, theta, runtime = _batch()
    x0c, p = mpc.resolve(x0, theta, runtime)
    xbar, ubar = mpc.linearization_point(x0c, p)
    backend = make_backend("daqp")
    w = torch.randn(4, N * 2, generator=torch.Generator().manual_seed(1), dtype=F64)

    def f(x):
        qp = mpc.condense(x, xbar, ubar, p)
        v, _, info = kkt_solve(backend, qp.H, qp.g, qp.C, qp.lower, qp.upper)
        assert info.status == ["solved"] * 4
        return (v[:, : N * 2] * w).sum()

    xg = x0.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(f(xg), xg)
    fd = central_difference(f, x0, 1e-6).reshape(x0.shape)  # each entry alone
    rel = float((g - fd).abs().max() / fd.abs().max())
    assert rel < 1e-6, rel


def _simulator(track):
    """The same kinematic model with 4 RK4 substeps per 0.1 s (a finer integration)."""
    dyn = kinematic_car_problem(track).dynamics
    return Dynamics(dyn.states, dyn.inputs, ode=dyn.ode, dt=dyn.dt, substeps=4)


def closed_loop(mpc, sim, x0, theta, v_ref: float, steps: int):
    """Closed-loop states (B, T+1, 5) and inputs (B, T, 2); a_prev fed back each step."""
    batch = x0.shape[0]
    xs, us = [x0], []
    a_prev = torch.zeros(batch, 1, dtype=F64)
    vr = torch.full((batch, N, 1), v_ref, dtype=F64)
    mpc.reset()
    for _ in range(steps):
        res = mpc(xs[-1], theta, {"v_ref": vr, "a_prev": a_prev})
        u = res.u0
        us.append(u)
        a_prev = u[:, :1].detach()
        xs.append(sim(xs[-1], u, {}))
    return torch.stack(xs, 1), torch.stack(us, 1)


def test_closed_loop_on_a_finer_simulator_keeps_lane_speed_and_comfort(track):
    mpc = _layer(track, solver_options={})
    sim = _simulator(track)
    x0 = torch.tensor([[250.0, 1.0, 0.0, 10.0, 0.0], [560.0, -1.5, 0.02, 14.0, 0.0]], dtype=F64)
    theta = {"W_d": 1.0, "d_ref": 0.0}
    with torch.no_grad():
        x, u = closed_loop(mpc, sim, x0, theta, v_ref=14.0, steps=120)
    assert (x[..., D].abs() <= 2.25 + 1e-3).all()
    assert x[:, -1, D].abs().max() < 0.3  # converged towards the centerline
    assert (x[:, -20:, V] - 14.0).abs().max() < 0.3
    a_lat = x[:, 1:, V] ** 2 * torch.tan(x[:, 1:, 4]) / 2.39
    assert a_lat.abs().max() <= 3.0 + 0.05  # comfort held (finer simulator: small excess)
    assert (u[..., 0] <= 2.0 + 1e-9).all() and (u[..., 0] >= -4.0 - 1e-9).all()
    assert (x[:, -1, 0] - x0[:, 0]).min() > 150  # it drove on (about 14 m/s for 12 s)


@pytest.mark.slow
def test_lateral_weight_is_learned_back_from_its_own_demonstrations(track):
    """Demonstrations with W_d = 3 (W_th = 1); the learner starts at W_d = 0.5."""
    true_w, steps = 3.0, 30
    sim = kinematic_car_problem(track).dynamics
    x0 = torch.tensor(
        [
            [100.0, 1.5, 0.0, 12.0, 0.0],
            [400.0, -1.2, 0.01, 13.0, 0.0],
            [700.0, 0.8, -0.02, 11.0, 0.0],
            [900.0, -1.8, 0.0, 12.0, 0.0],
        ],
        dtype=F64,
    )
    demo_mpc = _layer(track)
    with torch.no_grad():
        x_demo, _ = closed_loop(demo_mpc, sim, x0, {"W_d": true_w, "d_ref": 0.0}, 12.0, steps)
    learner = _layer(track)
    z = torch.tensor(math.log(math.expm1(0.5)), dtype=F64, requires_grad=True)
    # One scalar with exact gradients: L-BFGS with a strong-Wolfe line search.
    opt = torch.optim.LBFGS(
        [z],
        lr=1.0,
        max_iter=25,
        line_search_fn="strong_wolfe",
        tolerance_grad=1e-12,
        tolerance_change=1e-14,
    )
    losses, trace = [], []

    def closure():
        opt.zero_grad()
        w_d = torch.nn.functional.softplus(z).expand(4)
        x, _ = closed_loop(learner, sim, x0, {"W_d": w_d, "d_ref": 0.0}, 12.0, steps)
        loss = (x[..., D] - x_demo[..., D]).pow(2).mean()
        loss.backward()
        losses.append(float(loss.detach()))
        trace.append(float(torch.nn.functional.softplus(z.detach())))
        return loss

    opt.step(closure)
    got = float(torch.nn.functional.softplus(z.detach()))
    assert min(losses) < 1e-3 * losses[0], (losses[0], min(losses))
    print(f"W_d learned {got:.4f} (true {true_w}), loss {losses[0]:.3e} -> {losses[-1]:.3e}")
    assert got == pytest.approx(true_w, rel=1e-3), trace


@pytest.mark.parametrize("diff", ["osqp", "cvxpylayers"])
def test_reference_backends_agree_with_kkt_on_the_second_instance(track, diff):
    """OSQP's adjoint and cvxpylayers, where the acceleration limit and the comfort row are
    active (element 0 of the test batch, which rides the lane edge *and* the comfort limit, is
    left out: there both references are off by 1e-2, the upstream accuracy limit documented in
    ``tests/problems/test_lane_keeping.py::test_reference_backends_at_lane_riding_point``)."""
    x0, theta, runtime = _batch()
    keep = [1, 2, 3]
    x0 = x0[keep]
    theta = {k: v[keep] for k, v in theta.items()}
    runtime = {k: v[keep] for k, v in runtime.items()}
    grads = {}
    for name, cfg in (
        ("kkt", LayerConfig(solver="daqp")),
        (diff, LayerConfig(solver="osqp", diff=diff)),
    ):
        mpc = LinearizedMPC(kinematic_car_problem(track, horizon=N), cfg)
        th = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
        res = mpc(x0, th, runtime)
        if name == "kkt":
            assert res.info.active["accel"][0].any() and res.info.active["comfort"][1].any()
        grads[name] = (res.u.detach(), torch.autograd.grad(res.u[..., 1].sum(), list(th.values())))
    (u_k, g_k), (u_r, g_r) = grads["kkt"], grads[diff]
    assert float((u_k - u_r).abs().max()) < 1e-3
    for a, b in zip(g_k, g_r, strict=True):  # gradients of size 1e-3 .. 0.3
        assert float((a - b).abs().max()) < 1e-5
