"""Tests of lmpcil.plant: the Pacejka/actuator-lag plant and the CommonRoad MB adapter."""

from __future__ import annotations

import math

import pytest
import torch
from _gradcheck import central_difference
from conftest import F64

from lmpcil.errors import InvalidInputError
from lmpcil.road import paper_track
from lmpcil.vehicle import (
    CommonRoadPlant,
    FrenetBicycle,
    NonlinearPlant,
    VehicleParams,
    effective_understeer_gradient,
    pacejka_lateral_force,
    steady_state_response,
)
from lmpcil.vehicle.model import GRAVITY
from lmpcil.vehicle.pacejka import DELTA_ACT, DELTA_CMD

PARAMS = VehicleParams()


# --------------------------------------------------------------------------------------------
# track test doubles (analytic)
# --------------------------------------------------------------------------------------------
def _t(v) -> torch.Tensor:
    return torch.as_tensor(v, dtype=F64)


class StraightTrack:
    """The x axis as centerline: ``kappa = 0``, ``(s, d, th) = (x, y, psi)``."""

    def curvature(self, s):
        return torch.zeros_like(_t(s))

    def curvature_derivative(self, s):
        return torch.zeros_like(_t(s))

    def centerline(self, s):
        s = _t(s)
        return s, torch.zeros_like(s), torch.zeros_like(s)

    def to_cartesian(self, s, d, th=None):
        s, d = torch.broadcast_tensors(_t(s), _t(d))
        return s, d, torch.zeros_like(s) if th is None else _t(th) + torch.zeros_like(s)

    def to_frenet(self, x, y, psi=None, s_guess=None):
        th = None if psi is None else torch.remainder(_t(psi) + math.pi, 2 * math.pi) - math.pi
        return _t(x), _t(y), th


class CircleTrack:
    """A counter-clockwise (left-turn) circle of ``radius`` through the origin, heading +x."""

    def __init__(self, radius: float):
        self.radius = radius
        self.length = 2 * math.pi * radius

    def curvature(self, s):
        return torch.full_like(_t(s), 1.0 / self.radius)

    def curvature_derivative(self, s):
        return torch.zeros_like(_t(s))

    def centerline(self, s):
        phi = _t(s) / self.radius
        return self.radius * torch.sin(phi), self.radius * (1 - torch.cos(phi)), phi

    def to_cartesian(self, s, d, th=None):
        phi = _t(s) / self.radius
        rho = self.radius - _t(d)
        psi = phi + (0.0 if th is None else _t(th))
        return rho * torch.sin(phi), self.radius - rho * torch.cos(phi), psi

    def to_frenet(self, x, y, psi=None, s_guess=None):
        x, y = _t(x), _t(y)
        phi = torch.remainder(torch.atan2(x, self.radius - y), 2 * math.pi)
        d = self.radius - torch.hypot(x, self.radius - y)
        th = None
        if psi is not None:
            th = torch.remainder(_t(psi) - phi + math.pi, 2 * math.pi) - math.pi
        return phi * self.radius, d, th


def _state(vy=0.0, r=0.0, s=0.0, d=0.0, th=0.0, delta=0.0) -> torch.Tensor:
    return torch.tensor([vy, r, s, d, th, delta], dtype=F64)


def _delta_for_linear_ay(ay: float) -> float:
    """Wheel angle of a steady turn with lateral acceleration ``ay`` in the linear model."""
    return PARAMS.steady_state_steering(PARAMS.vx**2 / ay)


# --------------------------------------------------------------------------------------------
# steady cornering: the three models
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def low_ay():
    """Steady response of the three models to the wheel angle of a_y = 0.75 m/s^2 (linear)."""
    track = StraightTrack()
    delta = _delta_for_linear_ay(0.75)
    crp = CommonRoadPlant(track)
    return {
        "delta": delta,
        "model": steady_state_response(FrenetBicycle(PARAMS, track), delta),
        "plant": steady_state_response(NonlinearPlant(PARAMS, track), delta),
        "commonroad": steady_state_response(crp, delta),
        "commonroad_linear": steady_state_response(
            FrenetBicycle(crp.equivalent_params(), track), delta
        ),
    }


def test_low_ay_model_and_pacejka_plant_agree(low_ay):
    model, plant = low_ay["model"], low_ay["plant"]
    assert 0.5 < model.lateral_acceleration < 1.0
    assert model.yaw_rate == pytest.approx(PARAMS.vx / (PARAMS.vx**2 / 0.75), rel=1e-6)
    # measured: r = 0.05404 vs 0.05402 rad/s (0.05 %)
    assert plant.yaw_rate == pytest.approx(model.yaw_rate, rel=0.02)
    assert plant.lateral_acceleration == pytest.approx(model.lateral_acceleration, rel=0.02)
    assert plant.sideslip == pytest.approx(model.sideslip, rel=0.02)
    assert plant.spread < 1e-6


def test_low_ay_commonroad_agrees_loosely(low_ay):
    """CommonRoad's MB car is almost neutral-steering, so it turns ~30 % more than our car.

    Measured at delta = 0.01267 rad: r = 0.0709 rad/s (MB) vs 0.0540 (FrenetBicycle), i.e.
    +31 %; the MB's effective understeer gradient is ~0.26 deg/g against 2.5 deg/g. Against
    the linear bicycle built from the MB tire's own cornering stiffness it agrees to ~1.5 %.
    """
    model, mb, mb_linear = low_ay["model"], low_ay["commonroad"], low_ay["commonroad_linear"]
    assert mb.yaw_rate == pytest.approx(model.yaw_rate, rel=0.40)
    assert mb.yaw_rate > model.yaw_rate  # less understeer than VehicleParams
    assert mb.yaw_rate == pytest.approx(mb_linear.yaw_rate, rel=0.05)
    assert mb.lateral_acceleration == pytest.approx(PARAMS.vx * mb.yaw_rate, rel=0.02)
    k_mb = effective_understeer_gradient(low_ay["delta"], mb.yaw_rate, PARAMS.vx, 2.3927)
    assert -0.5 < math.degrees(k_mb * GRAVITY) < 1.0
    k_model = effective_understeer_gradient(
        low_ay["delta"], low_ay["model"].yaw_rate, PARAMS.vx, PARAMS.wheelbase
    )
    assert k_model == pytest.approx(PARAMS.understeer_gradient, rel=1e-4)


def test_high_ay_pacejka_plant_saturates():
    track = StraightTrack()
    delta = _delta_for_linear_ay(10.0)
    model = steady_state_response(FrenetBicycle(PARAMS, track), delta)
    plant = steady_state_response(NonlinearPlant(PARAMS, track), delta)
    assert model.lateral_acceleration > 7.0
    assert plant.lateral_acceleration < 0.9 * model.lateral_acceleration
    assert plant.lateral_acceleration <= PARAMS.mu * GRAVITY
    assert plant.yaw_rate < 0.9 * model.yaw_rate


def test_lateral_acceleration_bounded_by_friction():
    gen = torch.Generator().manual_seed(0)
    xp = torch.randn(500, 7, generator=gen, dtype=F64) * torch.tensor(
        [3.0, 1.5, 10.0, 1.0, 0.3, 0.6, 0.6], dtype=F64
    )
    plant = NonlinearPlant(PARAMS, StraightTrack())
    ay = plant.lateral_acceleration(xp)
    assert ay.shape == (500,)
    assert ay.abs().max() <= PARAMS.mu * GRAVITY * (1 + 1e-12)


def test_pacejka_small_slip_stiffness_and_peak():
    alpha = torch.zeros(1, dtype=F64, requires_grad=True)
    fz = PARAMS.axle_loads[0]
    force = pacejka_lateral_force(
        alpha, PARAMS.cf, PARAMS.mu * fz, PARAMS.pacejka_c, PARAMS.pacejka_e
    )
    (grad,) = torch.autograd.grad(force.sum(), alpha)
    assert float(grad) == pytest.approx(PARAMS.cf, rel=1e-12)
    big = torch.linspace(-1.0, 1.0, 2001, dtype=F64)
    peak = (
        pacejka_lateral_force(big, PARAMS.cf, PARAMS.mu * fz, PARAMS.pacejka_c, PARAMS.pacejka_e)
        .abs()
        .max()
    )
    assert float(peak) == pytest.approx(PARAMS.mu * fz, rel=1e-3)


# --------------------------------------------------------------------------------------------
# actuator
# --------------------------------------------------------------------------------------------
def test_actuator_lag_step_response_after_one_time_constant():
    tau = PARAMS.steer_lag_s
    plant = NonlinearPlant(PARAMS, StraightTrack(), dt=tau, substeps=20)
    xp = plant.initial_state(_state())
    xp = torch.cat((xp[:DELTA_CMD], torch.tensor([0.05, 0.0], dtype=F64)))
    nxt = plant.step(xp, torch.zeros(1, dtype=F64))
    assert float(nxt[DELTA_CMD]) == 0.05
    assert float(nxt[DELTA_ACT]) / 0.05 == pytest.approx(1 - math.exp(-1), rel=1e-6)
    assert float(plant.observe(nxt)[5]) == float(nxt[DELTA_ACT])


def test_actuator_lag_ramp_and_rate_limit():
    tau, a = PARAMS.steer_lag_s, 0.2
    plant = NonlinearPlant(PARAMS, StraightTrack())
    xs = plant.rollout(plant.initial_state(_state()), torch.full((10, 1), a, dtype=F64))
    t = 1.0
    assert float(xs[-1, DELTA_CMD]) == pytest.approx(a * t, rel=1e-12)
    expected = a * (t - tau * (1 - math.exp(-t / tau)))
    assert float(xs[-1, DELTA_ACT]) == pytest.approx(expected, rel=1e-6)
    # rate saturation at +-delta_rate_max, and the angle limit stops the command
    fast = plant.step(plant.initial_state(_state()), torch.tensor([5.0], dtype=F64))
    assert float(fast[DELTA_CMD]) == pytest.approx(PARAMS.delta_rate_max * 0.1, rel=1e-12)
    at_limit = plant.initial_state(_state(delta=PARAMS.delta_max))
    held = plant.step(at_limit, torch.tensor([0.3], dtype=F64))
    assert float(held[DELTA_CMD]) == pytest.approx(PARAMS.delta_max, abs=1e-12)
    back = plant.step(at_limit, torch.tensor([-0.3], dtype=F64))
    assert float(back[DELTA_CMD]) == pytest.approx(PARAMS.delta_max - 0.03, rel=1e-12)


def test_zero_lag_wheel_angle_follows_command():
    plant = NonlinearPlant(VehicleParams(steer_lag_s=0.0), StraightTrack())
    xp = plant.step(plant.initial_state(_state()), torch.tensor([0.1], dtype=F64))
    assert float(xp[DELTA_ACT]) == float(xp[DELTA_CMD]) == pytest.approx(0.01, rel=1e-12)


# --------------------------------------------------------------------------------------------
# autograd, batching, validation
# --------------------------------------------------------------------------------------------
def test_gradcheck_step():
    plant = NonlinearPlant(PARAMS, CircleTrack(80.0), substeps=2)
    gen = torch.Generator().manual_seed(1)
    xp = (torch.randn(2, 7, generator=gen, dtype=F64) * 0.1).requires_grad_(True)
    u = (torch.randn(2, 1, generator=gen, dtype=F64) * 0.1).requires_grad_(True)
    assert torch.autograd.gradcheck(plant.step, (xp, u), eps=1e-6, atol=1e-7)


def test_backprop_through_rollout_matches_central_differences():
    plant = NonlinearPlant(PARAMS, paper_track())
    x0 = plant.initial_state(_state(s=150.0, d=0.2))
    inputs = torch.full((5, 1), 0.05, dtype=F64, requires_grad=True)

    def loss(us: torch.Tensor) -> torch.Tensor:
        xs = plant.rollout(x0, us)
        return (xs[:, 3] ** 2).sum() + (xs[:, 1] ** 2).sum()

    (grad,) = torch.autograd.grad(loss(inputs), inputs)
    fd = central_difference(loss, inputs, 1e-6, indices=(0, 3))  # inputs[k, 0], k = 0 and 3
    for j, k in enumerate((0, 3)):
        assert float(grad[k, 0]) == pytest.approx(float(fd[j]), rel=1e-5, abs=1e-9)


def test_batched_shapes_and_state_maps():
    plant = NonlinearPlant(PARAMS, CircleTrack(50.0), substeps=2)
    x = torch.zeros(3, 2, 6, dtype=F64)
    x[..., 5] = 0.02
    xp = plant.initial_state(x)
    assert xp.shape == (3, 2, 7)
    assert torch.equal(plant.observe(xp), x)
    assert plant.step(xp, torch.zeros(3, 2, 1, dtype=F64)).shape == (3, 2, 7)
    assert plant.step(xp, torch.zeros(1, dtype=F64)).shape == (3, 2, 7)
    assert plant.rollout(xp, torch.zeros(3, 2, 4, 1, dtype=F64)).shape == (3, 2, 5, 7)
    single = plant.step(xp[1, 0], torch.zeros(1, dtype=F64))
    assert torch.allclose(plant.step(xp, torch.zeros(1, dtype=F64))[1, 0], single)


def test_invalid_inputs_raise():
    plant = NonlinearPlant(PARAMS, StraightTrack())
    good = plant.initial_state(_state())
    with pytest.raises(InvalidInputError):
        plant.step(torch.full((7,), float("nan"), dtype=F64), torch.zeros(1, dtype=F64))
    with pytest.raises(InvalidInputError):
        plant.step(good, torch.tensor([float("nan")], dtype=F64))
    with pytest.raises(InvalidInputError):
        plant.step(torch.zeros(6, dtype=F64), torch.zeros(1, dtype=F64))
    with pytest.raises(InvalidInputError):
        plant.step(good, torch.zeros(2, dtype=F64))
    with pytest.raises(InvalidInputError):
        plant.rollout(good, torch.zeros(4, dtype=F64))
    with pytest.raises(InvalidInputError):
        plant.observe(torch.zeros(6, dtype=F64))
    with pytest.raises(InvalidInputError):
        plant.initial_state(torch.zeros(7, dtype=F64))
    with pytest.raises(InvalidInputError):
        plant.lateral_acceleration(torch.tensor([float("inf")] * 7, dtype=F64))
    with pytest.raises(InvalidInputError):
        NonlinearPlant(PARAMS, StraightTrack(), dt=0.0)
    with pytest.raises(InvalidInputError):
        NonlinearPlant(PARAMS, StraightTrack(), substeps=0)
    with pytest.raises(InvalidInputError):
        CommonRoadPlant(StraightTrack(), params_id=7)
    crp = CommonRoadPlant(StraightTrack())
    with pytest.raises(InvalidInputError):
        crp.step(0.0)  # before reset
    with pytest.raises(InvalidInputError):
        crp.reset(torch.zeros(7, dtype=F64))
    with pytest.raises(InvalidInputError):
        crp.reset(torch.tensor([0.0, 0, 0, float("nan"), 0, 0], dtype=F64))
    crp.reset(_state())
    with pytest.raises(InvalidInputError):
        crp.step(float("nan"))
    with pytest.raises(InvalidInputError):
        crp.step(torch.zeros(2, dtype=F64))


def test_nonlinear_plant_follows_model_on_paper_track():
    """At small inputs the plant and the MPC model agree along the real lap (curvature used)."""
    track = paper_track()
    model = FrenetBicycle(PARAMS, track)
    plant = NonlinearPlant(PARAMS, track)
    x0 = _state(s=100.0, d=0.3, th=0.01)
    inputs = 0.02 * torch.sin(torch.arange(30, dtype=F64) * 0.3).unsqueeze(-1)
    xm = model.rollout(x0, inputs)
    xpl = plant.rollout(plant.initial_state(x0), inputs)
    obs = plant.observe(xpl)
    # measured after 3 s: |d| differs by 0.052 m (the 50 ms steering lag), s by < 0.01 m
    assert float((obs[:, 3] - xm[:, 3]).abs().max()) < 0.1
    assert float((obs[:, 2] - xm[:, 2]).abs().max()) < 0.05
    assert float((obs[:, 4] - xm[:, 4]).abs().max()) < 0.01
    # the lag makes the plant's wheel angle trail the model's integrated angle
    assert not torch.allclose(obs[:, 5], xm[:, 5])


# --------------------------------------------------------------------------------------------
# CommonRoad adapter
# --------------------------------------------------------------------------------------------
def test_commonroad_straight_line_and_speed_hold():
    crp = CommonRoadPlant(StraightTrack())
    x0 = _state(d=0.5)
    assert torch.allclose(crp.reset(x0), x0, atol=1e-12)
    for _ in range(30):
        x = crp.step(0.0)
    assert float(x[3]) == pytest.approx(0.5, abs=0.05)
    assert abs(float(x[4])) < 0.01
    assert crp.speed == pytest.approx(PARAMS.vx, abs=0.05)
    assert float(x[2]) == pytest.approx(3.0 * PARAMS.vx, rel=0.01)
    assert abs(crp.lateral_acceleration()) < 0.5
    gx, gy, _ = crp.global_pose()
    assert (gx, gy) == pytest.approx((float(x[2]), float(x[3])), abs=1e-9)


def test_commonroad_reset_round_trip_and_steering_input():
    track = CircleTrack(60.0)
    crp = CommonRoadPlant(track)
    x0 = _state(vy=0.05, r=0.2, s=40.0, d=-0.4, th=0.03, delta=0.05)
    back = crp.reset(x0)
    assert torch.allclose(back, x0, atol=1e-9)
    gx, gy, gpsi = crp.global_pose()
    ex, ey, epsi = track.to_cartesian(40.0, -0.4, 0.03)
    assert (gx, gy, gpsi) == pytest.approx((float(ex), float(ey), float(epsi)), abs=1e-12)
    mb = crp.mb_state
    assert (mb[3], mb[10], mb[5], mb[2]) == pytest.approx((PARAMS.vx, 0.05, 0.2, 0.05))
    x1 = crp.step(torch.tensor([1.0], dtype=F64))  # clipped to steering.v_max = 0.4 rad/s
    assert float(x1[5]) == pytest.approx(0.05 + 0.04, abs=1e-9)
    assert float(x1[2]) == pytest.approx(40.0 + PARAMS.vx * 0.1 * 60.0 / 60.4, rel=0.02)


def test_commonroad_and_pacejka_plant_agree_on_paper_track():
    """Frenet projection on the real lap: from the centerline into a curve with wheels straight,
    both cars go (nearly) straight in the global frame and drift outward identically."""
    track = paper_track()
    crp = CommonRoadPlant(track)
    plant = NonlinearPlant(PARAMS, track)
    s_curve = next(c for c in track.curves() if c.direction == "left" and c.s_start > 0).s_start
    x0 = _state(s=float(s_curve))
    crp.reset(x0)
    xp = plant.initial_state(x0)
    for _ in range(20):
        x_cr = crp.step(0.0)
        xp = plant.step(xp, torch.zeros(1, dtype=F64))
    x_pl = plant.observe(xp)
    assert float(x_pl[3]) < -0.5  # the road turned left under a straight-running car
    assert float(x_cr[2]) == pytest.approx(float(x_pl[2]), abs=0.1)
    assert float(x_cr[3]) == pytest.approx(float(x_pl[3]), abs=0.1)
    assert float(x_cr[4]) == pytest.approx(float(x_pl[4]), abs=0.01)
