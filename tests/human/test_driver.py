"""Tests of lmpcil.driver: the two-point human steering model and its driving loop."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError, UnknownOptionError
from lmpcil.human import (
    DriverParams,
    HumanDriver,
    StyleD1,
    StyleD2,
    drive,
    style_for,
)
from lmpcil.human.driver import StyleState, _ou_coefficients
from lmpcil.road import build_curve_track
from lmpcil.vehicle import NonlinearPlant, VehicleParams

torch.set_num_threads(1)


ARC = 40.0 * math.pi - 15.0  # arc length of a 180-degree turn with 15 m clothoids, R = 40 m


@pytest.fixture(scope="module")
def small_track():
    """A closed oval of about 330 m (two 180-degree left turns)."""
    return build_curve_track(
        [40.0, 40.0], [(1, 40.0, 15.0, ARC), (1, 40.0, 15.0, ARC)], name="oval"
    )


# --------------------------------------------------------------------------------- parameters
def test_params_defaults_and_wheel_gains():
    p = DriverParams()
    kf, kn, ki = p.wheel_gains
    c = p.gain_scale / p.steering_ratio
    assert (kf, kn, ki) == pytest.approx((16 * c, 4 * c, 3 * c))
    assert 0.12 <= p.perception_delay <= 0.2
    assert p.neuromuscular_lag == pytest.approx(0.1)
    assert set(p.to_dict()) == {f.name for f in dataclasses.fields(p)}


@pytest.mark.parametrize(
    "field,value",
    [
        ("near_distance", 0.0),
        ("k_far", -1.0),
        ("noise_std", -0.1),
        ("dt", math.nan),
        ("gain_scale", True),
    ],
)
def test_params_rejects_bad_values(field, value):
    with pytest.raises(InvalidInputError, match=field):
        DriverParams(**{field: value})


def test_style_rejects_bad_range():
    with pytest.raises(InvalidInputError, match="offset_range"):
        StyleD1(offset_range=(-0.2, -0.4))
    with pytest.raises(InvalidInputError):
        style_for("D3")


def test_ou_coefficients_are_stationary():
    a, b = _ou_coefficients(0.1, 0.8, 0.5)
    assert a == pytest.approx(math.exp(-0.1 / 0.8))
    assert a * a * 0.25 + b * b == pytest.approx(0.25)


# --------------------------------------------------------------------------------- styles
def test_style_d2_shifts_to_inner_side_and_d1_keeps_right():
    state = StyleState(lap_offset=-0.2, offset=-0.2, wander=0.0, inner_factor=1.0)
    d2 = StyleD2()
    kb = np.array([-0.014, -0.005, 0.0, 0.005, 0.014])
    tg = d2.target(kb, state, limit=3.0)
    assert np.all(np.diff(tg) > 0)  # more left for more left curvature
    assert tg[-1] > 1.5 and tg[0] < -1.5 and tg[2] == pytest.approx(-0.2)
    assert np.all(np.abs(tg) <= 3.0)
    tight = d2.target(np.array([1.0]), state, limit=1.0)
    assert tight[0] == pytest.approx(1.0)  # clipped to the limit
    d1 = StyleD1()
    assert np.all(d1.target(kb, state, limit=1.25) == pytest.approx(-0.2))


def test_style_lap_draws_stay_in_range():
    rng = np.random.default_rng(0)
    st = StyleD1()
    state = StyleState()
    st.new_lap(state, rng, first=True)
    assert state.offset == state.lap_offset
    for _ in range(50):
        st.new_lap(state, rng, first=False)
        assert -0.45 <= state.lap_offset <= -0.30
    for _ in range(2000):
        st.advance(state, 0.1, rng)
    assert -0.45 <= state.offset <= -0.30


# --------------------------------------------------------------------------------- perception
def test_visual_angles_geometry(track):
    drv = HumanDriver(track, StyleD1(), seed=0)
    drv.style_state = StyleState(lap_offset=0.0, offset=0.0)
    # on the first straight, on the centerline, heading along the road: both points ahead
    near, far = drv.visual_angles(0.0, (0.0, 0.0, 0.0), 13.9)
    assert near == pytest.approx(0.0, abs=1e-9)
    assert abs(far) < 1e-2  # the far point (27.8 m) is still on the straight (51 m)
    # 0.5 m right of the path: the near point appears to the left (positive angle)
    near, _ = drv.visual_angles(0.0, (0.0, -0.5, 0.0), 13.9)
    assert near == pytest.approx(math.atan2(0.5, drv.params.near_distance), rel=1e-6)
    # heading 0.1 rad to the left: the points appear to the right
    near, far = drv.visual_angles(0.0, (0.0, 0.0, 0.1), 13.9)
    assert near == pytest.approx(-0.1, abs=1e-6) and far < -0.09


def test_driver_does_not_use_the_mpc():
    import lmpcil.human.driver as driver_module

    src = Path(driver_module.__file__).read_text()
    mods = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.ImportFrom):
            mods.add(node.module or "")
        elif isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
    banned = {"mpc", "qp", "solvers", "osqp_adjoint", "cvxpylayers", "simulate"}
    assert not any(m.split(".")[-1] in banned for m in mods)


def test_tlc_correction_steers_away_from_the_edge(track):
    params = DriverParams(noise_std=0.0)
    drv = HumanDriver(track, StyleD1(), params, seed=0)
    x = torch.tensor([0.0, 0.0, 5.0, 1.8, 0.05, 0.0], dtype=torch.float64)
    gx, gy, gp = (float(v) for v in track.to_cartesian(x[2], x[3], x[4]))
    assert drv.tlc(1.8, 0.05, 0.0, 13.9) < params.tlc_threshold
    drv.reset(x, (gx, gy, gp), 13.9)
    u = drv.act(x, (gx, gy, gp), 13.9)
    assert u < 0  # steer right, back into the lane
    no_tlc = HumanDriver(track, StyleD1(), dataclasses.replace(params, tlc_gain=0.0), seed=0)
    no_tlc.reset(x, (gx, gy, gp), 13.9)
    assert u < no_tlc.act(x, (gx, gy, gp), 13.9)


def test_steering_rate_respects_limit(track):
    drv = HumanDriver(track, StyleD2(), DriverParams(max_steering_rate=0.01), seed=0)
    x = torch.tensor([0.0, 0.0, 0.0, -3.0, 0.0, 0.0], dtype=torch.float64)
    pose = tuple(float(v) for v in track.to_cartesian(x[2], x[3], x[4]))
    drv.reset(x, pose, 13.9)
    for _ in range(5):
        assert abs(drv.act(x, pose, 13.9)) <= 0.01 + 1e-12


# --------------------------------------------------------------------------------- driving
def test_drive_is_seeded_and_cuts_laps(small_track):
    def run(seed, max_steps=None):
        drv = HumanDriver(small_track, StyleD2(), seed=seed)
        plant = NonlinearPlant(VehicleParams(), small_track, substeps=4)
        return drive(small_track, drv, plant, laps=2, max_steps=max_steps)

    a = run(3)
    assert len(a) == 2
    n_lap = small_track.length / (13.8889 * 0.1)
    for rec in a:
        cols = rec.columns
        assert abs(cols["time"].size - n_lap) <= 0.06 * n_lap  # inner line is shorter
        assert cols["time"][0] == 0.0 and np.all(np.diff(cols["time"]) > 0)
        assert cols["s"][0] < 1.5 and cols["s"][-1] > small_track.length - 1.5
        assert np.all(np.abs(cols["d"]) < 4.0)
        # the oval turns left: a D2 driver keeps to the inner (left) side in the curves
        in_curve = cols["curvature"] > 0.02
        assert np.mean(cols["d"][in_curve]) > 1.0
    # lap 2 continues from lap 1's end state
    d1 = a[0].columns["d"]
    assert abs(a[1].columns["d"][0] - d1[-1]) <= np.max(np.abs(np.diff(d1))) + 1e-12
    b, c = run(3, max_steps=40), run(4, max_steps=40)
    for k in b[0].columns:
        np.testing.assert_array_equal(b[0].columns[k], a[0].columns[k][:40])
    assert not np.array_equal(b[0].columns["d"], c[0].columns["d"])


def test_drive_max_steps_and_bad_laps(small_track):
    drv = HumanDriver(small_track, StyleD1(), seed=0)
    recs = drive(
        small_track,
        drv,
        NonlinearPlant(VehicleParams(), small_track, substeps=2),
        laps=3,
        max_steps=25,
    )
    assert len(recs) == 1 and recs[0].columns["s"].size == 25
    with pytest.raises(InvalidInputError):
        drive(small_track, drv, NonlinearPlant(VehicleParams(), small_track), laps=0)


def test_unknown_plant_option():
    from lmpcil.human import generate_demos

    with pytest.raises(UnknownOptionError):
        generate_demos("/nonexistent-never-written", plant="mpc")
