"""The MPC model: analytic Jacobians, RK4 accuracy, conventions and input checks."""

import math

import pytest
import torch

from lmpcil.errors import InvalidInputError
from lmpcil.paper import DELTA, TH, VY, D, R, S
from lmpcil.vehicle import FrenetBicycle, VehicleParams


def _states(track, batch=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = 0.1 * torch.randn(batch, 6, generator=g, dtype=torch.float64)
    x[:, S] = torch.rand(batch, generator=g, dtype=torch.float64) * track.length
    x[:, D] = 2.0 * torch.randn(batch, generator=g, dtype=torch.float64)
    return x


@pytest.mark.parametrize("scale", [None, 1.3])
def test_step_jacobians_match_autograd(scale, track):
    model = FrenetBicycle(VehicleParams(), track)
    x = _states(track)
    u = 0.2 * torch.randn(16, 1, dtype=torch.float64)
    sc = None if scale is None else torch.full((16,), scale, dtype=torch.float64)
    x_next, a, b = model.step_jacobians(x, u, sc)
    assert torch.allclose(x_next, model.step(x, u, sc), atol=0, rtol=0)
    for i in range(16):
        ja = torch.autograd.functional.jacobian(
            lambda z, i=i: model.step(z, u[i], None if sc is None else sc[i]), x[i]
        )
        jb = torch.autograd.functional.jacobian(
            lambda v, i=i: model.step(x[i], v, None if sc is None else sc[i]), u[i]
        )
        assert (a[i] - ja).abs().max() < 1e-10
        assert (b[i] - jb).abs().max() < 1e-10


def test_jacobians_batched_over_horizon_dimension(track):
    model = FrenetBicycle(VehicleParams(), track)
    x = _states(track, 12).reshape(3, 4, 6)
    u = torch.zeros(3, 4, 1, dtype=torch.float64)
    _, a, b = model.step_jacobians(x, u, torch.ones(3, 1, dtype=torch.float64))
    assert a.shape == (3, 4, 6, 6) and b.shape == (3, 4, 6, 1)


def test_rk4_is_fourth_order(track):
    """Global error over 2 s shrinks ~16x per halving of dt (order 4).

    Run on the arc of curve 1 (s = 75..105 m): across a clothoid knot dkappa/ds jumps, which
    limits any fixed-step method to lower order. dt = 0.2 s would be near RK4's stability
    limit for the tire modes (|lambda| ~ 15 1/s), so the sequence starts at 0.1 s.
    """
    params = VehicleParams()
    x0 = torch.tensor([0.3, 0.1, 75.0, 0.5, 0.05, 0.02], dtype=torch.float64)
    u = torch.tensor([0.15], dtype=torch.float64)

    def final(dt):
        model = FrenetBicycle(params, track, dt=dt)
        steps = round(2.0 / dt)
        return model.rollout(x0, u.expand(steps, 1))[-1]

    ref = final(0.1 / 64)
    errors = [(final(h) - ref).abs().max().item() for h in (0.1, 0.05, 0.025)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(3.6 < p < 4.6 for p in orders), (errors, orders)


def test_steady_cornering_matches_understeer_formula():
    """Constant wheel angle on a circle: yaw rate = vx delta / (L + K vx^2)."""

    class Circle:
        def curvature(self, s):
            return torch.zeros_like(s)

        def curvature_derivative(self, s):
            return torch.zeros_like(s)

    p = VehicleParams()
    model = FrenetBicycle(p, Circle())
    delta = 0.02
    x = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, delta], dtype=torch.float64)
    xs = model.rollout(x, torch.zeros(100, 1, dtype=torch.float64))
    r_expected = p.vx * delta / (p.wheelbase + p.understeer_gradient * p.vx**2)
    assert xs[-1, R].item() == pytest.approx(r_expected, rel=1e-6)
    assert 2.0 < p.understeer_gradient_deg_per_g < 3.0


def test_conventions_left_positive(track):
    """Positive heading error moves the car left (d grows); a left turn needs positive delta."""
    model = FrenetBicycle(VehicleParams(), track)
    x = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.05, 0.0], dtype=torch.float64)
    assert model.step(x, torch.zeros(1, dtype=torch.float64))[D] > 0
    x = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.02], dtype=torch.float64)
    nxt = model.rollout(x, torch.zeros(10, 1, dtype=torch.float64))[-1]
    assert nxt[R] > 0 and nxt[VY] != 0 and nxt[DELTA] == pytest.approx(0.02)


def test_heading_error_follows_road_curvature(track):
    """Driving straight into a left curve: th decreases at the rate kappa * vx."""
    model = FrenetBicycle(VehicleParams(), track)
    s = 120.0  # on the arc of curve 1
    x = torch.tensor([0.0, 0.0, s, 0.0, 0.0, 0.0], dtype=torch.float64)
    f = model.f(x, torch.zeros(1, dtype=torch.float64))
    kappa = track.curvature(torch.tensor(s, dtype=torch.float64)).item()
    assert kappa > 0
    assert f[TH].item() == pytest.approx(-kappa * VehicleParams().vx, rel=1e-12)


@pytest.mark.parametrize(
    "x, u, match",
    [
        ([float("nan"), 0, 0, 0, 0, 0], [0.0], "non-finite"),
        ([0, 0, 0, 0, 0], [0.0], r"\(\.\.\., 6\)"),
        ([0, 0, 0, 0, 0, 0], [0.0, 1.0], r"\(\.\.\., 1\)"),
        ([0, 0, 0, 0, 0, 0], [float("inf")], "non-finite"),
    ],
)
def test_bad_input_raises(x, u, match, track):
    model = FrenetBicycle(VehicleParams(), track)
    with pytest.raises(InvalidInputError, match=match):
        model.check_state(torch.tensor(x, dtype=torch.float64))
        model.check_input(torch.tensor(u, dtype=torch.float64))


@pytest.mark.parametrize("field, value", [("m", -1.0), ("cf", math.nan), ("vx", 0.0)])
def test_bad_params_raise(field, value):
    with pytest.raises(InvalidInputError, match=field):
        VehicleParams(**{field: value})


def test_bad_dt_raises(track):
    with pytest.raises(InvalidInputError, match="dt"):
        FrenetBicycle(VehicleParams(), track, dt=0.0)
