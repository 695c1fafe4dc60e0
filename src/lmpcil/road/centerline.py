"""The centreline fit: a :class:`~lmpcil.road.Track` from a polyline of centre and bound
vertices (:meth:`Track.from_polyline <lmpcil.road.Track.from_polyline>`, which
:meth:`~lmpcil.road.Track.from_commonroad` calls with a scenario's lanelets; NumPy and SciPy
only).

* **Curvature.** ``kappa(s)`` is continuous and piecewise linear on knots every
  ``knot_spacing`` metres (default 2 m). It is fitted by least squares to the polyline's turning
  angles: for each vertex ``i`` the integral of ``kappa`` between the midpoints of its two
  chords must equal the angle between them (the chord direction is the curve's heading at its
  midpoint to second order). The fit is smoothed by the penalty ``smoothing * sum_j h
  (kappa_{j-1} - 2 kappa_j + kappa_{j+1})^2`` (``h`` the knot spacing; default
  ``smoothing=0.1``), each data row weighted by its length, so both terms are integrals over
  the road. The chord lengths are then corrected to arc lengths (a chord is shorter by
  ``(kappa l)^2 / 24``) and the fit repeated. A closed loop is fitted periodically, with its
  closure (total heading a whole number of turns, end point on the start point) as equality
  constraints, linearized and iterated. Knots within :data:`STRAIGHT_KAPPA` of zero on both
  sides of a piece make it a straight (merged with its straight neighbours).
* **Lane width.** The width at each vertex is the distance between its left and right bound
  points, linear between the vertices (as the bounds are: exact at each vertex, never beyond the
  widths given, and a lane's widening keeps its kinks); a width that varies by at most 1 mm
  (:data:`CONSTANT_WIDTH_TOL_M`) is taken as constant. The MPC's lane rows follow it
  (``LaneKeepingConfig(lane_width="track")``).
* **Start pose.** ``s = 0`` at the first vertex; the start heading is the least-squares offset
  of the fitted heading against the chord headings.

The fit's own check is reported in ``track.source`` (:class:`RoadFit`): the largest and RMS
distance of the given centre vertices from the fitted centreline, the closure, the knots.

The module builds tracks through the class it is handed (``track_type``), so that
:class:`~lmpcil.road.Track` can offer the fit as its own constructor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from .geometry import Segment
from .schema import MAX_SEGMENTS

#: A lane width that varies by at most this much along the road is taken as constant [m].
CONSTANT_WIDTH_TOL_M = 1e-3

#: Default knot spacing of the curvature and width fit [m].
DEFAULT_KNOT_SPACING_M = 2.0

#: Default smoothing weight of the fit (dimensionless, see the module docstring).
DEFAULT_SMOOTHING = 0.1

#: A closed loop's closing chord (last vertex to first) may be at most this many times its
#: median chord, and at least :data:`JOIN_GAP_M` is always allowed: a longer one is a gap in
#: the data, not a piece of road.
CLOSING_CHORD_FACTOR = 4.0

#: Curvature below which a piece of the fitted road is a straight [1/m] (a radius of 1000 km).
STRAIGHT_KAPPA = 1e-6

#: A closed loop's last vertex this near its first is the first, repeated [m].
JOIN_GAP_M = 0.5

_MIN_VERTEX_SPACING = 1e-3  # m: closer vertices are merged before the fit


@dataclass(frozen=True)
class RoadFit:
    """What :func:`fit_polyline` fitted, and how well (``track.source``)."""

    source: str
    lanelets: tuple[int, ...]
    closed: bool
    vertices: int
    length_m: float
    knot_spacing_m: float
    smoothing: float
    max_position_error_m: float
    rms_position_error_m: float
    closure_gap_m: float
    lane_width_m: tuple[float, float]
    lane_width_constant: bool
    segments: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        out = asdict(self)
        out["lanelets"] = list(self.lanelets)
        out["lane_width_m"] = list(self.lane_width_m)
        return out


# --------------------------------------------------------------------------------------------
# the fit (NumPy and SciPy only)
# --------------------------------------------------------------------------------------------
def _points(name: str, value: Any, n: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidInputError(f"{name} must be an (n, 2) array of x, y vertices, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} contains a non-finite coordinate")
    if n is not None and arr.shape[0] != n:
        raise InvalidInputError(
            f"{name} has {arr.shape[0]} vertices and the centre {n}; a lane's bounds have one "
            "vertex per centre vertex"
        )
    return arr


def _hat_antiderivative(s: np.ndarray, t_left: np.ndarray, h: float) -> np.ndarray:
    """``int_{-inf}^{s} phi`` of hat functions starting at ``t_left`` (peak at ``t_left + h``,
    support ``2h``)."""
    u = np.clip((s - t_left) / h, 0.0, 2.0)
    return h * np.where(u <= 1.0, 0.5 * u**2, 1.0 - 0.5 * (2.0 - u) ** 2)


def _integral_rows(a: np.ndarray, b: np.ndarray, h: float, n_knots: int, closed: bool):
    """Rows ``int_a^b kappa ds`` in the knot values (COO triplets), ``a <= b`` arrays."""
    rows, cols, vals = [], [], []
    j_lo = np.floor(a / h).astype(np.int64) - 1
    j_hi = np.floor(b / h).astype(np.int64) + 1
    span = int((j_hi - j_lo).max()) + 1
    for off in range(span):
        j = j_lo + off
        ok = j <= j_hi
        tl = (j - 1) * h
        v = _hat_antiderivative(b, tl, h) - _hat_antiderivative(a, tl, h)
        if closed:
            jj = np.mod(j, n_knots)
        else:
            jj = j
            ok &= (j >= 0) & (j < n_knots)
        ok &= v != 0.0
        idx = np.nonzero(ok)[0]
        rows.append(idx)
        cols.append(jj[idx])
        vals.append(v[idx])
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def _value_rows(s: np.ndarray, h: float, n_knots: int, closed: bool):
    """Rows ``f(s)`` of the hat basis (2 per row)."""
    j = np.floor(s / h).astype(np.int64)
    u = s / h - j
    rows = np.concatenate([np.arange(s.size), np.arange(s.size)])
    cols = np.concatenate([j, j + 1])
    vals = np.concatenate([1.0 - u, u])
    cols = np.mod(cols, n_knots) if closed else np.clip(cols, 0, n_knots - 1)
    return rows, cols, vals


def _second_differences(n_knots: int, closed: bool):
    import scipy.sparse as sp

    if closed:
        idx = np.arange(n_knots)
        rows = np.repeat(idx, 3)
        cols = np.stack([idx - 1, idx, idx + 1], 1).reshape(-1) % n_knots
        vals = np.tile([1.0, -2.0, 1.0], n_knots)
        return sp.csr_matrix((vals, (rows, cols)), shape=(n_knots, n_knots))
    m = max(n_knots - 2, 0)
    idx = np.arange(m)
    rows = np.repeat(idx, 3)
    cols = (np.stack([idx, idx + 1, idx + 2], 1)).reshape(-1)
    vals = np.tile([1.0, -2.0, 1.0], m)
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, n_knots))


def _solve(A, b, weights, D, lam, C=None, e=None) -> np.ndarray:
    """``min sum w (A x - b)^2 + lam |D x|^2`` s.t. ``C x = e`` (sparse normal equations; the
    few equality rows by a Schur complement)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    W = sp.diags(weights)
    N = (A.T @ W @ A + lam * (D.T @ D)).tocsc()
    N = N + sp.identity(N.shape[0], format="csc") * (1e-12 * max(1.0, abs(N).max()))
    lu = spla.splu(N)
    x = lu.solve(A.T @ (weights * b))
    if C is None:
        return x
    NiC = lu.solve(np.ascontiguousarray(C.T))
    lagr = np.linalg.solve(C @ NiC, C @ x - e)
    return x - NiC @ lagr


def _build_segments(kappa: np.ndarray, h: float, closed: bool) -> list[Segment]:
    """Pieces between consecutive knots; near-zero pieces become merged straights."""
    k = np.where(np.abs(kappa) < STRAIGHT_KAPPA, 0.0, kappa)
    ends = np.append(k, k[0]) if closed else k
    segs: list[Segment] = []
    for a, b in zip(ends[:-1], ends[1:], strict=True):
        if a == 0.0 and b == 0.0:
            if segs and segs[-1].kind == "straight":
                segs[-1] = Segment("straight", segs[-1].length + h)
            else:
                segs.append(Segment("straight", h))
        elif a == b:
            segs.append(Segment("arc", h, a, b))
        else:
            segs.append(Segment("clothoid", h, a, b))
    return segs


def _clean(center: np.ndarray, left: np.ndarray | None, right: np.ndarray | None, closed: bool):
    """Drop repeated vertices (and a closed loop's repeated start)."""
    keep = np.ones(center.shape[0], dtype=bool)
    last = center[0]
    for i in range(1, center.shape[0]):
        if np.hypot(*(center[i] - last)) < _MIN_VERTEX_SPACING:
            keep[i] = False
        else:
            last = center[i]
    if closed and keep.sum() > 1:
        idx = np.nonzero(keep)[0]
        if np.hypot(*(center[idx[-1]] - center[0])) < JOIN_GAP_M:
            keep[idx[-1]] = False

    def sel(a):
        return None if a is None else a[keep]

    return center[keep], sel(left), sel(right)


def fit_polyline(
    track_type: Any,
    center: Any,
    left: Any = None,
    right: Any = None,
    *,
    closed: bool = False,
    name: str = "road",
    knot_spacing: float = DEFAULT_KNOT_SPACING_M,
    smoothing: float = DEFAULT_SMOOTHING,
    lane_width: float | None = None,
    source: str = "",
    lanelets: Sequence[int] = (),
):
    """A track of class ``track_type`` fitted to a centreline polyline (module docstring;
    the public form is :meth:`lmpcil.road.Track.from_polyline`).

    Parameters
    ----------
    track_type : type
        :class:`~lmpcil.road.Track` (or a subclass).
    center : array_like, shape (n, 2)
        Centre vertices ``x, y`` [m] in driving order (a closed loop need not repeat its
        first vertex).
    left, right : array_like, shape (n, 2), optional
        The lane's bound vertices, one per centre vertex: the lane width at each vertex is
        their distance. Without them the road has no width of its own unless ``lane_width``.
    closed : bool
        A closed loop (fitted periodically, its closure enforced) or an open road.
    name : str
        The track's name.
    knot_spacing : float
        Spacing of the curvature and width knots [m], > 0 (rounded so that the road holds a
        whole number of knot intervals).
    smoothing : float
        The smoothing weight (>= 0).
    lane_width : float, optional
        A constant width to give the road instead of its bounds'.
    source, lanelets
        Recorded in the report (``track.source``).

    Returns
    -------
    Track
        With ``track.source`` the :class:`RoadFit`.

    Raises
    ------
    InvalidInputError
        Malformed vertices, fewer than 3 distinct vertices, a knot spacing or smoothing out of
        range, a road too short for two knot intervals or needing more pieces than a track
        holds, bounds that meet (zero width), a ``lane_width`` that is not a number > 0, or a
        closed loop whose data do not close or that does not turn a whole turn.
    """
    c = _points("center", center)
    n_in = c.shape[0]
    lft = None if left is None else _points("left", left, n_in)
    rgt = None if right is None else _points("right", right, n_in)
    if (lft is None) != (rgt is None):
        raise InvalidInputError("give both the left and the right bound, or neither")
    if not isinstance(closed, bool):
        raise InvalidInputError(f"closed must be True or False, got {closed!r}")
    for label, v in (("knot_spacing", knot_spacing), ("smoothing", smoothing)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InvalidInputError(f"{label} must be a finite number, got {v!r}")
    if knot_spacing <= 0:
        raise InvalidInputError(f"knot_spacing must be > 0 [m], got {knot_spacing}")
    if smoothing < 0:
        raise InvalidInputError(f"smoothing must be >= 0, got {smoothing}")
    c, lft, rgt = _clean(c, lft, rgt, closed)
    n = c.shape[0]
    if n < 3:
        raise InvalidInputError(
            f"a road needs at least 3 distinct centre vertices to fit a curvature, got {n}"
        )
    pts = np.vstack([c, c[:1]]) if closed else c
    chord = np.diff(pts, axis=0)
    ell = np.hypot(chord[:, 0], chord[:, 1])
    beta = np.unwrap(np.arctan2(chord[:, 1], chord[:, 0]))
    if closed:
        typical = float(np.median(ell[:-1]))
        allowed = max(JOIN_GAP_M, CLOSING_CHORD_FACTOR * typical)
        if ell[-1] > allowed:
            raise InvalidInputError(
                f"the loop's last vertex is {ell[-1]:.3g} m from its first (its vertices are "
                f"about {typical:.3g} m apart): the data do not close; give closed=False for "
                "an open road, or add the missing part of the loop"
            )
    if closed:  # the angle at vertex 0, between the closing chord and the first
        turn = np.diff(np.concatenate([[beta[-1] - 2 * np.pi * _turns(beta)], beta]))
    else:
        turn = np.diff(beta)
    L0 = float(ell.sum())
    n_int = max(3 if closed else 2, int(round(L0 / knot_spacing)))
    if L0 / n_int < 1e-2:
        raise InvalidInputError(f"the road is too short ({L0:.3g} m) to fit")
    if n_int > MAX_SEGMENTS:
        raise InvalidInputError(
            f"the road is {L0 / 1000:.3g} km long: at a knot spacing of {knot_spacing:g} m it "
            f"needs {n_int} pieces, more than the {MAX_SEGMENTS} a track holds; use "
            f"knot_spacing >= {L0 / MAX_SEGMENTS:.3g}"
        )
    n_knots = n_int if closed else n_int + 1
    D = _second_differences(n_knots, closed)
    import scipy.sparse as sp

    def design(ell: np.ndarray):
        """Stations, knot spacing, chord midpoints and the turning-angle rows (in curvature
        units, weighted by their span: int (kappa - kappa_data)^2 ds) for chord lengths
        ``ell``."""
        S = np.concatenate([[0.0], np.cumsum(ell)])  # station of each vertex (closed: + end)
        L = float(S[-1])
        h = L / n_int
        mid = S[:-1] + 0.5 * ell
        if closed:  # vertex i between chords i-1 and i; vertex 0 wraps over the start
            a = np.concatenate([[mid[-1]], mid[:-1]])
            b = np.where(mid < a, mid + L, mid)
        else:
            a, b = mid[:-1], mid[1:]
        r, col, val = _integral_rows(a, b, h, n_knots, closed)
        span = b - a
        A = sp.diags(1.0 / span) @ sp.csr_matrix((val, (r, col)), shape=(a.size, n_knots))
        return S, h, mid, A, span

    S, h, mid, A_k, span = design(ell)
    kappa = _solve(A_k, turn / span, span, D, float(smoothing) * h)
    # a chord is shorter than its arc by (kappa l)^2 / 24: correct the stations once
    ell = ell * (1.0 + (_at(kappa, mid, h, n_knots, closed) * ell) ** 2 / 24.0)
    S, h, mid, A_k, span = design(ell)
    lam = float(smoothing) * h
    if not closed:
        kappa = _solve(A_k, turn / span, span, D, lam)
        track = _track(track_type, kappa, h, False, c, beta, mid, name)
    else:
        n_turns = round(float(turn.sum()) / (2 * np.pi))  # whole turns of the loop
        if n_turns == 0:
            raise InvalidInputError(
                "the closed loop's heading does not turn a whole turn (it turns as much "
                "left as right, like a figure of eight); give it as an open road"
            )
        ones = np.full((1, n_knots), h)  # int kappa over the lap
        C, e = ones, np.array([2 * np.pi * n_turns])
        kappa = _solve(A_k, turn / span, span, D, lam, C, e)
        track = _track(track_type, kappa, h, True, c, beta, mid, name)
        for _ in range(6):  # the end point on the start point, linearized and iterated
            gap = np.array(track.end_pose()[:2]) - np.array([track.x0, track.y0])
            if np.hypot(*gap) < 1e-9:
                break
            J = _end_point_jacobian(track, h, n_knots)
            C = np.vstack([ones, J])
            e = np.concatenate([[2 * np.pi * n_turns], J @ kappa - gap])
            kappa = _solve(A_k, turn / span, span, D, lam, C, e)
            track = _track(track_type, kappa, h, True, c, beta, mid, name)
    width_pts: Any = None
    w_range = (math.nan, math.nan)
    constant = True
    if lane_width is not None:
        if (
            isinstance(lane_width, bool)
            or not isinstance(lane_width, (int, float, np.floating, np.integer))
            or not (math.isfinite(float(lane_width)) and float(lane_width) > 0)
        ):
            raise InvalidInputError(f"lane_width must be a number > 0 [m], got {lane_width!r}")
        width_pts = float(lane_width)
        w_range = (width_pts, width_pts)
    elif lft is not None:
        w = np.hypot(*(lft - rgt).T)
        if not (w > 1e-3).all():
            i = int(np.argmin(w))
            raise InvalidInputError(
                f"the lane's left and right bounds meet at vertex {i} (width {w[i]:.3g} m); "
                "a lane needs a positive width"
            )
        if w.max() - w.min() <= CONSTANT_WIDTH_TOL_M:
            width_pts = float(w.mean())
            w_range = (width_pts, width_pts)
        else:
            # linear between the vertices, as the bounds are: exact at every vertex, never
            # beyond the widths given (a smoothed fit would overshoot where vertices are sparse)
            stations = S[: n + 1].copy() if closed else S[:n].copy()
            if closed:  # the loop's end station is the fitted lap's length
                stations[-1] = track.length
            wv = np.append(w, w[0]) if closed else w
            width_pts = (stations, wv)
            w_range = (float(wv.min()), float(wv.max()))
            constant = False
    track = track_type(
        track.segments,
        name=name,
        x0=track.x0,
        y0=track.y0,
        psi0=track.psi0,
        closed=closed,
        lane_width=width_pts,
    )
    # the fit's own check: the centre vertices' distance from the fitted centreline
    import torch

    x_t = torch.as_tensor(c[:, 0], dtype=torch.float64)
    y_t = torch.as_tensor(c[:, 1], dtype=torch.float64)
    with torch.no_grad():
        _, dev, _ = track.to_frenet(x_t, y_t)
    dev_np = np.abs(dev.numpy())
    gap = track.closure_error()[0] if closed else 0.0
    track.source = RoadFit(
        source=source,
        lanelets=tuple(int(i) for i in lanelets),
        closed=closed,
        vertices=n,
        length_m=track.length,
        knot_spacing_m=h,
        smoothing=float(smoothing),
        max_position_error_m=float(dev_np.max()),
        rms_position_error_m=float(np.sqrt(np.mean(dev_np**2))),
        closure_gap_m=float(gap),
        lane_width_m=w_range,
        lane_width_constant=constant,
        segments=len(track.segments),
    )
    return track


def _at(kappa: np.ndarray, s: np.ndarray, h: float, n_knots: int, closed: bool) -> np.ndarray:
    """The knot curvatures' piecewise-linear curve at stations ``s``."""
    import scipy.sparse as sp

    r, c, v = _value_rows(s, h, n_knots, closed)
    return sp.csr_matrix((v, (r, c)), shape=(s.size, n_knots)) @ kappa


def _turns(beta: np.ndarray) -> int:
    """Whole turns between the first and last chord heading of a loop (its closing chord)."""
    return int(round((beta[-1] - beta[0]) / (2 * np.pi)))


def _track(track_type, kappa, h, closed, c, beta, mid, name):
    """The track of knot curvatures ``kappa`` starting at the first vertex, its start heading
    the least-squares offset against the chord headings."""
    segs = _build_segments(kappa, h, closed)
    probe = track_type(segs, name=name, closed=closed)
    import torch

    with torch.no_grad():
        psi_mid = probe.heading(torch.as_tensor(mid, dtype=torch.float64)).numpy()
    psi0 = float(np.mean(beta - psi_mid))
    return track_type(
        segs, name=name, x0=float(c[0, 0]), y0=float(c[0, 1]), psi0=psi0, closed=closed
    )


def _end_point_jacobian(track, h: float, n_knots: int) -> np.ndarray:
    """``d (x_end, y_end) / d kappa_j`` of a closed lap: ``-int phi_j (y_end - y) ds``,
    ``int phi_j (x_end - x) ds`` (heading perturbed from each knot on)."""
    import torch

    m = 8 * n_knots
    s = (np.arange(m) + 0.5) * (track.length / m)
    with torch.no_grad():
        x, y, _ = track.centerline(torch.as_tensor(s, dtype=torch.float64))
    x, y = x.numpy(), y.numpy()
    xe, ye, _ = track.end_pose()
    ds = track.length / m
    j = np.floor(s / h).astype(np.int64)
    u = s / h - j
    J = np.zeros((2, n_knots))
    for cols, wts in ((j % n_knots, 1.0 - u), ((j + 1) % n_knots, u)):
        np.add.at(J[0], cols, -wts * (ye - y) * ds)
        np.add.at(J[1], cols, wts * (xe - x) * ds)
    return J


__all__ = [
    "CONSTANT_WIDTH_TOL_M",
    "DEFAULT_KNOT_SPACING_M",
    "DEFAULT_SMOOTHING",
    "JOIN_GAP_M",
    "STRAIGHT_KAPPA",
    "CLOSING_CHORD_FACTOR",
    "RoadFit",
    "fit_polyline",
]
