"""The no-autograd NumPy paths and the closed-form backward equal their torch originals.

* ``FrenetBicycle.step``, ``FrenetBicycle.step_jacobians`` and ``NonlinearPlant.step``
  switch to NumPy when no gradient is needed; the values equal the torch path's (round-off),
  on and off the lane, with and without a stiffness scale, with saturated and lag-free
  actuators, batched and unbatched.
* Gradients still flow (the torch path is taken) when an input requires grad.
* The state elimination with a gradient only through ``x0`` (one recorded product) equals the
  recursion's values and gradients.
* The closed-form KKT adjoint (:func:`kkt_residual_vjp`) equals autograd through the residual.
* DAQP called directly (two-sided rows) equals DAQP through qpsolvers (doubled rows) on the
  benchmark's QPs, and reports an infeasible QP as infeasible.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from conftest import F64

from lmpcil.mpc.backends import DAQPBackend, QpsolversBackend, make_backend
from lmpcil.mpc.condense import eliminate_states, eliminate_states_recursive
from lmpcil.mpc.ops import numpy_fast_path
from lmpcil.mpc.qp import kkt_residual, kkt_residual_vjp
from lmpcil.problems.seeded import LEARNABLE
from lmpcil.problems.seeded import seeded_batch as lane_batch
from lmpcil.vehicle import FrenetBicycle, NonlinearPlant, VehicleParams


def _states(track, shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(*shape, 6, generator=g, dtype=F64) * 0.3
    x[..., 2] = torch.rand(shape, generator=g, dtype=F64) * track.length
    x[..., 3] = torch.randn(shape, generator=g, dtype=F64)
    u = torch.randn(*shape, 1, generator=g, dtype=F64) * 0.2
    return x, u


def test_fast_path_rule():
    a = torch.zeros(2, dtype=F64)
    assert numpy_fast_path(a, None, 1.0)
    assert not numpy_fast_path(a.requires_grad_())
    with torch.no_grad():
        assert numpy_fast_path(a)
    assert not numpy_fast_path(torch.zeros(2, dtype=torch.float32))


@pytest.mark.parametrize("scaled", [False, True])
def test_model_jacobians_numpy_equal_torch(track, scaled):
    model = FrenetBicycle(VehicleParams(), track)
    x, u = _states(track, (3, 20))
    scale = (torch.rand(3, 20, dtype=F64) + 0.5) if scaled else None
    with torch.no_grad():
        fast = model.step_jacobians(x, u, scale)
    slow = model.step_jacobians(x.clone().requires_grad_(), u, scale)
    assert slow[0].requires_grad and not fast[0].requires_grad
    for a, b in zip(fast, slow, strict=True):
        assert a.shape == b.shape
        assert float((a - b.detach()).abs().max()) < 1e-12
    with torch.no_grad():
        step_fast = model.step(x, u, scale)
    step_slow = model.step(x.clone().requires_grad_(), u, scale)
    assert step_slow.requires_grad
    assert float((step_fast - step_slow.detach()).abs().max()) < 1e-12
    assert float((fast[0] - step_fast).abs().max()) < 1e-12


@pytest.mark.parametrize("closed", [True, False])
def test_compiled_kernels_equal_the_numpy_reference(track, closed):
    """The numba kernels behind the no-grad paths give the NumPy formulas' numbers, on a
    closed lap (s wrapped, also below 0 and beyond the length) and on an open road."""
    from lmpcil.road import load_track

    road = track if closed else load_track("examples/roads/hairpin-road.json")
    model = FrenetBicycle(VehicleParams(), road)
    x, u = _states(road, (5, 20), seed=3)
    x[0, :3, 2] = torch.tensor([-3.0, float(road.length), float(road.length) + 7.0])
    scale = torch.rand(5, 20, dtype=F64) + 0.5
    xn, un, sn = x.numpy(), u.numpy(), scale.numpy()
    for fast, ref in zip(
        model._step_jacobians_compiled(xn, un, sn),
        model._step_jacobians_numpy(xn, un, sn),
        strict=True,
    ):
        assert fast.shape == ref.shape
        assert np.abs(fast - ref).max() <= 1e-13 * max(1.0, np.abs(ref).max())
    ref = model._step_numpy(xn, un, sn)
    assert np.abs(model._step_compiled(xn, un, sn) - ref).max() <= 1e-13 * np.abs(ref).max()


@pytest.mark.parametrize("scale", ["none", "one", "each"])
def test_compiled_rollout_equals_the_step_loop(track, scale):
    model = FrenetBicycle(VehicleParams(), track)
    x0, _ = _states(track, (6,), seed=4)
    inputs = 0.1 * torch.randn(6, 19, 1, generator=torch.Generator().manual_seed(2), dtype=F64)
    value = {
        "none": None,
        "one": torch.tensor(1.2, dtype=F64),
        "each": torch.rand(6, dtype=F64) + 0.5,
    }[scale]
    with torch.no_grad():
        fast = model.rollout(x0, inputs, value)
    slow = model.rollout(x0.clone().requires_grad_(), inputs, value)  # the torch step loop
    assert slow.requires_grad and fast.shape == slow.shape == (6, 20, 6)
    assert float((fast - slow.detach()).abs().max()) < 1e-11


def test_unbatched_fast_paths_equal_torch(track):
    """One state ``(6,)`` without a batch dimension (NumPy scalars on the way)."""
    model = FrenetBicycle(VehicleParams(), track)
    x, u = _states(track, ())
    for scale in (None, torch.tensor(1.1, dtype=F64)):
        with torch.no_grad():
            fast = model.step_jacobians(x, u, scale)
        slow = model.step_jacobians(x.clone().requires_grad_(), u, scale)
        for a, b in zip(fast, slow, strict=True):
            assert a.shape == b.shape
            assert float((a - b.detach()).abs().max()) < 1e-12
    plant = NonlinearPlant(VehicleParams(), track)
    xp = plant.initial_state(x)
    with torch.no_grad():
        fast = plant.step(xp, u)
    slow = plant.step(xp.clone().requires_grad_(), u)
    assert fast.shape == (7,) and float((fast - slow.detach()).abs().max()) < 1e-12


@pytest.mark.parametrize("lag", [0.05, 0.0])
@pytest.mark.parametrize("saturate", [True, False])
def test_plant_step_numpy_equals_torch(track, lag, saturate):
    vehicle = dataclasses.replace(VehicleParams(), steer_lag_s=lag)
    plant = NonlinearPlant(vehicle, track, saturate=saturate)
    x, u = _states(track, (6,), seed=1)
    xp = plant.initial_state(x)
    xp[0, 5] = 0.95  # beyond delta_max: the saturation's branch
    u = u * 5.0  # beyond the rate limit
    with torch.no_grad():
        fast = plant.step(xp, u)
    xr = xp.clone().requires_grad_()
    slow = plant.step(xr, u)
    assert slow.requires_grad and not fast.requires_grad
    assert float((fast - slow.detach()).abs().max()) < 1e-12
    slow.sum().backward()
    assert xr.grad is not None and torch.isfinite(xr.grad).all()
    if lag == 0.0:
        assert torch.equal(fast[:, 6], fast[:, 5])


@pytest.mark.parametrize("lag", [0.05, 0.0])
@pytest.mark.parametrize("saturate", [True, False])
def test_compiled_plant_step_equals_numpy(track, lag, saturate):
    vehicle = dataclasses.replace(VehicleParams(), steer_lag_s=lag)
    plant = NonlinearPlant(vehicle, track, saturate=saturate)
    x, u = _states(track, (9,), seed=2)
    xp = plant.initial_state(x)
    xp[0, 5] = 0.95  # beyond delta_max: the saturation's branch
    xp[1, 5] = -0.95
    u = u * 5.0  # beyond the rate limit
    xn, un = xp.numpy(), u.numpy()
    fast, ref = plant._step_compiled(xn, un), plant._step_numpy(xn, un)
    assert np.abs(fast - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())


def test_plant_step_broadcasts_input(track):
    plant = NonlinearPlant(VehicleParams(), track)
    xp = plant.initial_state(_states(track, (4,))[0])
    with torch.no_grad():
        one = plant.step(xp, torch.full((1,), 0.1, dtype=F64))
        each = plant.step(xp, torch.full((4, 1), 0.1, dtype=F64))
    assert one.shape == (4, 7) and torch.equal(one, each)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("x0_columns", [False, True])
def test_numpy_elimination_equals_the_torch_recursion(monkeypatch, compiled, x0_columns):
    """The no-grad elimination (numba where installed, else NumPy) gives the recursion's
    numbers."""
    import lmpcil.mpc.condense as condense

    if not compiled:
        monkeypatch.setattr(condense, "kernels", lambda: None)
    g = torch.Generator().manual_seed(5)
    a = torch.randn(7, 20, 6, 6, generator=g, dtype=F64) * 0.4
    bm = torch.randn(7, 20, 6, 2, generator=g, dtype=F64)
    c = torch.randn(7, 20, 6, generator=g, dtype=F64)
    x0 = torch.randn(7, 6, generator=g, dtype=F64)
    if x0_columns:
        x0 = torch.zeros_like(x0)
    z, G = condense.eliminate_states_numpy(x0.numpy(), a.numpy(), bm.numpy(), c.numpy(), x0_columns)
    z2, G2 = eliminate_states_recursive(x0, a, bm, c, x0_columns=x0_columns)
    assert np.abs(z - z2.numpy()).max() < 1e-12 and np.abs(G - G2.numpy()).max() < 1e-12


@pytest.mark.parametrize("batch", [1, 3, 12])
def test_elimination_with_gradient_through_x0_only(batch):
    g = torch.Generator().manual_seed(batch)
    a = torch.randn(batch, 20, 6, 6, generator=g, dtype=F64) * 0.4
    bm = torch.randn(batch, 20, 6, 1, generator=g, dtype=F64)
    c = torch.randn(batch, 20, 6, generator=g, dtype=F64)
    x0 = torch.randn(batch, 6, generator=g, dtype=F64, requires_grad=True)
    z, G = eliminate_states(x0, a, bm, c)
    z2, G2 = eliminate_states_recursive(x0, a, bm, c)
    assert float((z - z2).detach().abs().max()) < 1e-12 and float((G - G2).abs().max()) < 1e-12
    assert not G.requires_grad and z.requires_grad
    w = torch.randn(z.shape, generator=g, dtype=F64)
    (g1,) = torch.autograd.grad((z * w).sum(), x0)
    (g2,) = torch.autograd.grad((z2 * w).sum(), x0)
    assert float((g1 - g2).abs().max()) < 1e-12


def test_closed_form_kkt_adjoint_equals_autograd():
    g = torch.Generator().manual_seed(3)
    b, n, m = 4, 5, 7
    H, gv = torch.randn(b, n, n, generator=g, dtype=F64), torch.randn(b, n, generator=g, dtype=F64)
    C = torch.randn(b, m, n, generator=g, dtype=F64)
    lo, up = -torch.rand(b, m, generator=g, dtype=F64), torch.rand(b, m, generator=g, dtype=F64)
    v, y = torch.randn(b, n, generator=g, dtype=F64), torch.randn(b, m, generator=g, dtype=F64)
    at_lo = torch.rand(b, m, generator=g) < 0.3
    at_up = (torch.rand(b, m, generator=g) < 0.3) & ~at_lo
    at_up[0, 0] = at_lo[0, 0] = True  # both flags: the upper bound is the one used
    lam_v, lam_y = (
        torch.randn(b, n, generator=g, dtype=F64),
        torch.randn(b, m, generator=g, dtype=F64),
    )
    inputs = [t.clone().requires_grad_() for t in (H, gv, C, lo, up)]
    res = kkt_residual(v, y, *inputs, at_lo, at_up)
    auto = torch.autograd.grad(res, inputs, torch.cat((lam_v, lam_y), -1))
    closed = kkt_residual_vjp(v, y, lam_v, lam_y, at_lo, at_up)
    for a_, c_ in zip(auto, closed, strict=True):
        assert float((a_ - c_).abs().max()) < 1e-13
    partial = kkt_residual_vjp(v, y, lam_v, lam_y, at_lo, at_up, (False, True, False, False, True))
    assert partial[0] is None and partial[2] is None and partial[1] is not None


def test_native_daqp_equals_qpsolvers_daqp(track):
    from lmpcil.problems.lane_keeping import QPMPC
    from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization

    problem = lane_batch(track, 32, seed=5)
    mpc = QPMPC(track, parametrization=Parametrization(learnable=LEARNABLE))
    x0, p = mpc.resolve(problem.x0, problem.theta)
    qp = mpc.condense(x0, *mpc.linearization_point(x0, p), p)
    arrays = [t.detach().numpy() for t in (qp.H, qp.g, qp.C, qp.lower, qp.upper)]
    assert isinstance(make_backend("daqp"), DAQPBackend)
    native = DAQPBackend().solve(*arrays)
    wrapped = QpsolversBackend("daqp").solve(*arrays)
    assert native.status == wrapped.status == ["solved"] * 32
    assert abs(native.x - wrapped.x).max() < 1e-9 and abs(native.y - wrapped.y).max() < 1e-7
    assert (abs(native.y) > 1e-9).any()  # some rows active


def test_native_daqp_reports_infeasible():
    H = torch.eye(2, dtype=F64).expand(2, 2, 2).numpy().copy()
    g = torch.zeros(2, 2, dtype=F64).numpy()
    C = torch.tensor([[[1.0, 0.0], [1.0, 0.0]]] * 2, dtype=F64).numpy()
    lower = torch.tensor([[1.0, -float("inf")], [0.0, -float("inf")]], dtype=F64).numpy()
    upper = torch.tensor([[float("inf"), 0.0], [float("inf"), 1.0]], dtype=F64).numpy()
    raw = DAQPBackend().solve(H, g, C, lower, upper)  # x >= 1 and x <= 0; then 0 <= x <= 1
    assert raw.status == ["infeasible", "solved"]
    assert abs(raw.x[1]).max() < 1e-12


def test_fast_paths_follow_a_new_car_and_a_profile_without_a_table(track):
    """A model given another car gets its coefficients (no stale cache); a curvature profile
    with only NumPy lookups takes the NumPy formulas, not the compiled kernels."""
    model = FrenetBicycle(VehicleParams(), track)
    x, u = _states(track, (4,), seed=6)
    with torch.no_grad():
        before = model.step(x, u)
        model.params = dataclasses.replace(model.params, m=2.0 * model.params.m)
        after = model.step(x, u)
    slow = model.step(x.clone().requires_grad_(), u)
    assert float((after - slow.detach()).abs().max()) < 1e-12
    assert float((after - before).abs().max()) > 1e-6

    class Profile:  # NumPy lookups only (no curvature_table)
        def __init__(self, t):
            self._t = t

        def __getattr__(self, name):
            if name == "curvature_table":
                raise AttributeError(name)
            return getattr(self._t, name)

    other = FrenetBicycle(VehicleParams(), Profile(track))
    with torch.no_grad():
        got = other.step(x, u)
        jac = other.step_jacobians(x, u)
    assert float((got - before).abs().max()) < 1e-12
    assert float((jac[0] - before).abs().max()) < 1e-12
