"""The torch-native batched QP solver, the warm-started active set and the state elimination.

* ``solver="torch"`` (batched Mehrotra interior point, :mod:`lmpcil.mpc.backends.torch_ipm`),
  polished, equals DAQP to 1e-9 on the benchmark's states; infeasible instances are detected
  and reported with rows; its gradients equal the DAQP path's.
* Warm active set: along a full closed-loop lap the previous step's active set, shifted by one
  stage, is certified by the polish alone at almost every step, with the same solutions as a
  cold solve of the same QP.
* The forward recursion and the block-triangular solve eliminate the states identically.
* CUDA: the same tests on a GPU where one exists (skipped otherwise).
"""

from __future__ import annotations

import pytest
import torch
from conftest import F64

from lmpcil.errors import InfeasibleError
from lmpcil.mpc import LayerConfig
from lmpcil.mpc.backends import make_backend
from lmpcil.mpc.backends.torch_ipm import ipm_solve
from lmpcil.mpc.condense import eliminate_states_block, eliminate_states_recursive
from lmpcil.mpc.qp import kkt_solve
from lmpcil.paper import TH, D
from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig
from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization
from lmpcil.problems.seeded import LEARNABLE
from lmpcil.problems.seeded import seeded_batch as lane_batch
from lmpcil.vehicle import NonlinearPlant, VehicleParams

DEVICES = [
    "cpu",
    pytest.param(
        "cuda",
        marks=pytest.mark.skipif(
            not torch.cuda.is_available(), reason="no CUDA GPU on this machine"
        ),
    ),
]


def _bench_qp(track, batch, device="cpu"):
    problem = lane_batch(track, batch, seed=batch)
    mpc = QPMPC(
        track,
        config=LaneKeepingConfig(layer=LayerConfig(solver="daqp")),
        parametrization=Parametrization(learnable=LEARNABLE),
    )
    x0, p = mpc.resolve(problem.x0, problem.theta)
    xbar, ubar = mpc.linearization_point(x0, p)
    qp = mpc.condense(x0, xbar, ubar, p)
    return [t.detach().to(device) for t in (qp.H, qp.g, qp.C, qp.lower, qp.upper)]


@pytest.mark.parametrize("batch", [1, 10, 128])
def test_torch_solver_equals_daqp_on_bench_states(track, batch):
    H, g, C, lo, up = _bench_qp(track, batch)
    v_t, _, info_t = kkt_solve(make_backend("torch"), H, g, C, lo, up)
    v_d, _, info_d = kkt_solve(make_backend("daqp"), H, g, C, lo, up)
    assert info_t.status == ["solved"] * batch and info_d.status == ["solved"] * batch
    assert float((v_t - v_d).abs().max()) < 1e-9
    assert torch.equal(info_t.at_upper, info_d.at_upper)
    assert torch.equal(info_t.at_lower, info_d.at_lower)
    if batch == 128:
        assert info_t.at_upper.any() or info_t.at_lower.any()


@pytest.mark.parametrize("device", DEVICES)
def test_ipm_runs_on_the_tensors_device(track, device):
    H, g, C, lo, up = _bench_qp(track, 10, device)
    sol = ipm_solve(H, g, C, lo, up)
    assert sol.v.device.type == device and sol.converged.all()
    v, _, info = kkt_solve(make_backend("torch"), H, g, C, lo, up)
    assert v.device.type == device and info.status == ["solved"] * 10


def test_torch_solver_reports_infeasibility_with_rows(track):
    x0 = torch.zeros(3, 6, dtype=F64)
    x0[:, 2] = torch.tensor([100.0, 300.0, 600.0], dtype=F64)
    x0[1, D], x0[1, TH] = 2.2, 0.2  # 5 cm from the edge, heading out
    mpc = QPMPC(track, config=LaneKeepingConfig(layer=LayerConfig(solver="torch")))
    with pytest.raises(InfeasibleError) as info:
        mpc(x0, {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0})
    assert info.value.batch_index == 1
    assert any(r.startswith("lane") for r in info.value.rows)


def test_torch_solver_gradients_equal_daqp_path(track):
    problem = lane_batch(track, 16, seed=3)
    grads = []
    for solver in ("torch", "daqp"):
        mpc = QPMPC(
            track,
            config=LaneKeepingConfig(layer=LayerConfig(solver=solver)),
            parametrization=Parametrization(learnable=LEARNABLE),
        )
        theta = problem.theta.clone().requires_grad_(True)
        res = mpc(problem.x0, theta)
        lane = res.info.active_lane.any(-1)
        assert lane.any() and not lane.all()  # some elements ride the lane edge, some do not
        (gr,) = torch.autograd.grad(problem.loss(res.u0), theta)
        grads.append(gr)
    assert float((grads[0] - grads[1]).abs().max()) < 1e-9


@pytest.mark.parametrize("solver", ["osqp", "torch"])
def test_warm_active_set_along_a_full_lap(track, solver):
    """Almost every step is solved by the shifted active set alone; same answers as cold."""
    plant = NonlinearPlant(VehicleParams(), track)
    warm = QPMPC(track, config=LaneKeepingConfig(layer=LayerConfig(solver=solver)))
    x = torch.zeros(1, 6, dtype=F64)
    x[0, 2], x[0, D] = 0.0, 1.2
    xp = plant.initial_state(x)
    theta = {"W_d": 1.0, "dbar": -0.5, "W_th": 1.0, "W_dd": 1.0}
    steps = int(track.length / VehicleParams().vx / 0.1) + 1
    by, start = [], None
    with torch.no_grad():
        for k in range(steps):
            x = plant.observe(xp)
            res = warm(x, theta, warm=start)
            start = res.warm
            by.append(res.info.solved_by[0])
            if k % 50 == 0:  # the same QP solved cold: the same, certified answer
                x0, p = warm.resolve(x, theta)
                qp = warm.condense(x0, *res.info.linearization, p)
                v, _, info = kkt_solve(make_backend("daqp"), qp.H, qp.g, qp.C, qp.lower, qp.upper)
                assert info.status == ["solved"]
                assert float((v[:, :20] - res.u[:, :, 0]).abs().max()) < 1e-10
            xp = plant.step(xp, res.u0)
    assert float(plant.observe(xp)[0, 2]) > 1150.0  # a full lap (s wraps at 1200 m)
    share = by.count("warm_active_set") / len(by)
    assert share > 0.9, share
    assert by[0] == "solver"


@pytest.mark.parametrize("batch", [1, 7, 8, 64])
def test_recursive_and_block_elimination_agree(batch):
    g = torch.Generator().manual_seed(batch)
    n, nx, nu = 12, 5, 2
    a = torch.eye(nx, dtype=F64) + 0.3 * torch.randn(batch, n, nx, nx, generator=g, dtype=F64)
    bm = torch.randn(batch, n, nx, nu, generator=g, dtype=F64)
    c = torch.randn(batch, n, nx, generator=g, dtype=F64)
    x0 = torch.randn(batch, nx, generator=g, dtype=F64)
    z1, g1 = eliminate_states_block(x0, a, bm, c)
    z2, g2 = eliminate_states_recursive(x0, a, bm, c)
    torch.testing.assert_close(z2, z1, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g2, g1, rtol=1e-12, atol=1e-12)
    # and both are the affine map of the linear dynamics
    u = torch.randn(batch, n * nu, generator=g, dtype=F64)
    xs = [x0]
    for k in range(n):
        xs.append(
            (a[:, k] @ xs[-1].unsqueeze(-1)).squeeze(-1)
            + (bm[:, k] @ u[:, k * nu : (k + 1) * nu].unsqueeze(-1)).squeeze(-1)
            + c[:, k]
        )
    pred = z2 + (g2 @ u.unsqueeze(1).unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(pred, torch.stack(xs, 1), rtol=1e-10, atol=1e-10)


def test_interior_point_stopped_early_is_not_called_infeasible():
    """Only a Farkas direction proves infeasibility; an unfinished solve goes to the polish."""
    H = torch.eye(1, dtype=F64).expand(1, 1, 1)
    g = torch.full((1, 1), -10.0, dtype=F64)
    C = torch.eye(1, dtype=F64).expand(1, 1, 1)
    lo, up = torch.full((1, 1), -1.0, dtype=F64), torch.full((1, 1), 1.0, dtype=F64)
    sol = ipm_solve(H, g, C, lo, up, max_iter=2)
    assert not bool(sol.converged[0]) and not bool(sol.infeasible[0])
    from lmpcil.mpc.backends.torch_ipm import TorchIPMBackend

    v, _, info = kkt_solve(TorchIPMBackend(max_iter=2), H, g, C, lo, up)
    assert info.status == ["solved"] and float(v[0, 0]) == pytest.approx(1.0, abs=1e-14)
