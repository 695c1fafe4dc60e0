"""The warm closed-loop step in NumPy (:func:`lmpcil.mpc.warm_step.warm_step`) on the paper's
lane keeping: along closed loops of the Pacejka plant (a start near the lane's edge, the
steering limits met) its answers are the general path's step by step, to round-off, and it
serves the warm calls; a soft lane is left to the general path. The mechanism on a declared
problem: ``tests/mpc/test_warm_step.py``."""

from __future__ import annotations

import pytest
import torch
from _warm_served import served as served_calls
from conftest import F64

from lmpcil import QPMPC, LaneKeepingConfig
from lmpcil.mpc import Parametrization
from lmpcil.paper import NX, D
from lmpcil.vehicle import NonlinearPlant, VehicleParams

pytest.importorskip("numba")

LEARN = ("W_d", "dbar", "W_th", "W_dd")


def _loop(mpc, track, fast: bool, steps: int = 60):
    mpc._warm_step = fast
    plant = NonlinearPlant(VehicleParams(), track, dt=mpc.config.dt)
    x = torch.zeros(2, NX, dtype=F64)
    x[:, D] = torch.tensor([1.4, -1.2], dtype=F64)  # near the lane's edges
    xp = plant.initial_state(x)
    theta = torch.tensor([[1.0, 0.0, 1.0, 0.2], [3.0, 0.5, 0.5, 1.0]], dtype=F64)
    warm, out = None, []
    with torch.no_grad():
        for _ in range(steps):
            res = mpc(plant.observe(xp), theta, warm=warm)
            out.append(res)
            warm = res
            xp = plant.step(xp, res.u0)
    return out


@pytest.mark.parametrize("soft", [False, True])
def test_a_lap_segment_is_the_general_paths_step_by_step(monkeypatch, track, soft):
    cfg = LaneKeepingConfig(lane_width=4.0, horizon=20, soft=soft)
    mpc = QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARN))
    served = served_calls(monkeypatch)
    fast = _loop(mpc, track, True)
    slow = _loop(mpc, track, False)
    if soft:
        assert not any(served)
    else:  # every warm call whose shifted set the polish certifies for the whole batch
        certified = [all(by == "warm_active_set" for by in r.info.solved_by) for r in slow]
        assert served[: len(fast)] == certified and sum(served) >= 40
    assert any(bool(a.any()) for r in slow for a in r.info.active.values())
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a.u, b.u, rtol=0, atol=1e-11)
        torch.testing.assert_close(a.x, b.x, rtol=0, atol=1e-10)
        assert a.info.status == b.info.status and a.info.solved_by == b.info.solved_by
        for name in b.info.active:
            assert torch.equal(a.info.active[name], b.info.active[name]), name
        torch.testing.assert_close(a.info.kkt_error, b.info.kkt_error, rtol=0, atol=1e-11)
