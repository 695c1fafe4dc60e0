"""Random polylines through :meth:`Track.from_polyline` (hypothesis, derandomized like the
layer's suite): the road either builds and round-trips through ``save`` / ``load_track`` (the
same curvature at sample stations, the same length, closure and lane width), or is refused with
an :class:`~lmpcil.errors.InvalidInputError` (never another exception, never a road the loader
refuses).

The polylines, by kind (``KINDS``), each from a random seed: random walks of curvature
(``walk``), the same with vertex noise (``noisy``), with sharp corners (``sharp``), staircases
(``staircase``), polylines that turn back on themselves (``reverse``), open curls that cross
themselves (``curl``), closed loops from random Fourier series, some self-intersecting, some
turning as much left as right (``loop``), and polylines sampled from a random valid road
(``sampled``: these must build and follow the road within 5 % of their longest chord, unless
their lane is a bad one, which must then be the reason they are refused). Vertex spacing
random, uniform or jittered (some vertices closer than the 1 mm at which they are merged); the
lane given by bounds (some swapped, on one side or off the middle: never built), by
``lane_width`` or not at all.

``N_CASES`` cases (about 10 s on the 2-core machine); the last test checks that every kind ran
and each outcome was seen, and prints the tally. Found while writing it: a road that crosses
itself had its fit error measured against the other branch (the global projection), 0.38 m
reported on a fit that follows its vertices to 3 cm; each vertex is now projected near
its own station.
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

hypothesis = pytest.importorskip("hypothesis", reason="the 'test' extra provides hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from lmpcil.errors import InvalidInputError  # noqa: E402
from lmpcil.road import Segment, Track, load_track  # noqa: E402
from lmpcil.road.centerline import FIT_TOL_NOMINAL_WIDTH_M, fit_tolerance  # noqa: E402
from lmpcil.road.schema import MAX_ABS_KAPPA  # noqa: E402

N_CASES = 160
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
KINDS = ("walk", "noisy", "sharp", "staircase", "reverse", "curl", "loop", "sampled")
LANES = ("none", "bounds", "lane_width", "swapped", "one_side", "off_centre")
BAD_LANES = ("swapped", "one_side", "off_centre")
#: (kind, "built" | the refusal's reason) -> count
TALLY: dict[tuple[str, str], int] = {}


# ----------------------------------------------------------------------------- polylines
def _from_headings(rng, psi: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Vertices of chords of lengths ``spacing`` and headings ``psi``, from a random start."""
    start = rng.uniform(-500.0, 500.0, 2)
    steps = np.stack([np.cos(psi), np.sin(psi)], 1) * spacing[:, None]
    return start + np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])


def _spacings(rng, m: int) -> np.ndarray:
    base = float(np.exp(rng.uniform(math.log(0.2), math.log(10.0))))
    mode = rng.integers(3)
    if mode == 0:
        return np.full(m, base)
    ell = base * np.exp(rng.normal(0.0, 0.6, m))
    if mode == 2:  # a few (near-)repeated vertices, merged by the fit
        ell[rng.integers(0, m, max(1, m // 10))] = rng.uniform(0.0, 2e-3)
    return ell


def _walk(rng, m: int, ell: np.ndarray, k_sd: float, k_max: float) -> np.ndarray:
    kappa = np.clip(np.cumsum(rng.normal(0.0, k_sd, m)), -k_max, k_max)
    return rng.uniform(-np.pi, np.pi) + np.concatenate([[0.0], np.cumsum(kappa[:-1] * ell[1:])])


def _random_road(rng) -> Track:
    """A valid open road: straights, clothoids and arcs of radius >= 12 m, 60-260 m long."""
    segs, k = [], 0.0
    total = 0.0
    while total < rng.uniform(60.0, 260.0):
        kind = rng.choice(["straight", "clothoid", "arc"])
        length = float(rng.uniform(8.0, 50.0))
        if kind == "straight" and k == 0.0:
            segs.append(Segment("straight", length))
        elif kind == "arc" and k != 0.0:
            segs.append(Segment("arc", length, k, k))
        else:
            k_new = 0.0 if k != 0.0 and rng.random() < 0.4 else float(rng.uniform(-1, 1) / 12.0)
            segs.append(Segment("clothoid", length, k, k_new))
            k = k_new
        total += length
    return Track(segs, closed=False, x0=float(rng.uniform(-100, 100)), psi0=float(rng.normal()))


def polyline(seed: int, kind: str):
    """``(center, closed, sampled_from)`` of kind ``kind`` (module docstring)."""
    rng = np.random.default_rng(seed)
    m = int(rng.integers(6, 90))
    if kind == "sampled":
        road = _random_road(rng)
        s = np.linspace(0.0, road.length, int(road.length / rng.uniform(0.5, 3.0)) + 1)
        x, y, _ = (v.numpy() for v in road.centerline(torch.as_tensor(s)))
        return np.stack([x, y], 1), False, road
    if kind == "loop":
        t = np.linspace(0.0, 2 * np.pi, m + 20, endpoint=False)
        z = rng.uniform(5.0, 50.0) * np.exp(1j * t)
        for k in range(2, int(rng.integers(2, 6))):
            z = z + rng.uniform(0.0, 0.8) * abs(z[0]) / k * np.exp(1j * (k * t + rng.uniform(0, 7)))
        if rng.random() < 0.5:
            z = z[::-1]
        return np.stack([z.real, z.imag], 1), True, None
    ell = _spacings(rng, m)
    if kind in ("walk", "noisy"):
        psi = _walk(rng, m, ell, 0.01, 0.2)
    elif kind == "sharp":
        psi = _walk(rng, m, ell, 0.005, 0.05)
        corners = rng.integers(1, m, int(rng.integers(1, 4)))
        for c in corners:
            psi[c:] += rng.choice([-1, 1]) * rng.uniform(np.pi / 3, 0.99 * np.pi)
    elif kind == "staircase":
        psi = rng.uniform(-np.pi, np.pi) + (np.pi / 2) * (np.arange(m) % 2)
    elif kind == "reverse":  # out, a hairpin of radius 0 to 2 m, and back
        half = m // 2
        r = rng.uniform(0.0, 2.0)
        n_arc = int(rng.integers(1, min(8, m - half - 1)))
        psi = np.concatenate([np.zeros(half), np.linspace(0, np.pi, n_arc + 2)[1:-1]])
        psi = np.concatenate([psi, np.full(m - psi.size, np.pi)]) + rng.uniform(-np.pi, np.pi)
        ell[half : half + n_arc] = max(r * np.pi / (n_arc + 1), 1e-2)
    else:  # curl: a tight curvature that makes the road cross itself
        psi = _walk(rng, m, ell, 0.02, 0.6) + np.cumsum(np.full(m, rng.uniform(0.2, 1.5)))
    c = _from_headings(rng, psi, ell)
    if kind == "noisy":
        c = c + rng.normal(0.0, rng.uniform(0.01, 0.3), c.shape)
    return c, False, None


def lane(seed: int, c: np.ndarray, closed: bool, mode: str) -> dict:
    """The lane's keyword arguments for ``from_polyline``: bounds across the polyline's
    direction at ``+-w/2`` (``swapped``, ``one_side`` or ``off_centre`` when so asked), a
    ``lane_width`` or nothing."""
    rng = np.random.default_rng(seed + 1)
    if mode == "none":
        return {}
    w = rng.uniform(2.5, 8.0)
    if mode == "lane_width":
        return {"lane_width": w}
    nxt = np.roll(c, -1, 0) if closed else np.vstack([c[1:], 2 * c[-1] - c[-2]])
    prv = np.roll(c, 1, 0) if closed else np.vstack([2 * c[0] - c[1], c[:-1]])
    t = nxt - prv
    t = t / np.maximum(np.hypot(*t.T), 1e-12)[:, None]
    nrm = np.stack([-t[:, 1], t[:, 0]], 1)
    half = 0.5 * w * (1.0 + 0.2 * np.sin(np.arange(c.shape[0]) * rng.uniform(0, 0.3)))[:, None]
    left, right = c + half * nrm, c - half * nrm
    if mode == "swapped":
        left, right = right, left
    elif mode == "one_side":
        right = c + 0.3 * half * nrm
    elif mode == "off_centre":
        left, right = left + 0.6 * half * nrm, right + 0.6 * half * nrm
    return {"left": left, "right": right}


def _reason(exc: InvalidInputError) -> str:
    msg = str(exc)
    for key, label in (
        ("fitted curvature reaches", "curvature"),
        ("fit tolerance", "fit error"),
        ("does not contain its centreline", "lane one-sided"),
        ("wrong way round", "lane swapped"),
        ("not in the middle of the lane", "lane off centre"),
        ("does not turn a whole turn", "loop turns 0"),
        ("does not close", "loop open"),
        ("track file holds", "format"),
    ):
        if key in msg:
            return label
    return "other: " + msg[:60]


# ----------------------------------------------------------------------------- the property
def check_polyline(seed: int, kind: str, mode: str, tmp: Path) -> str:
    """Build, save, load and compare, or be refused; the outcome."""
    c, closed, truth = polyline(seed, kind)
    kwargs = lane(seed, c, closed, mode)
    try:
        road = Track.from_polyline(c, closed=closed, name=f"{kind}-{seed}", **kwargs)
    except InvalidInputError as exc:
        reason = _reason(exc)
        assert re.search(r"\d", str(exc)), exc  # the value measured is named
        if kind == "sampled":  # a valid road: refused only for its lane, and then for that
            assert mode in BAD_LANES, f"a polyline sampled from a valid road was refused: {exc}"
            assert reason.startswith("lane"), (mode, exc)
        return reason
    assert mode not in BAD_LANES, f"a lane of kind {mode!r} was built"
    assert road.kappa_max <= MAX_ABS_KAPPA
    fit = road.source
    w_max = road.lane_width_range[1] if road.has_lane_width else FIT_TOL_NOMINAL_WIDTH_M
    assert fit.max_position_error_m <= fit_tolerance(w_max, np.inf)  # at most a quarter lane
    again = load_track(road.save(tmp / "road.json"))
    assert again.closed == road.closed
    assert again.length == pytest.approx(road.length, rel=1e-12, abs=1e-9)
    s = torch.linspace(-5.0, road.length + 5.0, 301, dtype=torch.float64)
    assert torch.allclose(again.curvature(s), road.curvature(s), rtol=0.0, atol=1e-12)
    assert torch.allclose(again.heading(s), road.heading(s), rtol=0.0, atol=1e-9)
    assert (again.x0, again.y0, again.psi0) == (road.x0, road.y0, road.psi0)
    assert again.lane_width_range == road.lane_width_range
    if road.has_lane_width:
        assert torch.allclose(again.lane_width(s), road.lane_width(s), rtol=0.0, atol=1e-12)
    if truth is not None:  # the road it was sampled from: the fit follows it
        chord = float(np.hypot(*np.diff(c, axis=0).T).max())
        assert fit.max_position_error_m < 0.05 * chord, (seed, fit.max_position_error_m, chord)
        assert abs(road.length - truth.length) < 1e-3 * truth.length
    return "built"


@settings(max_examples=N_CASES, **SETTINGS)
@given(st.integers(0, 2**31 - 1), st.sampled_from(KINDS), st.sampled_from(LANES))
def test_random_polylines_build_and_round_trip_or_are_refused(seed, kind, mode):
    with tempfile.TemporaryDirectory() as tmp:
        outcome = check_polyline(seed, kind, mode, Path(tmp))
    TALLY[(kind, outcome)] = TALLY.get((kind, outcome), 0) + 1


def test_the_random_polylines_covered_every_kind_and_outcome():
    """Every kind ran; smooth walks and sampled roads mostly built, staircases always
    refused, and each of the refusals (curvature, fit error, the lane) was seen."""
    if not TALLY:
        pytest.skip("the random polylines did not run in this session")
    by_kind: dict[str, dict[str, int]] = {}
    for (kind, outcome), count in sorted(TALLY.items()):
        by_kind.setdefault(kind, {})[outcome] = count
    print(f"random polylines, outcome by kind: {by_kind}")
    assert set(by_kind) == set(KINDS), by_kind
    outcomes = {o for _, o in TALLY}
    assert not [o for o in outcomes if o.startswith("other")], outcomes
    for needed in (
        "built",
        "curvature",
        "fit error",
        "lane one-sided",
        "lane swapped",
        "lane off centre",
    ):
        assert needed in outcomes, (needed, by_kind)
    assert "built" not in by_kind["staircase"], by_kind["staircase"]
    assert by_kind["sampled"].get("built", 0) >= sum(by_kind["sampled"].values()) // 2
