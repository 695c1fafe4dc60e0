"""The generic layer on the declared lane-keeping problem equals the specialised layer it
replaced (kept as the oracle ``tests/problems/_legacy_qpmpc.py``), on the benchmark's seeded
states.

Solutions ``u``, predictions ``x`` and gradients w.r.t. the 6 cost parameters of
``lmpcil bench`` and ``x0`` agree to 1e-10 (measured: about 1e-13 on ``u``, 2e-12 on the
``x0`` gradient), hard and soft, for batch 1, 10 and 128, and along a warm-started closed loop.
"""

from __future__ import annotations

import _legacy_qpmpc as legacy
import pytest
import torch

from lmpcil.mpc import LayerConfig
from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig
from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization
from lmpcil.problems.seeded import LEARNABLE
from lmpcil.problems.seeded import seeded_batch as lane_batch

TOL = 1e-10


def _outputs(mpc, problem):
    theta = problem.theta.clone().requires_grad_(True)
    x0 = problem.x0.clone().requires_grad_(True)
    res = mpc(x0, theta)
    loss = (res.u0 * problem.w).sum() + res.x[..., 3].pow(2).sum()
    g_theta, g_x0 = torch.autograd.grad(loss, (theta, x0))
    return res, g_theta, g_x0


@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("batch", [1, 10, 128])
def test_generic_equals_specialised_on_bench_states(track, batch, soft):
    problem = lane_batch(track, batch, seed=batch)
    old = legacy.QPMPC(
        track,
        config=legacy.MPCConfig(soft=soft, solver="daqp"),
        parametrization=legacy.Parametrization(learnable=LEARNABLE),
    )
    new = QPMPC(
        track,
        config=LaneKeepingConfig(soft=soft, layer=LayerConfig(solver="daqp")),
        parametrization=Parametrization(learnable=LEARNABLE),
    )
    try:
        a, ga, gxa = _outputs(old, problem)
    except legacy.InfeasibleError as exc:  # the new layer must refuse the same state
        with pytest.raises(type(exc)) as info:
            _outputs(new, problem)
        assert info.value.batch_index == exc.batch_index and info.value.rows == exc.rows
        return
    b, gb, gxb = _outputs(new, problem)
    if batch == 128 and not soft:
        assert a.info.active_lane.any() and not a.info.active_lane.all()
    for x, y in ((a.u.detach(), b.u.detach()), (a.x.detach(), b.x.detach()), (ga, gb), (gxa, gxb)):
        assert float((x - y).abs().max()) <= TOL * max(1.0, float(x.abs().max()))
    assert torch.equal(a.info.active_lane, b.info.active_lane)
    assert torch.equal(a.info.active_steer, b.info.active_steer)
    assert torch.equal(a.info.active_rate, b.info.active_rate)
    assert float((a.info.slack - b.info.slack).abs().max()) <= TOL
    assert a.info.status == b.info.status


def test_generic_equals_specialised_along_a_warm_closed_loop(track):
    from lmpcil.vehicle import NonlinearPlant, VehicleParams

    plant = NonlinearPlant(VehicleParams(), track)
    old, new = legacy.QPMPC(track), QPMPC(track)
    x = torch.zeros(1, 6, dtype=torch.float64)
    x[0, 2], x[0, 3] = 200.0, 1.0
    xp = plant.initial_state(x)
    theta = {"W_d": 1.0, "dbar": -0.3, "W_th": 1.0, "W_dd": 1.0}
    warm = None  # the legacy layer keeps its warm start; the new one takes it explicitly
    with torch.no_grad():
        for _ in range(60):
            x = plant.observe(xp)
            res = new(x, theta, warm=warm)
            ua, ub, warm = old(x, theta).u, res.u, res.warm
            assert float((ua - ub).abs().max()) <= TOL
            xp = plant.step(xp, ub[:, 0])
