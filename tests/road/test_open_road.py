"""Open roads: a track file may declare ``"closed": false``; such a road is never wrapped.

Beyond its ends the road continues as the arc of its end curvature (so a prediction horizon
near the end sees a smooth road); the closed loop, the plants, the human driver, the
demonstrations and the command line drive it once from start to end.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import F64

from lmpcil.cli import main
from lmpcil.errors import DataFormatError, InvalidInputError
from lmpcil.road import Segment, Track, load_track

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "open-road.json"


def _road() -> Track:
    """Starts on a left arc (kappa 0.01), ends on a right arc (kappa -0.02): the ends differ,
    so any wrap-around would show."""
    return Track(
        [
            Segment("arc", 30.0, 0.01, 0.01),
            Segment("clothoid", 20.0, 0.01, 0.0),
            Segment("straight", 40.0, 0.0, 0.0),
            Segment("clothoid", 25.0, 0.0, -0.02),
            Segment("arc", 35.0, -0.02, -0.02),
        ],
        name="road",
        x0=3.0,
        y0=-2.0,
        psi0=0.4,
        closed=False,
    )


def test_open_road_needs_no_closure_and_no_wrap_continuity(tmp_path):
    road = _road()
    assert not road.closed and road.length == pytest.approx(150.0)
    assert "open road" in repr(road) and len(road.curves()) == 2
    from lmpcil.road import plot_track

    fig = plot_track(road, lane_width=4.0)
    ax = fig.axes[0]
    assert "open road" in ax.get_title()
    assert "end" in [h.get_label() for h in ax.get_legend().legend_handles]
    # a closed lap of the same segments is refused: the curvature jumps at the wrap-around
    with pytest.raises(InvalidInputError, match="last -> first"):
        Track(road.segments)
    path = road.save(tmp_path / "road.json")
    data = json.loads(path.read_text())
    assert data["closed"] is False
    back = Track.load(path)  # far from closing, accepted because it says it is open
    assert not back.closed and back.length == pytest.approx(road.length)
    assert back.closure_error()[0] > 50.0
    # a closed lap writes no "closed" key (files of earlier versions stay byte-identical)
    assert "closed" not in load_track().to_dict()


def test_closed_key_is_checked(tmp_path):
    data = _road().to_dict()
    data["closed"] = "no"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match="'closed'.*true.*false"):
        Track.load(path)
    with pytest.raises(InvalidInputError, match="closed must be True"):
        Track(_road().segments, closed="no")  # type: ignore[arg-type]


def test_not_closing_lap_error_says_how_to_declare_an_open_road(tmp_path):
    path = Track([Segment("arc", 10.0, 0.01, 0.01)], name="arc").save(tmp_path / "arc.json")
    with pytest.raises(DataFormatError, match='"closed": false'):
        Track.load(path)
    data = json.loads(path.read_text())
    data["closed"] = False
    path.write_text(json.dumps(data))
    assert Track.load(path).length == pytest.approx(10.0)


def test_curvature_heading_hold_beyond_the_ends_and_do_not_wrap():
    road = _road()
    L = road.length
    s = torch.tensor([-30.0, -1e-9, 0.0, 10.0, 60.0, L - 1e-9, L, L + 5.0, L + 80.0], dtype=F64)
    k = road.curvature(s)
    assert torch.allclose(k[:4], torch.full((4,), 0.01, dtype=F64))
    assert float(k[4]) == 0.0
    assert torch.allclose(k[5:], torch.full((4,), -0.02, dtype=F64))
    # a periodic lookup would have returned kappa(5) = 0.01 at L + 5
    assert float(road.curvature(L + 5.0)) != pytest.approx(float(road.curvature(5.0)))
    dk = road.curvature_derivative(s)
    assert float(dk[0]) == 0.0 and float(dk[-1]) == 0.0 and float(dk[-2]) == 0.0
    # the heading integrates the held curvature and never adds a lap's turn
    psi = road.heading(s)
    assert float(psi[0]) == pytest.approx(0.4 - 0.01 * 30.0, abs=1e-12)
    assert float(psi[-1]) == pytest.approx(float(road.heading(L)) - 0.02 * 80.0, abs=1e-12)
    # one search table for torch, NumPy and the fast path
    kn, sn = road.curvature_and_slope_numpy(s.numpy())
    kt, st = road.curvature_and_slope_unchecked(s)
    np.testing.assert_allclose(kn, k.numpy(), atol=1e-15)
    np.testing.assert_allclose(kt.numpy(), k.numpy(), atol=1e-15)
    np.testing.assert_allclose(sn, st.numpy(), atol=1e-15)
    np.testing.assert_allclose(sn, dk.numpy(), atol=1e-15)


def test_centerline_continues_on_the_end_arcs():
    road = _road()
    L = road.length
    s = torch.tensor([-40.0, -5.0, 0.0, 75.0, L, L + 3.0, L + 60.0], dtype=F64, requires_grad=True)
    x, y, psi = road.centerline(s)
    # d(x, y)/ds = (cos psi, sin psi) everywhere, beyond the ends included
    gx = torch.autograd.grad(x.sum(), s, retain_graph=True)[0]
    gy = torch.autograd.grad(y.sum(), s, retain_graph=True)[0]
    np.testing.assert_allclose(gx.numpy(), torch.cos(psi).detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(gy.numpy(), torch.sin(psi).detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(psi.detach().numpy(), road.heading(s.detach()).numpy(), atol=1e-12)
    # second derivatives are finite and equal the curvature's: d2x/ds2 = -kappa sin psi,
    # also beyond a straight end (no sinc singularity)
    for r in (road, Track.load(EXAMPLE)):
        sg = torch.tensor([-40.0, -5.0, 20.0, r.length + 3.0, r.length + 60.0], dtype=F64)
        sg.requires_grad_(True)
        xg, yg, pg = r.centerline(sg)
        g1 = torch.autograd.grad(xg.sum(), sg, create_graph=True)[0]
        g2 = torch.autograd.grad(g1.sum(), sg)[0]
        want = -r.curvature(sg.detach()) * torch.sin(pg.detach())
        np.testing.assert_allclose(g2.numpy(), want.numpy(), atol=1e-12)
    # continuous at both ends
    for at in (0.0, L):
        a = road.centerline(torch.tensor([at - 1e-7, at + 1e-7], dtype=F64))
        for c in a:
            assert abs(float(c[1] - c[0])) < 1e-6
    # past the end: on the circle of radius 1/0.02 = 50 m through the end pose, turning right
    xe, ye, pe = road.end_pose()
    cx, cy = xe + 50.0 * math.sin(pe), ye - 50.0 * math.cos(pe)
    far = torch.linspace(L, L + 150.0, 31, dtype=F64)
    xf, yf, _ = road.centerline(far)
    np.testing.assert_allclose(torch.hypot(xf - cx, yf - cy).numpy(), 50.0, atol=1e-9)
    # before the start: on the circle of radius 100 m through the start pose, turning left
    cx0, cy0 = 3.0 - 100.0 * math.sin(0.4), -2.0 + 100.0 * math.cos(0.4)
    xb, yb, _ = road.centerline(torch.linspace(-80.0, 0.0, 17, dtype=F64))
    np.testing.assert_allclose(torch.hypot(xb - cx0, yb - cy0).numpy(), 100.0, atol=1e-9)


def test_frenet_round_trip_does_not_wrap():
    road = _road()
    L = road.length
    s = torch.tensor([-12.0, 0.5, 70.0, L - 0.5, L + 4.0, L + 15.0], dtype=F64)
    d = torch.tensor([1.0, -1.5, 0.3, 2.0, -0.7, 1.2], dtype=F64)
    th = torch.tensor([0.05, -0.1, 0.0, 0.2, -0.05, 0.0], dtype=F64)
    x, y, psi = road.to_cartesian(s, d, th)
    for guess in (None, s + 2.0):
        s2, d2, th2 = road.to_frenet(x, y, psi, s_guess=guess)
        np.testing.assert_allclose(s2.numpy(), s.numpy(), atol=1e-7)
        np.testing.assert_allclose(d2.numpy(), d.numpy(), atol=1e-7)
        assert th2 is not None
        np.testing.assert_allclose(th2.numpy(), th.numpy(), atol=1e-7)
    assert float(s2[-1]) > L  # past the end is past the end, not near the start
    # far past the end (a third of the 50 m circle), tracked from the previous arc length
    far = torch.tensor([L + 60.0, L + 110.0, -70.0], dtype=F64)
    df = torch.tensor([0.8, -1.1, 0.4], dtype=F64)
    xf, yf, _ = road.to_cartesian(far, df)
    sf, dff, _ = road.to_frenet(xf, yf, s_guess=far - 1.4)
    np.testing.assert_allclose(sf.numpy(), far.numpy(), atol=1e-8)
    np.testing.assert_allclose(dff.numpy(), df.numpy(), atol=1e-8)
    # and without a guess: random points up to 100 m before the start and past the end (the
    # feet on the continuing arcs in closed form) and on the road
    g = torch.Generator().manual_seed(3)
    u = torch.rand(300, generator=g, dtype=F64) * 100.0
    sr = torch.cat([-u[:100], u[100:200] * L / 100.0, L + u[200:]])
    dr = (torch.rand(300, generator=g, dtype=F64) - 0.5) * 4.0
    xr, yr, _ = road.to_cartesian(sr, dr)
    s4, d4, _ = road.to_frenet(xr, yr)
    np.testing.assert_allclose(s4.numpy(), sr.numpy(), atol=1e-8)
    np.testing.assert_allclose(d4.numpy(), dr.numpy(), atol=1e-8)


def test_casadi_curvature_holds_beyond_the_ends():
    pytest.importorskip("casadi")
    import casadi as ca

    from lmpcil.mpc.ops import CasadiOps

    road = Track(  # clothoids at both ends: the slope at s = 0 and s = L tells the side
        [
            Segment("clothoid", 20.0, 0.0, 0.01),
            Segment("arc", 30.0, 0.01, 0.01),
            Segment("clothoid", 20.0, 0.01, 0.0),
            Segment("straight", 10.0, 0.0, 0.0),
            Segment("clothoid", 25.0, 0.0, -0.02),
        ],
        closed=False,
    )
    sym = ca.MX.sym("s")
    kappa = CasadiOps(ca).piecewise_linear(road.curvature_table, sym)
    f = ca.Function("k", [sym], [kappa, ca.jacobian(kappa, sym)])
    assert float(road.curvature_derivative(0.0)) == pytest.approx(0.0005)
    assert float(road.curvature_derivative(105.0)) == 0.0
    for v in (-20.0, 0.0, 5.0, 20.0, 40.0, 80.0, 104.0, 105.0, 151.0, 400.0):
        k, dk = (float(a) for a in f(v))
        assert k == pytest.approx(float(road.curvature(v)), abs=1e-14)
        assert dk == pytest.approx(float(road.curvature_derivative(v)), abs=1e-14)


def test_closed_loop_drives_past_the_end_without_wrapping():
    """The QP-MPC previews 20 steps past the end on the held arc; s keeps growing."""
    from lmpcil.learning import MPCPolicy, closed_loop
    from lmpcil.problems.lane_keeping import QPMPC
    from lmpcil.vehicle import NonlinearPlant, VehicleParams

    road = _road()
    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, road)
    policy = MPCPolicy(QPMPC(road, vehicle), {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0})
    x0 = torch.zeros(6, dtype=F64)
    x0[2] = road.length - 40.0
    traj = closed_loop(plant, policy, x0, 60)  # 83 m: 43 m past the end
    s = traj.s
    assert np.all(np.diff(s) > 1.0) and s[-1] > road.length + 40.0
    assert np.max(np.abs(traj.d)) < 0.2  # the car follows the held right arc past the end


def test_commonroad_car_on_an_open_road_is_not_unwrapped():
    pytest.importorskip("vehiclemodels")
    from lmpcil.vehicle import CommonRoadBatch

    road = _road()
    batch = CommonRoadBatch(road)
    x = torch.zeros(1, 6, dtype=F64)
    x[0, 2] = road.length - 5.0
    xp = batch.initial_state(x)
    for _ in range(8):  # 11 m: past the end
        xp = batch.step(xp, torch.zeros(1, 1, dtype=F64))
    assert float(xp[0, 2]) > road.length + 5.0


def test_commonroad_demonstrations_on_a_road_with_a_start_pose_load(tmp_path):
    """The car's first projected s may be a hair below 0; max_steps counts all runs."""
    pytest.importorskip("vehiclemodels")
    from lmpcil.human import generate_demos, load_dataset

    road = _road()  # start pose (3, -2, 0.4)
    generate_demos(
        tmp_path,
        datasets=("D1",),
        laps=3,
        plant="commonroad",
        progress=False,
        track=road,
        plots=False,
        max_steps=30,
    )
    ds = load_dataset(tmp_path / "D1")
    assert sum(lap.n for lap in ds.laps) <= 30
    assert abs(ds.laps[0]["s"][0]) < 1e-9


def test_demonstrations_on_an_open_road(tmp_path):
    """Each run starts at s = 0 and ends before the end; a mismatched track is refused."""
    from lmpcil.human import check_dataset_track, generate_demos, load_dataset
    from lmpcil.road import paper_track

    road = Track.load(EXAMPLE)
    assert not road.closed
    generate_demos(
        tmp_path, datasets=("D1",), laps=2, plant="nonlinear", progress=False, track=road
    )
    ds = load_dataset(tmp_path / "D1")
    assert len(ds.laps) == 2 and ds.meta["track"]["closed"] is False
    for lap in ds.laps:
        s = lap["s"]
        assert s[0] == 0.0 and np.all(np.diff(s) > 0) and road.length - 2.0 < s[-1] < road.length
    check_dataset_track(ds, road)
    with pytest.raises(InvalidInputError, match="recorded on track 's-bend'.*--track"):
        check_dataset_track(ds, paper_track())


def test_cli_on_an_open_road(tmp_path, capsys):
    out = tmp_path / "lap"
    rc = main(["lap", "--track", str(EXAMPLE), "--out", str(out), "--no-progress"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["track_closed"] is False
    assert metrics["steps"] == math.ceil(380.0 / (50 / 3.6 * 0.1))
    assert metrics["controllers"]["mpc"]["safety_violations"] == 0
    rc = main(["lap", "--track", str(EXAMPLE), "--laps", "2", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "open road" in err and "--laps must be at most 1" in err
    assert not (tmp_path / "x").exists()


def test_training_on_demonstrations_of_another_road_is_refused(tmp_path, capsys):
    from lmpcil.human import generate_demos

    generate_demos(
        tmp_path / "demos",
        datasets=("D1",),
        laps=2,
        plant="nonlinear",
        progress=False,
        track=Track.load(EXAMPLE),
        plots=False,
    )
    args = ["train", "--experiment", "d1-static", "--data", str(tmp_path / "demos" / "D1")]
    args += ["--laps", "1", "--val-laps", "2", "--quick", "--no-progress"]
    rc = main([*args, "--out", str(tmp_path / "run")])  # the shipped (closed) track
    err = capsys.readouterr().err
    assert rc == 2 and "recorded on track 's-bend' (380.000 m, open road)" in err
    assert not (tmp_path / "run").exists()
    rc = main([*args, "--out", str(tmp_path / "run"), "--track", str(EXAMPLE)])
    assert rc == 0 and (tmp_path / "run" / "checkpoint.pt").is_file()


# (``reproduce`` and ``lmpcil sweep`` on this road: tests/studies/test_open_road_jobs.py)
