"""``LayerConfig(grad="map")`` on the declared problems of :mod:`lmpcil.problems`: the kinematic
car (a nonlinear comfort row, CasADi or torch.func Jacobians) and the paper's problem (analytic
Jacobians), against central differences of the layer's own output and against the NLP layer,
at points where constraints are active. The pendulum's: ``tests/mpc/test_whole_map.py``."""

from __future__ import annotations

import pytest
import torch
from _gradcheck import fd_gradient, gradient, rel_error
from conftest import F64

from lmpcil.mpc import LayerConfig, LinearizedMPC


# ---------------------------------------------------------------------------- kinematic car
@pytest.fixture(scope="module")
def car():
    from lmpcil.problems.kinematic_car import kinematic_car_problem
    from lmpcil.road import paper_track

    n = 20
    x0 = torch.tensor(
        [
            [300.0, 1.8, 0.04, 12.0, 0.0],
            [100.0, 0.0, 0.0, 18.0, 0.0],
            [600.0, -0.5, 0.02, 16.0, 0.026],
            [820.0, 0.3, 0.0, 12.0, 0.0],
        ],
        dtype=F64,
    )
    theta = torch.tensor([[2.0, 2.6], [1.0, 0.0], [1.0, -1.0], [0.5, 0.5]], dtype=F64)
    v_ref = torch.tensor([12.0, 8.0, 16.0, 12.0], dtype=F64).view(4, 1, 1).expand(4, n, 1)
    runtime = {"v_ref": v_ref.clone(), "a_prev": torch.zeros(4, 1, dtype=F64)}
    w = torch.randn(4, n, 2, generator=torch.Generator().manual_seed(0), dtype=F64)

    def loss(res):
        return (res.u * w).sum(dim=(1, 2)) + res.x[..., 1].pow(2).sum(1)

    return kinematic_car_problem(paper_track(), horizon=n), x0, theta, runtime, loss


@pytest.mark.parametrize("sqp", [False, True], ids=["rti", "sqp"])
def test_kinematic_car_mapgradient(car, sqp):
    problem, x0, theta, runtime, loss = car
    cfg = {"sqp_iters": 50, "sqp_tol": 1e-11} if sqp else {}
    mpc = LinearizedMPC(problem, LayerConfig(grad="map", **cfg))
    g, res = gradient(mpc, loss, x0, theta, runtime)
    for name in ("lane", "accel", "comfort"):  # active somewhere, inactive elsewhere
        assert res.info.active[name].any() and not res.info.active[name].all(), name
    assert rel_error(g, fd_gradient(mpc, loss, x0, theta, runtime)) < 1e-6
    if sqp:
        pytest.importorskip("casadi")
        from lmpcil.mpc.nlp import NLPMPC

        gn, _ = gradient(NLPMPC(problem), loss, x0, theta, runtime)
        assert rel_error(g, gn) < 1e-6


# ---------------------------------------------------------------------------- paper's problem
@pytest.mark.parametrize("sqp", [False, True], ids=["rti", "sqp"])
def test_paper_problem_map_gradient_with_the_lane_active(sqp):
    from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig, LaneKeepingNLP
    from lmpcil.road import load_track

    track = load_track()
    cfg = {"sqp_iters": 50, "sqp_tol": 1e-11} if sqp else {}
    layer = LayerConfig(grad="map", **cfg)
    mpc = QPMPC(track, config=LaneKeepingConfig(lane_width=4.5, layer=layer))
    # vy, r, s, d, th, delta; theta = W_d, dbar, W_th, W_dd
    x0 = torch.tensor(
        [[0.3, 0.05, 100.0, 1.5, 0.15, 0.0], [-0.2, 0.1, 520.0, -1.5, -0.05, 0.02]], dtype=F64
    )
    theta = torch.tensor([[10.0, 2.3, 0.2, 1.0], [1.0, -1.8, 1.0, 0.3]], dtype=F64)
    w = torch.randn(2, 20, 1, generator=torch.Generator().manual_seed(4), dtype=F64)

    def loss(res):
        return (res.u * w).sum(dim=(1, 2)) + res.x[..., 3].pow(2).sum(1)

    g, res = gradient(mpc, loss, x0, theta)
    lane = res.info.active["lane"].flatten(1).sum(1)
    assert int(lane[0]) > 0 and int(lane[1]) == 0, lane
    scale = [1.0, 1.0, 100.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]  # s in metres along the lap
    assert rel_error(g, fd_gradient(mpc, loss, x0, theta, scale=scale)) < 1e-6
    if sqp:
        pytest.importorskip("casadi")
        nlp = LaneKeepingNLP(track, config=LaneKeepingConfig(lane_width=4.5))
        gn, _ = gradient(nlp, loss, x0, theta)
        assert rel_error(g, gn) < 1e-6
