"""A user's mistakes in a declaration give a specific error when the layer is built (or, for
bounds that depend on parameters, when it is called), never a silent wrong answer: each case
names the declaration item, what was expected and what came."""

from __future__ import annotations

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
)
from lmpcil.mpc.errors import InfeasibleError, InvalidInputError


def _di(x, u, p, mx):
    pos, vel = mx.unstack(x)
    (acc,) = mx.unstack(u)
    return mx.stack([vel, acc])


def problem(**changes) -> MPCProblem:
    """A double integrator, 15 stages, with the given items replaced."""
    args = dict(
        dynamics=Dynamics(states=("p", "v"), inputs=("a",), ode=_di, dt=0.1),
        horizon=15,
        cost=(LSQ("pos", states=("p",), weight=1.0, reference=1.0), LSQ("u", inputs=("a",))),
        constraints=(Box("acc", inputs=("a",), lower=-1.0, upper=1.0),),
    )
    args.update(changes)
    return MPCProblem(**args)


def _ode(n):
    return lambda x, u, p, mx: mx.stack([*mx.unstack(x), *mx.unstack(u)][:n])


CASES = {
    "input box lower > upper": (
        dict(constraints=(Box("acc", inputs=("a",), lower=1.0, upper=-1.0),)),
        r"Box 'acc': lower bound 1.0 is above the upper bound -1.0",
    ),
    "state box lower > upper": (
        dict(
            constraints=(
                Box("speed", states=("v",), lower=[2.0], upper=[-2.0], stages=slice(1, None)),
            )
        ),
        r"Box 'speed': lower bound 2.0 is above the upper bound -2.0 at index \(0,\)",
    ),
    "ode with 1 component for 2 states": (
        dict(dynamics=Dynamics(states=("p", "v"), inputs=("a",), ode=_ode(1), dt=0.1)),
        r"Dynamics ode returned 1 components .* expected 2; .* one derivative per state \(p, v\)",
    ),
    "ode with 3 components for 2 states": (
        dict(dynamics=Dynamics(states=("p", "v"), inputs=("a",), ode=_ode(3), dt=0.1)),
        r"Dynamics ode returned 3 components .* expected 2",
    ),
    "step of the wrong size": (
        dict(dynamics=Dynamics(states=("p", "v"), inputs=("a",), step=lambda x, u, p: x[..., :1])),
        r"Dynamics step returned 1 components .* expected 2",
    ),
    "non-finite model at the sample point": (
        dict(
            dynamics=Dynamics(
                states=("p", "v"),
                inputs=("a",),
                ode=lambda x, u, p, mx: mx.stack([mx.unstack(x)[1], 1.0 / mx.unstack(x)[1]]),
            )
        ),
        r"Dynamics ode is not finite at the sample point .* Dynamics\(sample=\(x, u\)\)",
    ),
    "nonlinear row count": (
        dict(
            constraints=(
                Nonlinear(
                    "comfort",
                    h=lambda x, u, p, mx: mx.stack(list(mx.unstack(x))),
                    rows=1,
                    upper=1.0,
                ),
            )
        ),
        r"Nonlinear 'comfort': h returned 2 rows .* expected 1",
    ),
    "a user function that raises": (
        dict(
            dynamics=Dynamics(
                states=("p", "v"), inputs=("a",), ode=lambda x, u, p, mx: p["drag"] * x
            )
        ),
        r"Dynamics ode failed when evaluated at the sample point .*KeyError",
    ),
    "a rollout of the wrong shape": (
        dict(
            dynamics=Dynamics(
                states=("p", "v"), inputs=("a",), ode=_di, rollout=lambda x0, us, p: x0
            )
        ),
        r"Dynamics rollout returned \(1, 2\) .* expected the states \(1, 3, 2\)",
    ),
    "a rollout of another model": (
        dict(
            dynamics=Dynamics(
                states=("p", "v"),
                inputs=("a",),
                ode=_di,
                sample=((0.0, 1.0), (0.5,)),
                rollout=lambda x0, us, p: x0.unsqueeze(1).expand(1, us.shape[1] + 1, 2),
            )
        ),
        r"Dynamics rollout differs from repeated steps of the model by",
    ),
    "a stage slice beyond the horizon": (
        dict(cost=(LSQ("pos", states=("p",), reference=1.0, stages=slice(1, 30)),)),
        r"'pos': stages slice\(1, 30, None\) reach stage 30, outside 0..15",
    ),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_bad_declarations_are_refused_by_name(case):
    changes, message = CASES[case]
    with pytest.raises(InvalidInputError, match=message):
        LinearizedMPC(problem(**changes), LayerConfig())


def test_a_sample_point_makes_a_model_checkable_where_zero_is_not():
    def ode(x, u, p, mx):
        pos, vel = mx.unstack(x)
        (acc,) = mx.unstack(u)
        return mx.stack([vel, acc / vel])  # not defined at v = 0

    dyn = Dynamics(states=("p", "v"), inputs=("a",), ode=ode, sample=([0.0, 1.0], [0.0]))
    mpc = LinearizedMPC(problem(dynamics=dyn))
    res = mpc(torch.tensor([[0.0, 1.0]], dtype=F64))
    assert res.info.status == ["solved"]
    with pytest.raises(InvalidInputError, match=r"Dynamics.sample must be .* sizes \(2, 1\)"):
        Dynamics(states=("p", "v"), inputs=("a",), ode=ode, sample=([0.0], [0.0]))


def test_parametric_bounds_are_checked_per_element_at_the_call():
    pb = problem(
        constraints=(Box("acc", inputs=("a",), lower="lo", upper=1.0),),
        parameters=(Parameter("lo", -1.0, kind="runtime"),),
    )
    mpc = LinearizedMPC(pb)
    lo = torch.tensor([-1.0, 2.0, 0.0, 3.0], dtype=F64)
    with pytest.raises(InvalidInputError, match=r"'acc': lower bound 2 .* element\(s\) \[1, 3\]"):
        mpc(torch.zeros(4, 2, dtype=F64), None, {"lo": lo})
    ok = mpc(torch.zeros(4, 2, dtype=F64), None, {"lo": torch.full((4,), -0.5, dtype=F64)})
    assert ok.info.status == ["solved"] * 4


def test_osqp_never_raises_its_bare_exception():
    """Rows OSQP would refuse (lower > upper) come back as an infeasibility naming them."""
    from lmpcil.mpc.backends import make_backend

    backend = make_backend("osqp")
    H = torch.eye(2, dtype=F64).expand(1, 2, 2).numpy().copy()
    sol = backend.solve(
        H,
        torch.zeros(1, 2, dtype=F64).numpy(),
        torch.eye(2, dtype=F64).expand(1, 2, 2).numpy().copy(),
        torch.tensor([[0.0, 1.0]], dtype=F64).numpy(),
        torch.tensor([[1.0, -1.0]], dtype=F64).numpy(),
    )
    assert sol.status == ["infeasible"] and sol.infeasible_rows[0].tolist() == [1]
    pb = problem(
        constraints=(Box("acc", inputs=("a",), lower="lo", upper=1.0),),
        parameters=(Parameter("lo", -1.0, kind="runtime"),),
    )
    mpc = LinearizedMPC(pb, LayerConfig(solver="osqp"))
    assert mpc(torch.zeros(1, 2, dtype=F64), None, {"lo": torch.zeros(1, dtype=F64)}).u.shape
    with pytest.raises((InvalidInputError, InfeasibleError)):
        mpc(torch.zeros(1, 2, dtype=F64), None, {"lo": torch.full((1,), 2.0, dtype=F64)})
