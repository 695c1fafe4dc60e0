"""Ground truth: demonstrations produced by the MPC itself are learned back by MPC-BCO.

The demonstrator is the QP-MPC with known cost parameters driving its own model
(:class:`lmpcil.plant.ModelPlant`, so the simulator gradient is exact); MPC-BCO starts from the
paper's initial values (1, 1, 1, 0). The overall weight scale is not identifiable (scaling all
weights leaves the MPC's solution unchanged), so weights are compared as ratios to ``W_d``.
"""

import pytest
import torch

from lmpcil import QPMPC, VehicleParams, load_track
from lmpcil.learning import MPCPolicyNet, StaticHead, TrainConfig, Trainer, rollout
from lmpcil.paper import D
from lmpcil.problems.lane_keeping import LaneKeepingConfig
from lmpcil.vehicle import FrenetBicycle, ModelPlant

TRUE = {"W_d": 0.5, "W_th": 2.0, "W_dd": 1.5, "dbar": -0.4}
# Measured on the development machine: dbar -0.3998 m, W_th/W_d 3.49 (true 4, -12.8%),
# W_dd/W_d 3.09 (true 3, +2.8%), loss 1e-4 m^2 from 6.9 m^2; about 2-3 minutes.
EPOCHS, DECAY, RATIO_TOL = 80, 0.96, 0.15


@pytest.mark.slow
def test_mpc_demonstrations_are_learned_back():
    track, vehicle, w = load_track(), VehicleParams(), 4.5
    plant = ModelPlant(FrenetBicycle(vehicle, track))
    steps = 50
    x0 = torch.zeros(8, 6, dtype=torch.float64)
    x0[:, 2] = torch.tensor([60.0, 240, 330, 430, 600, 820, 1000, 1100])
    x0[:, D] = torch.tensor([1.6, -1.5, 1.2, -1.7, 1.5, -1.2, 1.0, -0.8])
    x0[:, 4] = 0.04 * torch.randn(
        8, generator=torch.Generator().manual_seed(1), dtype=torch.float64
    )
    init = (TRUE["W_d"], TRUE["W_th"], TRUE["W_dd"], TRUE["dbar"])
    demonstrator = MPCPolicyNet(
        StaticHead(w, init), QPMPC(track, vehicle, LaneKeepingConfig(lane_width=w)), track
    )
    with torch.no_grad():
        d_ref = rollout(demonstrator, plant, x0, steps)[:, :, D]
    learner = MPCPolicyNet(
        StaticHead(w), QPMPC(track, vehicle, LaneKeepingConfig(lane_width=w)), track
    )
    cfg = TrainConfig(
        epochs=EPOCHS,
        batch_size=8,
        lr=0.1,
        lr_decay=DECAY,
        window_s=steps * 0.1,
        t_start_s=0.0,
        gradient="plant",
    )
    hist = Trainer(learner, plant, cfg).train(x0, d_ref, x0, d_ref, progress=False)
    got = learner.head.values()
    assert hist.val_loss[hist.best_epoch] < 1e-2 * hist.val_loss[0]
    assert got["dbar"] == pytest.approx(TRUE["dbar"], abs=0.03)
    for name in ("W_th", "W_dd"):
        ratio, true_ratio = got[name] / got["W_d"], TRUE[name] / TRUE["W_d"]
        assert ratio == pytest.approx(true_ratio, rel=RATIO_TOL), name
