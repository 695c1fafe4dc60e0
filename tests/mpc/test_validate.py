"""The public validation module: what check_number and check_count accept and refuse."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lmpcil.mpc.errors import InvalidInputError
from lmpcil.mpc.validate import check_count, check_number


@pytest.mark.parametrize(
    "value, expected",
    [
        (2, 2.0),
        (2.5, 2.5),
        (np.float32(3.0), 3.0),
        (np.int64(6), 6.0),
        (np.array(2.5), 2.5),
        (torch.tensor([4.0]), 4.0),
        (torch.tensor(7, dtype=torch.int32), 7.0),
    ],
)
def test_real_scalars_are_accepted_as_floats(value, expected):
    out = check_number(value, "x")
    assert type(out) is float and out == expected


@pytest.mark.parametrize(
    "value, says",
    [
        (True, "must be a real number"),
        (np.True_, "must be a real number"),
        ("2.0", "must be a real number"),
        (b"2", "must be a real number"),
        (bytearray(b"2"), "must be a real number"),
        (1j, "must be a real number"),
        (np.array(["2.0"]), "got dtype <U3"),
        (np.array([True], dtype=object), "got dtype object"),
        (torch.tensor(True), "got dtype torch.bool"),
        (torch.tensor(1 + 2j), "got dtype torch.complex"),
        (np.timedelta64(2, "s"), "must be a real number"),
        (10**400, "must be a real number"),
        (np.array([1.0, 2.0]), "must be a scalar, got shape (2,)"),
        (torch.tensor(2.0, requires_grad=True), "requires grad"),
        (math.nan, "must be finite"),
        (math.inf, "must be finite"),
        (None, "must be a real number"),
    ],
)
def test_what_is_not_one_finite_real_number_is_refused_with_its_reason(value, says):
    with pytest.raises(InvalidInputError, match="^x ") as err:
        check_number(value, "x")
    assert says in str(err.value)


def test_bounds_open_and_closed():
    assert check_number(0.0, "x", low=0.0) == 0.0
    with pytest.raises(InvalidInputError, match=r"x must be > 0, got 0.0"):
        check_number(0.0, "x", low=0.0, open_low=True)
    assert check_number(1.0, "x", high=1.0) == 1.0
    with pytest.raises(InvalidInputError, match=r"x must be < 1, got 1.0"):
        check_number(1.0, "x", high=1.0, open_high=True)
    with pytest.raises(InvalidInputError, match=r"x must be <= 1, got 1.5"):
        check_number(1.5, "x", high=1.0)


@pytest.mark.parametrize("value", [True, 2.0, "3", -1, None])
def test_counts_are_integers_at_least_the_bound(value):
    with pytest.raises(InvalidInputError, match=r"n must be an integer >= 0, got .* \(why\)"):
        check_count(value, "n", 0, what="why")


def test_counts_come_back_as_python_ints():
    out = check_count(np.int64(3), "n", 1)
    assert type(out) is int and out == 3


def test_layer_config_checks_every_option_when_built():
    from lmpcil.mpc import LayerConfig, MapGradient

    for bad, says in [
        (dict(sqp_tol=math.nan), "sqp_tol must be finite"),
        (dict(sqp_tol=-1.0), "sqp_tol must be >= 0"),
        (dict(warm_start="no"), "warm_start must be True or False"),
        (dict(warm_active_set=None), "warm_active_set must be True or False"),
        (dict(solver_options=[1]), "solver_options must be a mapping"),
        (dict(grad=MapGradient), r"grad=MapGradient is the class: call it, grad=MapGradient\(\)"),
        (dict(grad=MapGradient(), diff="cvxpylayers"), r"grad=MapGradient\(\.\.\.\) \(or 'map'\)"),
    ]:
        with pytest.raises(InvalidInputError, match=says):
            LayerConfig(**bad)
    assert LayerConfig(sqp_tol=0).sqp_tol == 0.0


def test_a_warm_start_says_whether_its_shape_or_its_values_are_wrong():
    from lmpcil.mpc import WarmStart

    with pytest.raises(InvalidInputError, match=r"must have shape \(batch, N, nu\), got \(2, 3\)"):
        WarmStart.from_inputs(torch.zeros(2, 3, dtype=torch.float64))
    u = torch.zeros(2, 3, 1, dtype=torch.float64)
    u[1, 2, 0] = math.nan
    with pytest.raises(InvalidInputError, match=r"non-finite value .* at index \(1, 2, 0\)"):
        WarmStart.from_inputs(u)
