"""The layer never answers with NaN as if it had solved: a non-finite value anywhere in the
linearization of a call (the model's next state or Jacobians, a nonlinear row's value or
Jacobians, a cost weight or reference) raises :class:`NonFiniteLinearizationError` (a
:class:`SolverError`) naming the item, the batch element and the stage, for hard and soft
rows alike; complex inputs are refused, never cast.

The case of issue 32: the distance to an obstacle centre lying exactly on the rollout,
``sqrt((px - cx)^2 + (py - cy)^2)``, has a NaN Jacobian there (``0 * inf``); the layer used to
return a NaN plan as ``"solved_inaccurate"`` (hard row) or a finite, arbitrary one (soft row).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import F64

from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Nonlinear,
    Parameter,
    Parametrization,
    WarmStart,
)
from lmpcil.mpc.condense import condense
from lmpcil.mpc.errors import InvalidInputError, NonFiniteLinearizationError, SolverError

N = 8
JACOBIANS = ("torch", "auto")  # torch.func, and CasADi where it is installed


def _point_mass(x, u, p, mx):
    px, py, vx, vy = mx.unstack(x)
    ax, ay = mx.unstack(u)
    return mx.stack([vx, vy, ax, ay])


def _distance(x, u, p, mx):
    px, py, _, _ = mx.unstack(x)
    return mx.stack([mx.sqrt((px - p["cx"]) ** 2 + (py - p["cy"]) ** 2)])


def obstacle_problem(soft: bool = False) -> MPCProblem:
    """A planar point mass driving to (3, 0) past a round obstacle of radius 0.5 at the
    runtime centre (cx, cy)."""
    return MPCProblem(
        dynamics=Dynamics(
            states=("px", "py", "vx", "vy"), inputs=("ax", "ay"), ode=_point_mass, dt=0.25
        ),
        horizon=N,
        cost=(
            LSQ("goal", states=("px", "py"), reference=(3.0, 0.0), stages=slice(1, None)),
            LSQ("effort", inputs=("ax", "ay"), weight=0.1),
        ),
        constraints=(
            Nonlinear(
                "obstacle",
                _distance,
                rows=1,
                lower=0.5,
                stages=slice(1, None),
                uses_inputs=False,
                soft=soft,
            ),
            Box("acc", inputs=("ax", "ay"), lower=-4.0, upper=4.0),
        ),
        parameters=(Parameter("cx", 5.0, kind="runtime"), Parameter("cy", 5.0, kind="runtime")),
    )


def _moving(batch: int) -> torch.Tensor:
    """States at the origin moving along +x at 1 m/s (their rollout: px_k = 0.25 k)."""
    x0 = torch.zeros(batch, 4, dtype=F64)
    x0[:, 2] = 1.0
    return x0


def _rollout(mpc: LinearizedMPC, x0: torch.Tensor, runtime) -> torch.Tensor:
    """The states the call linearizes at: its own cold rollout (``(B, N, nx)``)."""
    x0r, p = mpc.resolve(x0, None, runtime)
    return mpc.linearization_point(x0r, p)[0]


def _centres_on_rollout(mpc, x0, bad: dict[int, int]):
    """Runtime centres far from every rollout, except element b's, placed exactly on its
    linearization point at stage k (``bad = {b: k}``)."""
    batch = x0.shape[0]
    far = {"cx": torch.full((batch,), -5.0, dtype=F64), "cy": torch.full((batch,), 5.0, dtype=F64)}
    xbar = _rollout(mpc, x0, far)
    for b, k in bad.items():
        far["cx"][b], far["cy"][b] = xbar[b, k, 0], xbar[b, k, 1]
    return far


@pytest.mark.parametrize("jacobians", JACOBIANS)
@pytest.mark.parametrize("soft", [False, True], ids=["hard", "soft"])
def test_a_nan_row_jacobian_raises_naming_row_element_and_stage(soft, jacobians):
    mpc = LinearizedMPC(obstacle_problem(soft), LayerConfig(jacobians=jacobians))
    x0 = _moving(1).requires_grad_(True)
    runtime = _centres_on_rollout(mpc, x0.detach(), {0: 3})
    with pytest.raises(NonFiniteLinearizationError) as err:
        mpc(x0, None, runtime)
    e = err.value
    assert isinstance(e, SolverError)
    msg = str(e)
    assert "Nonlinear 'obstacle'" in msg and "its Jacobian dh/dx is NaN" in msg
    assert "batch element 0 at stage k=3" in msg
    assert "px=0.75" in msg  # the linearization point where it happened
    assert "sqrt(d^2 + eps^2)" in msg  # and what to do
    assert (e.item, e.batch_index, e.stage, e.elements) == ("Nonlinear 'obstacle'", 0, 3, [0])
    # the same call with the centre off the rollout solves, finite
    runtime["cy"] = runtime["cy"] + 0.9
    res = mpc(x0, None, runtime)
    assert res.info.status == ["solved"] and bool(torch.isfinite(res.u).all())
    (g,) = torch.autograd.grad(res.u[:, 0].sum(), x0)
    assert bool(torch.isfinite(g).all())


@pytest.mark.parametrize("jacobians", JACOBIANS)
def test_in_a_batch_only_the_bad_element_is_named(jacobians):
    mpc = LinearizedMPC(obstacle_problem(), LayerConfig(jacobians=jacobians))
    x0 = _moving(4)
    x0[:, 1] = torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=F64)  # four parallel lanes
    runtime = _centres_on_rollout(mpc, x0, {2: 5})
    with pytest.raises(NonFiniteLinearizationError) as err:
        mpc(x0, None, runtime)
    e = err.value
    assert (e.batch_index, e.stage, e.elements) == (2, 5, [2])
    assert "batch element 2 at stage k=5" in str(e)
    assert "linearization: [2]." in str(e)
    for other in (0, 1, 3):
        assert f"batch element {other}" not in str(e)
    # without it the other three solve
    keep = torch.tensor([0, 1, 3])
    res = mpc(x0[keep], None, {k: v[keep] for k, v in runtime.items()})
    assert res.info.status == ["solved"] * 3


def test_a_subset_condensing_names_the_calls_elements():
    """An SQP iteration on the unconverged elements condenses a subset: the error names the
    elements of the call."""
    mpc = LinearizedMPC(obstacle_problem(), LayerConfig(jacobians="torch"))
    x0 = _moving(2)
    runtime = _centres_on_rollout(mpc, x0, {1: 2})
    x0r, p = mpc.resolve(x0, None, runtime)
    xbar, ubar = mpc.linearization_point(x0r, p)
    with pytest.raises(NonFiniteLinearizationError) as err:
        condense(mpc.compiled, x0r, xbar, ubar, p, elements=[4, 9])
    assert (err.value.batch_index, err.value.elements) == (9, [9])
    assert "batch element 9 at stage k=2" in str(err.value)


def _thrust(x, u, p, mx):
    """A point on a line pushed by |u| sqrt(1 + u^2) (no derivative at u = 0), pulled back by
    |pos| sqrt(1 + pos^2) (none at pos = 0). Written as sqrt(v^2 + v^4): CasADi simplifies
    a plain sqrt(v^2) to |v|, whose derivative it takes as sign(v), 0 at 0."""
    pos, vel = mx.unstack(x)
    (u0,) = mx.unstack(u)
    return mx.stack([vel, mx.sqrt(u0**2 + u0**4) - 0.5 * mx.sqrt(pos**2 + pos**4)])


def thrust_problem() -> MPCProblem:
    return MPCProblem(
        dynamics=Dynamics(
            states=("pos", "vel"), inputs=("u",), ode=_thrust, dt=0.1, sample=([1.0, 0.0], [1.0])
        ),
        horizon=6,
        cost=(LSQ("pos", states=("pos",), reference=2.0), LSQ("u", inputs=("u",), weight=0.1)),
    )


@pytest.mark.parametrize("jacobians", JACOBIANS)
def test_a_nan_in_the_model_input_jacobian_names_dynamics_element_and_stage(jacobians):
    mpc = LinearizedMPC(thrust_problem(), LayerConfig(jacobians=jacobians))
    x0 = torch.tensor([[1.0, 0.0], [1.5, 0.0], [2.0, 0.0]], dtype=F64)
    u = torch.full((3, 6, 1), 0.3, dtype=F64)
    u[1, 2, 0] = 0.0  # element 1 linearized at u = 0 at stage 2 only
    with pytest.raises(NonFiniteLinearizationError) as err:
        mpc(x0, warm=WarmStart.from_inputs(u))
    e = err.value
    assert (e.item, e.batch_index, e.stage, e.elements) == ("Dynamics", 1, 2, [1])
    # dF/du is NaN; forward-mode differentiation (torch.func) carries the NaN of sqrt'(0)
    # into dF/dx as well (0 * inf), CasADi's symbolic derivative does not
    assert e.quantity in ("the Jacobian A = dF/dx", "the Jacobian B = dF/du")
    assert "is NaN for batch element 1 at stage k=2" in str(e)
    assert str(e).startswith("the linearized MPC problem is not finite: Dynamics: the Jacobian")
    assert "u=0" in str(e)
    u[1, 2, 0] = 0.2
    assert mpc(x0, warm=WarmStart.from_inputs(u)).info.status == ["solved"] * 3


@pytest.mark.parametrize("jacobians", JACOBIANS)
def test_a_nan_in_the_model_state_jacobian_is_named(jacobians):
    mpc = LinearizedMPC(thrust_problem(), LayerConfig(jacobians=jacobians))
    x0 = torch.tensor([[1.0, 0.0], [0.0, 0.0]], dtype=F64)  # element 1 at pos = 0
    u = torch.full((2, 6, 1), 0.3, dtype=F64)
    with pytest.raises(NonFiniteLinearizationError) as err:
        mpc(x0, warm=WarmStart.from_inputs(u))
    e = err.value
    assert (e.item, e.quantity, e.batch_index, e.stage) == (
        "Dynamics",
        "the Jacobian A = dF/dx",
        1,
        0,
    )
    assert "_next/dpos)" in str(e) and "pos=0, vel=0; u=0.3" in str(e)


def test_a_diverging_rollout_names_the_model_where_it_leaves_the_finite_numbers():
    cubic = Dynamics(
        states=("x",),
        inputs=("u",),
        ode=lambda x, u, p, mx: mx.stack([mx.unstack(u)[0] - mx.unstack(x)[0] ** 3]),
        dt=0.1,
    )
    pb = MPCProblem(
        dynamics=cubic,
        horizon=5,
        cost=(LSQ("x", states=("x",), stages=slice(1, None)), LSQ("u", inputs=("u",))),
    )
    mpc = LinearizedMPC(pb, LayerConfig(jacobians="torch"))
    with pytest.raises(NonFiniteLinearizationError) as err:
        mpc(torch.tensor([[0.5], [1e3]], dtype=F64))
    e = err.value
    # x_1 = 2.4e191 is still finite; the step from it is not
    assert (e.item, e.batch_index, e.stage, e.elements) == ("Dynamics", 1, 1, [1])
    assert "F(x, u), the next state is NaN" in str(e) and "[x=2.424" in str(e)
    assert "the linearization point (the rollout of the model from x0); elements [1]" in str(e)


def _cost_problem(weight=1.0, reference=0.0) -> MPCProblem:
    return MPCProblem(
        dynamics=Dynamics(
            states=("p", "v"),
            inputs=("a",),
            ode=lambda x, u, p, mx: mx.stack([mx.unstack(x)[1], mx.unstack(u)[0]]),
            dt=0.1,
        ),
        horizon=5,
        cost=(
            LSQ("track", states=("p",), weight=weight, reference=reference),
            LSQ("u", inputs=("a",)),
        ),
        parameters=(Parameter("r", 1.0, kind="runtime"), Parameter("s", 1.0, kind="runtime")),
    )


@pytest.mark.parametrize(
    "changes, what, shown",
    [
        (dict(reference=lambda p: p["r"] / p["s"]), "its reference", "inf"),
        (dict(weight=lambda p: p["r"] / p["s"]), "its weight", "inf"),
    ],
    ids=["reference", "weight"],
)
def test_a_non_finite_cost_value_names_the_term(changes, what, shown):
    mpc = LinearizedMPC(_cost_problem(**changes), LayerConfig(jacobians="torch"))
    x0 = torch.zeros(3, 2, dtype=F64)
    runtime = {"r": torch.ones(3, dtype=F64), "s": torch.tensor([1.0, 1.0, 0.0], dtype=F64)}
    with pytest.raises(NonFiniteLinearizationError) as err:
        mpc(x0, None, runtime)
    e = err.value
    assert (e.item, e.quantity, e.batch_index, e.stage) == ("cost term 'track'", what, 2, 0)
    assert f"{what} is {shown} for batch element 2" in str(e)


def test_nan_bounds_are_refused_when_declared_and_per_element_when_parametric():
    box = Box("cap", states=("p",), upper=float("nan"), stages=slice(1, None))
    with pytest.raises(InvalidInputError, match=r"Box 'cap': its upper bound is NaN"):
        LinearizedMPC(MPCProblem(**{**_fields(_cost_problem()), "constraints": (box,)}))
    box = Box("cap", states=("p",), upper=lambda p: p["r"] / p["s"], stages=slice(1, None))
    mpc = LinearizedMPC(MPCProblem(**{**_fields(_cost_problem()), "constraints": (box,)}))
    runtime = {"r": torch.tensor([1.0, 0.0], dtype=F64), "s": torch.tensor([1.0, 0.0], dtype=F64)}
    with pytest.raises(
        InvalidInputError, match=r"'cap': its upper bound is NaN for batch element\(s\) \[1\]"
    ):
        mpc(torch.zeros(2, 2, dtype=F64), None, runtime)


def _fields(pb: MPCProblem) -> dict:
    return dict(
        dynamics=pb.dynamics,
        horizon=pb.horizon,
        cost=pb.cost,
        constraints=pb.constraints,
        parameters=pb.parameters,
    )


def test_a_non_finite_answer_under_a_solved_status_is_never_returned(monkeypatch):
    """Finite QP data answered with NaN (a solver's failure it did not report) raises."""
    mpc = LinearizedMPC(obstacle_problem(), LayerConfig(jacobians="torch"))
    solve = mpc._solve_qp

    def nan_for_element_1(qp, guess=None):
        v, info = solve(qp, guess)
        v = v.clone()
        v[1] = float("nan")
        info.status[1] = "solved_inaccurate"
        return v, info

    monkeypatch.setattr(mpc, "_solve_qp", nan_for_element_1)
    with pytest.raises(SolverError, match=r"batch element 1 \(solver status 'solved_inaccurate'\)"):
        mpc(_moving(2), None, {"cx": [5.0, 5.0], "cy": [5.0, 5.0]})


# ---------------------------------------------------------------------------- complex inputs
def _learnable_problem() -> MPCProblem:
    pb = obstacle_problem()
    return MPCProblem(
        **{
            **_fields(pb),
            "cost": (
                LSQ("goal", states=("px", "py"), reference="goal", stages=slice(1, None)),
                LSQ("effort", inputs=("ax", "ay"), weight=0.1),
            ),
            "parameters": (
                *pb.parameters,
                Parameter("goal", (3.0, 0.0), kind="learnable"),
            ),
        }
    )


def _complex_calls():
    z = torch.complex(torch.zeros(1, 4, dtype=F64), torch.ones(1, 4, dtype=F64))
    goal = torch.tensor([[3.0 + 0.5j, 0.0]], dtype=torch.complex128)
    far = {"cx": torch.tensor([5.0], dtype=F64), "cy": torch.tensor([5.0], dtype=F64)}
    real_goal = {"goal": torch.tensor([[3.0, 0.0]], dtype=F64)}
    u = torch.zeros(1, N, 2, dtype=torch.complex128)
    return {
        "x0 tensor": (dict(x0=z, theta=real_goal, runtime=far), r"x0 is complex"),
        "x0 numpy": (dict(x0=z.numpy(), theta=real_goal, runtime=far), r"x0 is complex"),
        "x0 list": (
            dict(x0=[[0.0, 0.0, 1j, 0.0]], theta=real_goal, runtime=far),
            r"x0 is complex",
        ),
        "theta dict": (dict(x0=_moving(1), theta={"goal": goal}, runtime=far), r"theta\['goal'\]"),
        "theta tensor": (dict(x0=_moving(1), theta=goal, runtime=far), r"theta is complex"),
        "runtime": (
            dict(x0=_moving(1), theta=real_goal, runtime={**far, "cx": far["cx"] + 1j}),
            r"runtime\['cx'\] is complex",
        ),
        "warm start": (
            dict(x0=_moving(1), theta=real_goal, runtime=far, warm=WarmStart(u)),
            r"warm start u \(inputs\) is complex",
        ),
    }


@pytest.mark.parametrize("case", list(_complex_calls()))
def test_complex_inputs_are_refused_naming_the_argument(case):
    mpc = LinearizedMPC(_learnable_problem(), LayerConfig(jacobians="torch"))
    kwargs, match = _complex_calls()[case]
    with _no_complex_warning():
        with pytest.raises(InvalidInputError, match=match):
            mpc(**kwargs)


class _no_complex_warning:
    """Fails if torch or NumPy warns of a discarded imaginary part (the cast happened)."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings(record=True)
        self.caught = self._ctx.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._ctx.__exit__(None, None, None)
        assert not [w for w in self.caught if "imaginary" in str(w.message).lower()]
        return False


def test_complex_declarations_and_warm_inputs_are_refused():
    with pytest.raises(InvalidInputError, match=r"parameter 'cx': default is complex"):
        Parameter("cx", 1.0 + 2.0j)
    with pytest.raises(InvalidInputError, match=r"parameter 'cx': default is complex"):
        Parameter("cx", np.array([1.0 + 2.0j]))
    with pytest.raises(InvalidInputError, match=r"fixed value of 'cx' is complex"):
        Parametrization(fixed={"cx": 1j}).bind(obstacle_problem().parameters)
    with pytest.raises(InvalidInputError, match=r"warm-start inputs is complex"):
        WarmStart.from_inputs(torch.zeros(1, N, 2, dtype=torch.complex128))
    mpc = LinearizedMPC(obstacle_problem(), LayerConfig(jacobians="torch"))
    far = {"cx": 5.0, "cy": 5.0}
    bad = WarmStart(torch.full((1, N, 2), float("nan"), dtype=F64))
    with pytest.raises(InvalidInputError, match=r"warm start u \(inputs\) contains a non-finite"):
        mpc(_moving(1), None, far, warm=bad)
    res = mpc(_moving(1), None, far)
    wrong = WarmStart(res.warm.u, res.warm.x[:, :-1])
    with pytest.raises(InvalidInputError, match=r"warm start has states of shape \(1, 8, 4\)"):
        mpc(_moving(1), None, far, warm=wrong)


# ---------------------------------------------------------------------------- property-based
# (hypothesis comes with the 'dev' extra; without it these two tests are skipped, the others run)
try:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st
except ImportError:  # pragma: no cover

    class _Absent:
        """Stands for hypothesis' names so the decorators below still evaluate."""

        too_slow = None

        def __getattr__(self, name):
            return lambda *args, **kwargs: None

    st = HealthCheck = _Absent()  # type: ignore[assignment, misc]

    def given(*args, **kwargs):  # type: ignore[no-redef]
        return pytest.mark.skip(reason="the 'dev' extra provides hypothesis")

    def settings(*args, **kwargs):  # type: ignore[no-redef]
        return lambda f: f


_LAYERS: dict[bool, LinearizedMPC] = {}


def _layer(soft: bool) -> LinearizedMPC:
    if soft not in _LAYERS:
        _LAYERS[soft] = LinearizedMPC(obstacle_problem(soft))
    return _LAYERS[soft]


@settings(
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
    max_examples=20,
)
@given(
    batch=st.integers(1, 5),
    data=st.data(),
    soft=st.booleans(),
    lanes=st.lists(st.integers(-20, 20), min_size=5, max_size=5, unique=True),
)
def test_property_the_element_and_stage_on_the_centre_are_named(batch, data, soft, lanes):
    """A random batch, one element's centre exactly on its rollout at a random stage: the
    error names that element and stage, and no other element."""
    bad = data.draw(st.integers(0, batch - 1), label="bad element")
    stage = data.draw(st.integers(1, N - 1), label="stage")
    mpc = _layer(soft)
    x0 = _moving(batch)
    x0[:, 1] = 0.1 * torch.tensor(lanes[:batch], dtype=F64)  # one lane each
    runtime = _centres_on_rollout(mpc, x0, {bad: stage})
    with pytest.raises(NonFiniteLinearizationError) as err:
        mpc(x0, None, runtime)
    assert (err.value.batch_index, err.value.stage, err.value.elements) == (bad, stage, [bad])


@settings(
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
    max_examples=20,
)
@given(cx=st.floats(-1.0, 3.0), cy=st.one_of(st.floats(-1.0, -0.05), st.floats(0.05, 1.0)))
def test_property_a_centre_off_the_rollout_gives_a_finite_plan(cx, cy):
    """Centres anywhere off the rollout (the soft row: always feasible): a finite plan, a
    certified status and a finite gradient, never the non-finite error."""
    mpc = _layer(True)
    x0 = _moving(1)
    x0[0, 3] = 0.0  # along y = 0: cy != 0 keeps the centre off the rollout
    x0 = x0.requires_grad_(True)
    res = mpc(x0, None, {"cx": cx, "cy": cy})
    assert res.info.status == ["solved"]
    assert bool(torch.isfinite(res.u).all()) and bool(torch.isfinite(res.x).all())
    (g,) = torch.autograd.grad(res.u[0, 0].sum(), x0)
    assert bool(torch.isfinite(g).all())
