"""Tests of lmpcil.track: geometry, Frenet maps, autograd, persistence and the paper's lap."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from _gradcheck import central_difference
from scipy.integrate import quad

from lmpcil.errors import DataFormatError, InvalidInputError
from lmpcil.road import SHIPPED_TRACK, Segment, Track, load_track, paper_track, plot_track

VX = 50.0 / 3.6


def _dense(track: Track, step: float = 1e-3) -> torch.Tensor:
    n = int(round(track.length / step))
    return torch.arange(n + 1, dtype=torch.float64) * step


# ---- the paper's lap -----------------------------------------------------------------------
def test_length_and_closure(track: Track) -> None:
    assert abs(track.length - 1200.0) < 1e-9
    assert abs(track.heading_change - 2.0 * math.pi) < 1e-9
    pos, head = track.closure_error()
    assert pos < 0.5
    assert pos < 1e-6
    assert abs(head) < 1e-9
    x, y, psi = track.centerline(torch.tensor([0.0, track.length]))
    assert abs(float(x[1] - x[0])) < 1e-6 and abs(float(y[1] - y[0])) < 1e-6
    assert float(psi[1] - psi[0]) == pytest.approx(2.0 * math.pi, abs=1e-9)


def test_seven_curves_both_directions(track: Track) -> None:
    curves = track.curves()
    assert len(curves) == 7
    dirs = [c.direction for c in curves]
    assert dirs.count("right") >= 2 and dirs.count("left") >= 2
    radii = [c.radius for c in curves]
    assert len(set(np.round(radii, 3))) == 7  # all different
    assert min(radii) < 90.0 and max(radii) > 150.0
    assert math.fsum(c.heading_change for c in curves) == pytest.approx(2 * math.pi, abs=1e-12)


def test_curves_wrapping_start_line(track: Track) -> None:
    segs = track.segments
    rotated = Track(segs[2:] + segs[:2])  # s = 0 lies inside the arc of curve 1
    curves = rotated.curves()
    assert len(curves) == 7
    assert curves[0].s_start < 0.0 < curves[0].s_end
    assert curves[0].radius == pytest.approx(200.0)
    assert rotated.closure_error()[0] < 1e-6


def test_lateral_acceleration(track: Track) -> None:
    a = track.max_lateral_acceleration(VX)
    assert isinstance(a, float)
    assert a <= 3.0
    kap = track.curvature(_dense(track, 0.05)).abs().max().item()
    assert VX**2 * kap <= 3.0 + 1e-12
    at = track.max_lateral_acceleration(torch.tensor([0.0, VX]))
    assert torch.allclose(at, torch.tensor([0.0, a], dtype=torch.float64))


def test_no_self_intersection(track: Track) -> None:
    s = np.arange(0.0, track.length, 2.0)
    x, y, _ = (v.numpy() for v in track.centerline(s))
    dist = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    ds = np.abs(s[:, None] - s[None, :])
    ds = np.minimum(ds, track.length - ds)
    assert dist[ds > 50.0].min() > 20.0


# ---- curvature -----------------------------------------------------------------------------
def test_curvature_continuity(track: Track) -> None:
    k = track.curvature(_dense(track, 1e-3))
    # max |dkappa/ds| = kappa/L_clothoid <= (1/68)/15 ~ 1e-3 1/m^2 -> jumps ~1e-6 over 1 mm
    assert (k[1:] - k[:-1]).abs().max().item() < 2e-6
    assert k.dtype == torch.float64


def test_curvature_periodic_and_shapes(track: Track) -> None:
    s = torch.linspace(-500.0, 1700.0, 997, dtype=torch.float64)
    k = track.curvature(s)
    assert torch.allclose(k, track.curvature(s + track.length), atol=1e-12)
    assert torch.allclose(k, track.curvature(s - 3 * track.length), atol=1e-12)
    assert track.curvature(s.reshape(997, 1)).shape == (997, 1)
    assert track.curvature(s.reshape(1, 997, 1)).shape == (1, 997, 1)
    assert track.curvature(100.0).shape == ()
    assert torch.equal(
        track.curvature(np.array([100.0, 200.0])),
        k.new_tensor([track.curvature(100.0).item(), track.curvature(200.0).item()]),
    )
    assert track.curvature(torch.tensor(10.0, dtype=torch.float32)).dtype == torch.float64
    # middle of the first arc of curve 1 (R = 200 m, left)
    c1 = track.curves()[0]
    assert track.curvature(0.5 * (c1.s_start + c1.s_end)).item() == pytest.approx(1 / 200.0)


def test_lookahead(track: Track) -> None:
    s = torch.rand(4, 3, dtype=torch.float64) * 2400.0 - 600.0
    la = track.lookahead(s)
    assert la.shape == (4, 3, 7)
    for k in range(7):
        assert torch.allclose(la[..., k], track.curvature(s + 5.0 * k), atol=1e-15)
    assert track.lookahead(3.0, [0.0, 1.0]).shape == (2,)


def test_autograd_matches_derivative(track: Track) -> None:
    # points inside clothoids (and some elsewhere), away from knots
    knots = torch.as_tensor(track.knots)
    s = torch.linspace(0.3, track.length - 0.3, 2001, dtype=torch.float64)
    s = s[(s[:, None] - knots).abs().min(1).values > 1e-3].requires_grad_(True)
    k = track.curvature(s)
    (g,) = torch.autograd.grad(k.sum(), s)
    dk = track.curvature_derivative(s.detach())
    assert torch.allclose(g, dk, atol=1e-15)
    assert (dk.abs() > 0).any() and (dk == 0).any()
    # central differences on a clothoid
    seg_i = next(i for i, sg in enumerate(track.segments) if sg.kind == "clothoid")
    sc = torch.tensor(track.knots[seg_i] + 0.37 * track.segments[seg_i].length)
    fd = central_difference(track.curvature, sc, 1e-4)[0]
    sc.requires_grad_(True)
    (g1,) = torch.autograd.grad(track.curvature(sc), sc)
    assert g1.item() == pytest.approx(fd.item(), rel=1e-8)
    assert g1.item() == pytest.approx(track.segments[seg_i].slope, rel=1e-12)


def test_centerline_accuracy(track: Track) -> None:
    # independent reference: adaptive quadrature of (cos psi, sin psi)
    def psi(u: float) -> float:
        return float(track.heading(u))

    knots = list(track.knots)
    for s_q in (37.3, 411.77, 800.05, 1199.9):
        pts = [k for k in knots if k < s_q]
        xr = sum(
            quad(lambda u: math.cos(psi(u)), a, b, epsabs=1e-12)[0]
            for a, b in zip(pts, pts[1:] + [s_q], strict=True)
        )
        yr = sum(
            quad(lambda u: math.sin(psi(u)), a, b, epsabs=1e-12)[0]
            for a, b in zip(pts, pts[1:] + [s_q], strict=True)
        )
        x, y, _ = track.centerline(s_q)
        assert abs(x.item() - xr) < 1e-6 and abs(y.item() - yr) < 1e-6
    # tangent of the centerline is (cos psi, sin psi)
    s = torch.tensor([10.0, 300.0, 1000.0], dtype=torch.float64, requires_grad=True)
    x, y, psi_t = track.centerline(s)
    (gx,) = torch.autograd.grad(x.sum(), s)
    assert torch.allclose(gx, torch.cos(psi_t.detach()), atol=1e-9)


# ---- Frenet <-> Cartesian ------------------------------------------------------------------
def test_frenet_round_trip(track: Track) -> None:
    gen = torch.Generator().manual_seed(0)
    n = 3000
    s = torch.rand(n, generator=gen, dtype=torch.float64) * track.length
    d = (torch.rand(n, generator=gen, dtype=torch.float64) * 2 - 1) * 4.0
    th = (torch.rand(n, generator=gen, dtype=torch.float64) * 2 - 1) * 0.5
    x, y, psi = track.to_cartesian(s, d, th)
    s2, d2, th2 = track.to_frenet(x, y, psi)
    ds = torch.remainder(s2 - s + track.length / 2, track.length) - track.length / 2
    assert ds.abs().max().item() < 1e-6
    assert (d2 - d).abs().max().item() < 1e-6
    assert (th2 - th).abs().max().item() < 1e-9
    assert ((s2 >= 0) & (s2 < track.length)).all()
    # local search with a guess (e.g. previous step), also wider offsets
    d9 = d * 2.4
    x, y, _ = track.to_cartesian(s, d9)
    s3, d3, th3 = track.to_frenet(x, y, s_guess=s + 3.0)
    assert th3 is None
    ds = torch.remainder(s3 - s + track.length / 2, track.length) - track.length / 2
    assert ds.abs().max().item() < 1e-6
    assert (d3 - d9).abs().max().item() < 1e-6


def test_frenet_shapes_and_sign(track: Track) -> None:
    # at s = 10 the road points east: a point north of it is on the left (d > 0)
    x, y, psi = track.centerline(10.0)
    s, d, th = track.to_frenet(x.item(), y.item() + 2.0, psi.item() + 0.1)
    assert s.item() == pytest.approx(10.0, abs=1e-9)
    assert d.item() == pytest.approx(2.0, abs=1e-9)
    assert th.item() == pytest.approx(0.1, abs=1e-12)
    xs, ys, _ = track.to_cartesian(torch.zeros(2, 5), torch.ones(2, 5))
    assert xs.shape == (2, 5)
    s2, d2, _ = track.to_frenet(xs, ys)
    assert s2.shape == (2, 5) and torch.allclose(d2, torch.ones(2, 5, dtype=torch.float64))


# ---- validation ----------------------------------------------------------------------------
def test_invalid_inputs(track: Track) -> None:
    with pytest.raises(InvalidInputError):
        track.curvature(torch.tensor([1.0, float("nan")]))
    with pytest.raises(InvalidInputError):
        track.curvature(float("nan"))
    with pytest.raises(InvalidInputError):
        track.centerline(torch.tensor([float("inf")]))
    with pytest.raises(InvalidInputError):
        track.to_frenet(float("nan"), 0.0)
    with pytest.raises(InvalidInputError):
        track.max_lateral_acceleration(float("nan"))


def test_segment_validation() -> None:
    with pytest.raises(InvalidInputError):
        Segment("spiral", 10.0, 0.0, 0.0)
    with pytest.raises(InvalidInputError):
        Segment("straight", -1.0)
    with pytest.raises(InvalidInputError):
        Segment("straight", 10.0, 0.01, 0.01)
    with pytest.raises(InvalidInputError):
        Segment("arc", 10.0, 0.01, 0.02)
    with pytest.raises(InvalidInputError):
        Segment("arc", float("nan"), 0.01, 0.01)


def test_discontinuous_curvature_rejected() -> None:
    with pytest.raises(InvalidInputError, match="discontinuous"):
        Track([Segment("straight", 50.0), Segment("arc", 50.0, 0.01, 0.01)])
    with pytest.raises(InvalidInputError, match="wrap-around"):
        Track([Segment("straight", 50.0), Segment("clothoid", 20.0, 0.0, 0.01)])
    with pytest.raises(InvalidInputError):
        Track([])
    # a plain circle is a valid lap
    circle = Track([Segment("arc", 2 * math.pi * 50.0, 0.02, 0.02)])
    pos, head = circle.closure_error()
    assert pos < 1e-9 and abs(head) < 1e-12


# ---- persistence ---------------------------------------------------------------------------
def test_save_load_round_trip(track: Track, tmp_path: Path) -> None:
    p = track.save(tmp_path / "lap.json")
    t2 = Track.load(p)
    assert t2.segments == track.segments
    assert t2.name == track.name and (t2.x0, t2.y0, t2.psi0) == (track.x0, track.y0, track.psi0)
    s = torch.linspace(0, 1200, 101, dtype=torch.float64)
    assert torch.equal(t2.curvature(s), track.curvature(s))
    assert json.loads(p.read_text())["format"] == "lmpcil-track"
    with pytest.raises(InvalidInputError):
        track.save(tmp_path / "lap.txt")


def test_shipped_track_matches_paper_track(track: Track) -> None:
    assert SHIPPED_TRACK.is_file()
    shipped = Track.load(SHIPPED_TRACK)
    assert shipped.segments == track.segments
    assert load_track().segments == track.segments
    assert load_track(SHIPPED_TRACK).segments == track.segments


def _write(tmp_path: Path, data: object, name: str = "bad.json") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def _good() -> dict:
    return paper_track().to_dict()


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.update(format="other-track"), "format"),
        (lambda d: d.pop("segments"), "segments"),
        (lambda d: d.pop("format"), "format"),
        (lambda d: d.update(version="1"), "version"),
        (lambda d: d.update(version=2), "version"),
        (lambda d: d["segments"][3].update(length=-5.0), "segments[3].length"),
        (lambda d: d["segments"][2].update(kind="spiral"), "segments[2].kind"),
        (lambda d: d["segments"][1].update(kappa_end="0.1"), "segments[1].kappa_end"),
        (lambda d: d["segments"][0].pop("length"), "segments[0].length"),
        (lambda d: d.update(segments={}), "segments"),
        (lambda d: d.update(segments=[]), "segments"),
        (lambda d: d["start"].update(psi=None), "start.psi"),
        (lambda d: d["units"].update(length="km"), "units.length"),
        (lambda d: d.update(extra=1), "extra"),
        (lambda d: d["segments"][2].update(kappa_start=0.3, kappa_end=0.3), "segments"),
    ],
)
def test_load_errors(tmp_path: Path, mutate, field: str) -> None:
    data = _good()
    mutate(data)
    p = _write(tmp_path, data)
    with pytest.raises(DataFormatError) as info:
        Track.load(p)
    msg = str(info.value)
    assert "bad.json" in msg and field in msg


def test_load_not_json_and_extension(tmp_path: Path) -> None:
    p = _write(tmp_path, "{this is not json")
    with pytest.raises(DataFormatError, match="bad.json.*not valid JSON"):
        Track.load(p)
    p = _write(tmp_path, "[1, 2]")
    with pytest.raises(DataFormatError, match="bad.json"):
        Track.load(p)
    p = _write(tmp_path, json.dumps(_good()), name="lap.yaml")
    with pytest.raises(DataFormatError, match="lap.yaml.*extension"):
        Track.load(p)


# ---- plotting ------------------------------------------------------------------------------
def test_plot_track(track: Track) -> None:
    from matplotlib.figure import Figure

    fig = plot_track(track, lane_width=7.0)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert len(ax.lines) >= 3
    assert sorted(t.get_text() for t in ax.texts) == [str(i) for i in range(1, 8)]
    fig2 = Figure()
    ax2 = fig2.add_subplot()
    assert plot_track(track, ax=ax2) is fig2
