"""Every no-autograd fast path at once against torch alone (``with fast_paths(False)``).

The fast paths are the NumPy and numba kernels of the paper's model and of the Pacejka plant,
CasADi-evaluated Jacobians of declared models, the NumPy elimination, polish, reduced KKT solves
and optimality check. With them off everything runs in torch, as on a GPU. A closed loop, a
batch with constraints active and a gradient give the same numbers to 1e-12 either way.
"""

from __future__ import annotations

import torch
from conftest import F64

from lmpcil.mpc import LayerConfig, LinearizedMPC
from lmpcil.mpc.ops import fast_paths, numpy_fast_path
from lmpcil.problems.kinematic_car import kinematic_car_problem
from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig
from lmpcil.problems.seeded import seeded_batch as lane_batch
from lmpcil.road import paper_track
from lmpcil.vehicle import NonlinearPlant, VehicleParams


def test_the_switch():
    a = torch.zeros(2, dtype=F64)
    assert numpy_fast_path(a)
    with fast_paths(False):
        assert not numpy_fast_path(a)
        with fast_paths(True):
            assert numpy_fast_path(a)
        assert not numpy_fast_path(a)
    assert numpy_fast_path(a)


def _closed_loop(mpc, plant, x0, theta, steps):
    xp, warm, us = plant.initial_state(x0), None, []
    with torch.no_grad():
        for _ in range(steps):
            res = mpc(plant.observe(xp), theta, warm=warm)
            warm = res.warm
            us.append(res.u)
            xp = plant.step(xp, res.u0)
    return torch.stack(us), xp


def test_paper_problem_closed_loop_batch_and_gradient_equal_torch():
    track = paper_track()
    mpc = QPMPC(track, config=LaneKeepingConfig(lane_width=4.5))
    plant = NonlinearPlant(VehicleParams(), track)
    x0 = torch.tensor([[0.0, 0.0, 50.0, 1.2, 0.02, 0.0]], dtype=F64)
    theta = torch.tensor([[1.0, 1.8, 1.0, 1.0]], dtype=F64)
    fast = _closed_loop(mpc, plant, x0, theta, 15)
    with fast_paths(False):
        slow = _closed_loop(mpc, plant, x0, theta, 15)
    assert float((fast[0] - slow[0]).abs().max()) < 1e-12
    assert float((fast[1] - slow[1]).abs().max()) < 1e-12

    prob = lane_batch(track, 16, seed=4)
    th = prob.theta[:, :4].contiguous()
    out = {}
    for enabled in (True, False):
        with fast_paths(enabled):
            t = th.clone().requires_grad_(True)
            res = mpc(prob.x0, t)
            (g,) = torch.autograd.grad(prob.loss(res.u0), t)
            out[enabled] = (res.u.detach(), g, res.info.active["lane"])
    assert out[True][2].any()  # the lane is active somewhere in this batch
    assert torch.equal(out[True][2], out[False][2])
    assert float((out[True][0] - out[False][0]).abs().max()) < 1e-12
    assert torch.allclose(out[True][1], out[False][1], rtol=1e-10, atol=1e-12)
    # the plan's states and their gradient (in theta and in x0) through x = z + G U
    grads = {}
    for enabled in (True, False):
        with fast_paths(enabled):
            t, x0 = th.clone().requires_grad_(True), prob.x0.clone().requires_grad_(True)
            res = mpc(x0, t)
            loss = (res.x[:, 1:, 3] ** 2).sum() + (res.x[:, -1, 1] * res.x[:, 5, 4]).sum()
            grads[enabled] = (res.x.detach(), *torch.autograd.grad(loss, (t, x0)))
    for a, b in zip(grads[True], grads[False], strict=True):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)
    assert float(grads[True][2].abs().max()) > 0


def test_kinematic_car_equals_torch():
    problem = kinematic_car_problem(paper_track(), horizon=20)
    mpc = LinearizedMPC(problem, LayerConfig())
    x0 = torch.tensor([[300.0, 1.8, 0.04, 12.0, 0.0], [600.0, -0.5, 0.02, 16.0, 0.026]], dtype=F64)
    theta = torch.tensor([[2.0, 2.6], [1.0, -1.0]], dtype=F64)
    runtime = {"v_ref": torch.full((2, 20, 1), 12.0, dtype=F64), "a_prev": torch.zeros(2, 1)}
    runtime["a_prev"] = runtime["a_prev"].to(F64)
    with torch.no_grad():
        fast = mpc(x0, theta, runtime)
        with fast_paths(False):
            slow = mpc(x0, theta, runtime)
    assert fast.info.active["comfort"].any() or fast.info.active["lane"].any()
    assert float((fast.u - slow.u).abs().max()) < 1e-12
