"""MPC-BCO building blocks: heads, BPTT rollout with the t_s cut, gradient modes, baselines."""

import math

import pytest
import torch
from _gradcheck import central_difference

from lmpcil import QPMPC, NonlinearPlant, Parametrization, VehicleParams
from lmpcil.errors import InvalidInputError, UnknownOptionError
from lmpcil.learning import (
    ContextHead,
    IndirectHead,
    MLPPolicy,
    MPCPolicyNet,
    StaticHead,
    TrainConfig,
    Trainer,
    imitation_loss,
    inverse_softplus,
    pretrain_indirect,
    rollout,
)
from lmpcil.paper import D
from lmpcil.problems.lane_keeping import LaneKeepingConfig
from lmpcil.vehicle import FrenetBicycle

VEH = VehicleParams()


def _x0(batch=3):
    x0 = torch.zeros(batch, 6, dtype=torch.float64)
    x0[:, 2] = torch.linspace(40.0, 600.0, batch)
    x0[:, 3] = torch.linspace(-0.5, 0.5, batch)
    return x0


def test_static_head_projections_and_initial_values():
    head = StaticHead(4.5)
    vals = head.values()
    assert vals == pytest.approx({"W_d": 1.0, "W_th": 1.0, "W_dd": 1.0, "dbar": 0.0}, abs=1e-12)
    with torch.no_grad():
        head.z[:] = torch.tensor([-50.0, 3.0, 0.0, 40.0], dtype=torch.float64)
    vals = head.values()
    assert vals["W_d"] >= 0 and vals["dbar"] <= 2.25 + 1e-12 and vals["dbar"] > 2.2
    out = head(torch.zeros(5, 7, dtype=torch.float64))
    assert all(v.shape == (5,) for v in out.values())
    assert inverse_softplus(2.0) == pytest.approx(math.log(math.exp(2.0) - 1.0))
    with pytest.raises(InvalidInputError, match="inside the lane"):
        StaticHead(4.5, (1, 1, 1, 3.0))


def test_indirect_head_shape():
    head = IndirectHead()
    assert head(torch.zeros(4, 7, dtype=torch.float64))["dbar_N"].shape == (4,)
    assert sum(p.numel() for p in head.parameters()) == 7 * 50 + 50 + 50 * 50 + 50 + 50 + 1


def test_context_head_keeps_dbar_in_the_lane_and_reaches_every_parameter(track):
    """D1 with the road ahead: dbar from the curvature ahead, inside +-w/2; the gradient through
    the MPC reaches the MLP and the static weights."""
    head = ContextHead(4.5, seed=1)
    assert head.values() == pytest.approx({"W_d": 1.0, "W_th": 1.0, "W_dd": 1.0}, abs=1e-12)
    with torch.no_grad():
        head.net[-1].bias.fill_(50.0)
    chi = torch.linspace(-0.02, 0.02, 6, dtype=torch.float64).unsqueeze(-1).expand(6, 7)
    assert float(head.target(chi).max()) <= 2.25 and float(head.target(chi).min()) > 2.2
    with torch.no_grad():
        head.net[-1].bias.fill_(0.0)
    out = head(chi)
    assert set(out) == {"W_d", "W_th", "W_dd", "dbar"} and all(
        v.shape == (6,) for v in out.values()
    )
    mpc = QPMPC(track, VEH, LaneKeepingConfig(lane_width=4.5))
    pol = MPCPolicyNet(head, mpc, track)
    x0 = _x0()
    x0[:, 3] *= 0.1  # near the centreline: the first input of element 0 is off its rate limit
    u0 = pol(x0)
    # a first input at its limit has no gradient (an exact zero since the bounds are
    # eliminated from the KKT solves; round-off of 1e-17 before): one element must be inside
    assert (u0.abs() < VEH.delta_rate_max - 1e-6).any()
    u0.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in pol.parameters())
    assert float(head.z.grad.abs().sum()) > 1e-6 and float(head.net[0].weight.grad.abs().sum()) > 0
    # the SL pretraining fits the curvature-dependent offset
    target = 150.0 * chi[:, 0]  # up to 3 m: inside the lane only by the projection
    hist = pretrain_indirect(ContextHead(4.5), chi, target.clamp(-2.0, 2.0), epochs=300)
    assert hist[-1] < 0.05 * hist[0]


def _policy(track):
    mpc = QPMPC(track, VEH, LaneKeepingConfig(lane_width=4.5))
    return MPCPolicyNet(StaticHead(4.5, (1.0, 1.0, 1.0, -0.2)), mpc, track)


def test_bptt_stops_at_t_start(track):
    """States before t_s carry no graph: the loss gradient reaches only later actions."""
    plant = NonlinearPlant(VEH, track)
    pol = _policy(track)
    states = rollout(pol, plant, _x0(), steps=12, t_start=6)
    assert states.shape == (3, 13, 6)
    (early,) = torch.autograd.grad(
        states[:, :7, D].sum(), pol.head.z, allow_unused=True, retain_graph=True
    )
    (late,) = torch.autograd.grad(states[:, 7:, D].sum(), pol.head.z)
    assert early is None or early.abs().max() == 0
    assert late.abs().max() > 0


@pytest.mark.parametrize("gradient", ["plant", "model"])
def test_rollout_gradient_matches_finite_differences(gradient, track):
    """d loss / d theta through the closed loop, full BPTT (t_s = 0) so that FD compares.

    The RTI linearization point (the shifted previous solution) is a constant of each QP, so
    even through the plant the closed-loop gradient is not exact: measured 1.9e-5 relative
    here. The "model" mode replaces the plant's Jacobians by the MPC model's (2.3e-3).
    """
    plant = NonlinearPlant(VEH, track)
    model = FrenetBicycle(VEH, track)
    x0 = _x0()
    d_ref = torch.full((3, 13), -0.3, dtype=torch.float64)
    pol = _policy(track)
    loss = imitation_loss(rollout(pol, plant, x0, 12, 0, gradient, model), d_ref, 0)
    (grad,) = torch.autograd.grad(loss, pol.head.z)
    z = pol.head.z.detach().clone()

    def at(value):
        pol.head.z.copy_(value)  # under no_grad (central_difference)
        return imitation_loss(rollout(pol, plant, x0, 12, 0), d_ref, 0).item()

    fd = central_difference(at, z, 1e-6, indices=range(4))
    with torch.no_grad():
        pol.head.z.copy_(z)
    rel = ((grad - fd).norm() / fd.norm()).item()
    assert rel < (1e-4 if gradient == "plant" else 1e-2)


def test_rollout_rejects_unknown_mode_and_missing_model(track):
    plant = NonlinearPlant(VEH, track)
    with pytest.raises(UnknownOptionError, match="gradient mode"):
        rollout(_policy(track), plant, _x0(), 2, gradient="adjoint")
    with pytest.raises(InvalidInputError, match="model"):
        rollout(_policy(track), plant, _x0(), 2, gradient="model")


def test_imitation_loss_shape_check():
    with pytest.raises(InvalidInputError, match="d_ref"):
        imitation_loss(torch.zeros(2, 5, 6), torch.zeros(2, 4), 1)
    states = torch.zeros(1, 4, 6, dtype=torch.float64)
    states[0, :, D] = torch.tensor([0.0, 1.0, 2.0, 3.0])
    # t_s = 2: (2 - 0)^2 + (3 - 1)^2 = 8
    assert imitation_loss(states, torch.tensor([[0.0, 0.0, 0.0, 1.0]]), 2).item() == 8.0


def test_trainer_lowers_loss_and_keeps_best(track):
    """A few MPC-BCO steps move dbar toward a demonstrator that keeps 0.4 m right."""
    plant = NonlinearPlant(VEH, track)
    x0 = _x0(2)
    d_ref = torch.full((2, 21), -0.4, dtype=torch.float64)
    pol = _policy(track)
    trainer = Trainer(
        pol, plant, TrainConfig(epochs=3, lr=0.1, window_s=2.0, t_start_s=1.0, batch_size=2)
    )
    hist = trainer.train(x0, d_ref, x0, d_ref, progress=False)
    assert min(hist.val_loss[1:]) < hist.val_loss[0]
    assert pol.head.values()["dbar"] < -0.2
    with pytest.raises(InvalidInputError, match="samples"):
        trainer.train(x0, d_ref[:, :5], x0, d_ref[:, :5], progress=False)


def test_mlp_policy_and_pretraining(track):
    pol = MLPPolicy(track)
    u = pol(_x0())
    assert u.shape == (3, 1)
    head = IndirectHead()
    chi = torch.linspace(-0.015, 0.015, 40, dtype=torch.float64).unsqueeze(-1).expand(40, 7)
    target = -100.0 * chi[:, 2]  # inner side: left turn -> d > 0 ... sign chosen arbitrarily
    hist = pretrain_indirect(head, chi, target, epochs=200)
    assert hist[-1] < 0.05 * hist[0]


def test_indirect_policy_through_terminal_target(track):
    """Gradient reaches the MLP through the MPC's terminal target dbar_N."""
    par = Parametrization(
        learnable=("dbar_N",), fixed={"W_d": 0.0, "W_th": 1.0, "W_dd": 1.0, "W_N": 1.0}
    )
    mpc = QPMPC(track, VEH, LaneKeepingConfig(lane_width=8.0), par)
    pol = MPCPolicyNet(IndirectHead(), mpc, track)
    u = pol(_x0())
    u.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in pol.parameters())


# (the closed-loop evaluation freezing an infeasible element: tests/studies/test_evaluation.py)
