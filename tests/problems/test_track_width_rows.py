"""Lane rows that follow a road's own width (``LaneKeepingConfig(lane_width="track")``): a
nonlinear row where the width varies, the box rows where it does not; the planned states on the
narrowing edge, gradients against central differences with the rows active, the NLP layer on
the same declaration (``lmpcil lap`` with the road's width: tests/studies/test_lap_checks.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _gradcheck import fd_gradient, gradient, rel_error
from conftest import F64

from lmpcil.errors import InvalidInputError
from lmpcil.mpc import LayerConfig
from lmpcil.problems.lane_keeping import (
    QPMPC,
    LaneKeepingConfig,
    lane_half_width_of,
    lane_keeping_problem,
)
from lmpcil.road import Segment, Track, load_track

SEGS = (
    Segment("straight", 60.0),
    Segment("clothoid", 20.0, 0.0, 0.01),
    Segment("arc", 60.0, 0.01, 0.01),
)
#: 4.5 m, narrowing to 3.0 m between s = 10 and 30 m
NARROWING = ([0.0, 10.0, 30.0, 140.0], [4.5, 4.5, 3.0, 3.0])
THETA = {"W_d": 10.0, "dbar": 3.0, "W_th": 1.0, "W_dd": 1.0}  # pushes the car to the left edge


@pytest.fixture(scope="module")
def road():
    return Track(SEGS, name="narrowing", closed=False, lane_width=NARROWING)


def converged(**kw):
    return LayerConfig(sqp_iters=50, sqp_tol=1e-11, **kw)


def test_planned_states_meet_the_width_at_their_own_station(road):
    mpc = QPMPC(road, config=LaneKeepingConfig(lane_width="track", layer=converged()))
    assert type(mpc.problem.constraints[0]).__name__ == "Nonlinear"
    x0 = torch.zeros(1, 6, dtype=F64)
    x0[0, 2] = 2.0
    res = mpc(x0, THETA)
    s, d = res.x[0, 1:, 2], res.x[0, 1:, 3]
    half = 0.5 * road.lane_width(s)
    active = res.info.active_lane[0]
    assert active.shape == (20,) and 0 < int(active.sum()) < 20
    assert torch.all(d <= half + 1e-7)
    assert torch.allclose(d[active], half[active], atol=1e-7)
    # the constant 4.5 m lane lets the plan leave the narrowed road
    wide = QPMPC(road, config=LaneKeepingConfig(lane_width=4.5, layer=converged()))
    d_wide = wide(x0, THETA).x[0, 1:, 3]
    assert (d_wide > half + 0.05).any()
    assert lane_half_width_of(road, mpc.config, s).tolist() == half.tolist()


def test_whole_car_rows_follow_the_width_less_the_car(road):
    cfg = LaneKeepingConfig(lane_width="track", hold_whole_car=True, layer=converged())
    mpc = QPMPC(road, config=cfg)
    x0 = torch.zeros(1, 6, dtype=F64)
    res = mpc(x0, THETA)
    s, d = res.x[0, 1:, 2], res.x[0, 1:, 3]
    half = 0.5 * (road.lane_width(s) - cfg.car_width)
    assert torch.all(d <= half + 1e-7) and res.info.active_lane.any()


@pytest.mark.parametrize("sqp", [False, True], ids=["rti", "sqp"])
def test_gradients_with_the_varying_rows_active(road, sqp):
    # grad="map": the derivative of the layer's whole map, linearization point included (what
    # central differences of its output measure; tests/problems/test_whole_map_problems.py)
    layer = converged(grad="map") if sqp else LayerConfig(grad="map")
    mpc = QPMPC(road, config=LaneKeepingConfig(lane_width="track", layer=layer))
    x0 = torch.tensor(
        [[0.1, 0.02, 5.0, 1.0, 0.05, 0.0], [-0.1, 0.0, 20.0, -0.5, 0.0, 0.01]], dtype=F64
    )
    theta = torch.tensor([[10.0, 3.0, 1.0, 1.0], [3.0, -2.5, 0.5, 0.3]], dtype=F64)
    w = torch.randn(2, 20, 1, generator=torch.Generator().manual_seed(1), dtype=F64)

    def loss(res):
        return (res.u * w).sum(dim=(1, 2)) + res.x[..., 3].pow(2).sum(1)

    g, res = gradient(mpc, loss, x0, theta)
    active = res.info.active_lane
    assert active.any(dim=1).all() and not active.all()
    assert rel_error(g, fd_gradient(mpc, loss, x0, theta)) < 1e-5


def test_nlp_layer_solves_the_same_declaration(road):
    pytest.importorskip("casadi")
    from lmpcil.problems.lane_keeping import LaneKeepingNLP

    cfg = LaneKeepingConfig(lane_width="track", layer=converged())
    x0 = torch.zeros(1, 6, dtype=F64)
    x0[0, 2] = 2.0
    qp = QPMPC(road, config=cfg)(x0, THETA)
    nlp = LaneKeepingNLP(road, config=cfg, tol=1e-12)(x0, THETA)
    assert torch.allclose(qp.u, nlp.u, atol=1e-6)
    assert torch.allclose(qp.x, nlp.x, atol=1e-6)


def test_a_constant_road_width_gives_the_box_rows():
    plain = load_track()
    own = Track(plain.segments, lane_width=4.5)
    x0 = torch.tensor([[0.3, 0.05, 100.0, 1.5, 0.15, 0.0]], dtype=F64)
    theta = {"W_d": 10.0, "dbar": 2.3, "W_th": 0.2, "W_dd": 1.0}
    a = QPMPC(own, config=LaneKeepingConfig(lane_width="track"))
    b = QPMPC(plain, config=LaneKeepingConfig(lane_width=4.5))
    assert type(a.problem.constraints[0]).__name__ == "Box"
    ra, rb = a(x0, theta), b(x0, theta)
    assert torch.equal(ra.u, rb.u) and torch.equal(ra.x, rb.x)


def test_track_width_errors(road):
    with pytest.raises(InvalidInputError, match="needs a road with its own lane width"):
        QPMPC(load_track(), config=LaneKeepingConfig(lane_width="track"))
    with pytest.raises(InvalidInputError, match="a number \\[m\\] or 'track'"):
        LaneKeepingConfig(lane_width="road")
    # the car is checked when the lane is the road's too (its width checked with the road)
    with pytest.raises(InvalidInputError, match="car_width must be a real number, got 'x'"):
        LaneKeepingConfig(lane_width="track", car_width="x")
    with pytest.raises(InvalidInputError, match="car_width must be > 0"):
        LaneKeepingConfig(lane_width="track", car_width=-1.0)
    with pytest.raises(InvalidInputError, match="hold_whole_car must be True or False"):
        LaneKeepingConfig(lane_width="track", hold_whole_car="yes")
    narrow = Track(SEGS, closed=False, lane_width=([0.0, 50.0, 140.0], [3.0, 1.5, 3.0]))
    with pytest.raises(InvalidInputError, match="narrowest lane of .* narrower than the car"):
        lane_keeping_problem(narrow, lane_width="track")
    with pytest.raises(InvalidInputError, match="per station"):
        _ = LaneKeepingConfig(lane_width="track").lane_half_width
    # a margin that leaves no lane where the road narrows
    x0 = torch.zeros(1, 6, dtype=F64)
    x0[0, 2] = 25.0
    with pytest.raises(InvalidInputError, match="lane_margin leaves no lane for batch element 0"):
        _with_margin(road, x0, 1.6)
    # the number still works on a road with its own width (the user's choice)
    assert QPMPC(road, config=LaneKeepingConfig(lane_width=3.5)).config.lane_width == 3.5


def _with_margin(road, x0, margin):
    from lmpcil.problems.lane_keeping import LaneKeepingParametrization

    par = LaneKeepingParametrization(fixed={"lane_margin": margin})
    mpc = QPMPC(road, config=LaneKeepingConfig(lane_width="track"), parametrization=par)
    return mpc(x0, THETA)


def test_metrics_count_violations_against_the_width_at_each_sample():
    from lmpcil.metrics import safety, time_to_lane_crossing, trajectory_metrics

    d = np.array([0.0, 1.6, 1.9, 2.0])
    w = np.array([3.0, 3.0, 4.5, 3.5])
    sf = safety(d, w)
    assert sf.violations == 2 and sf.max_excursion_m == pytest.approx(0.25)
    assert safety(d, 3.0).violations == 3
    tlc = time_to_lane_crossing(d, np.full(4, 0.01), 10.0, w)
    assert tlc[0] == pytest.approx(1.5 / (10.0 * np.sin(0.01)))
    m = trajectory_metrics(d, None, lane_width=w)
    assert m["safety_violations"] == 2
    with pytest.raises(InvalidInputError, match="lane_width must be > 0 at every sample"):
        safety(d, np.array([3.0, 0.0, 3.0, 3.0]))
    with pytest.raises(InvalidInputError, match="lane_width"):
        safety(d, np.array([3.0, 3.0]))
    # one width in an array is a number, as before
    assert safety(d, np.array([3.0])).violations == safety(d, 3.0).violations


# (``lmpcil lap`` on this road, with its own width: tests/studies/test_lap_checks.py)
