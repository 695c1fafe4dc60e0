"""Jacobians of the declared models of :mod:`lmpcil.problems` (the paper's lane keeping, whose
Jacobians are analytic, and the kinematic car, whose are :mod:`torch.func`'s) against each other
and central differences."""

from __future__ import annotations

import torch
from _gradcheck import central_difference
from conftest import F64

from lmpcil.mpc import Dynamics
from lmpcil.mpc.linearize import autodiff_jacobians, dynamics_jacobians
from lmpcil.problems.kinematic_car import kinematic_car_problem
from lmpcil.problems.lane_keeping import lane_keeping_dynamics


def _lane_points(batch=3, n=4):
    g = torch.Generator().manual_seed(3)
    x = torch.zeros(batch, n, 6, dtype=F64)
    x[..., 0] = 0.1 * torch.randn(batch, n, generator=g, dtype=F64)
    x[..., 1] = 0.05 * torch.randn(batch, n, generator=g, dtype=F64)
    x[..., 2] = torch.rand(batch, n, generator=g, dtype=F64) * 1100 + 20
    x[..., 3] = torch.randn(batch, n, generator=g, dtype=F64)
    x[..., 4] = 0.05 * torch.randn(batch, n, generator=g, dtype=F64)
    x[..., 5] = 0.02 * torch.randn(batch, n, generator=g, dtype=F64)
    u = 0.1 * torch.randn(batch, n, 1, generator=g, dtype=F64)
    return x, u


def test_analytic_and_autodiff_jacobians_agree_and_match_finite_differences(track):
    dyn = lane_keeping_dynamics(track)
    x, u = _lane_points()
    p = {"stiffness_scale": torch.tensor([1.0, 0.9, 1.1], dtype=F64)}
    xn_a, a_a, b_a = dynamics_jacobians(dyn, x, u, p)
    auto = Dynamics(states=dyn.states, inputs=dyn.inputs, ode=dyn.ode, dt=dyn.dt)
    xn_f, a_f, b_f = dynamics_jacobians(auto, x, u, p)
    torch.testing.assert_close(xn_f, xn_a, rtol=0, atol=1e-12)
    torch.testing.assert_close(a_f, a_a, rtol=0, atol=1e-11)
    torch.testing.assert_close(b_f, b_a, rtol=0, atol=1e-11)
    # both against central differences of the torch step, at one point
    b, k = 1, 2
    pk = {"stiffness_scale": p["stiffness_scale"][b]}
    fd_a = central_difference(lambda z: auto(z, u[b, k], pk), x[b, k].clone())
    fd_b = central_difference(lambda z: auto(x[b, k], z, pk), u[b, k].clone())
    assert (a_f[b, k] - fd_a).abs().max() < 1e-7
    assert (b_f[b, k] - fd_b).abs().max() < 1e-7


def test_autodiff_jacobians_of_the_kinematic_car_match_finite_differences(track):
    pb = kinematic_car_problem(track)
    x = torch.tensor(
        [[[100.0, 0.5, 0.02, 12.0, 0.01], [400.0, -1.0, -0.03, 15.0, -0.02]]], dtype=F64
    )
    u = torch.tensor([[[0.5, 0.1], [-1.0, -0.2]]], dtype=F64)
    xn, a, b = dynamics_jacobians(pb.dynamics, x, u, {})
    for k in range(2):
        fd_a = central_difference(lambda z, k=k: pb.dynamics(z, u[0, k], {}), x[0, k].clone())
        fd_b = central_difference(lambda z, k=k: pb.dynamics(x[0, k], z, {}), u[0, k].clone())
        assert (a[0, k] - fd_a).abs().max() < 2e-7 * max(1.0, float(fd_a.abs().max()))
        assert (b[0, k] - fd_b).abs().max() < 2e-7
    comfort = pb.constraints[-1]
    h, hx, hu = autodiff_jacobians(lambda xi, ui, pi: comfort.h(xi, ui, pi, _ops()), x, u, {})
    fd = central_difference(lambda z: comfort.h(z, u[0, 0], {}, _ops()), x[0, 0].clone())
    assert (hx[0, 0] - fd).abs().max() < 1e-6
    assert hu.abs().max() == 0.0


def _ops():
    from lmpcil.mpc.ops import TORCH_OPS

    return TORCH_OPS
