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
distance of the given centre vertices from the fitted centreline (each vertex projected onto
the road near its own station, so that a road crossing itself is measured against the right
branch), the closure, the knots.

**What is refused** (:class:`~lmpcil.errors.InvalidInputError`, naming the value measured, the
limit and what to do), so that a fitted road is always one that :meth:`Track.save
<lmpcil.road.Track.save>` writes and :func:`~lmpcil.road.load_track` reads back:

* *A lane that does not contain its centreline*: at every centre vertex the left bound must lie
  left of the centreline and the right bound right of it (across the fitted road's heading at
  the vertex), and the centre vertex at most :data:`CENTRE_OFFSET_FRACTION` of the lane
  width from the middle of its bounds (the road's lane is ``+-w/2`` about its centreline).
* *A curvature the track format does not hold*: ``|kappa| > MAX_ABS_KAPPA`` (1 1/m, a radius
  of 1 m; :data:`lmpcil.road.schema.MAX_ABS_KAPPA`), which a staircase or a polyline that
  turns back on itself gives.
* *Anything else the track file's checks refuse* (the declared schema, the total length, the
  closure of a lap; :func:`lmpcil.road.schema.check_track_data` and
  :func:`~lmpcil.road.schema.check_closure`, the loader's own checks, run on the fitted road's
  :meth:`~lmpcil.road.Track.to_dict`), e.g. a name longer than 200 characters or coordinates
  beyond 1e7 m.
* *A fit that does not follow its data*: every centre vertex must lie within the **fit
  tolerance** of the fitted centreline,
  ``min(0.25 * w, max(0.5 * l, 0.1 m))``, with ``w`` the lane width at the vertex (from the
  bounds or ``lane_width``; 4 m when the road has none, i.e. at most 1 m) and ``l`` the longer
  of the vertex's two chords (the data's own resolution there); e.g. a U-turn of radius 0.5 m,
  which knots every 2 m cannot follow.

The module builds tracks through the class it is handed (``track_type``), so that
:class:`~lmpcil.road.Track` can offer the fit as its own constructor.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..errors import DataFormatError, InvalidInputError
from . import schema as _schema
from .geometry import Segment
from .schema import (
    MAX_ABS_KAPPA,
    MAX_SEGMENTS,
    check_closure,
    check_track_data,
)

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

#: The fit tolerance (module docstring): a centre vertex may lie at most
#: ``min(FIT_TOL_WIDTH_FRACTION * w, max(FIT_TOL_SPACING_FRACTION * l, FIT_TOL_FLOOR_M))`` from
#: the fitted centreline (``w`` the lane width there, :data:`FIT_TOL_NOMINAL_WIDTH_M` when the
#: road has none; ``l`` the longer of the vertex's two chords).
FIT_TOL_WIDTH_FRACTION = 0.25
FIT_TOL_SPACING_FRACTION = 0.5
FIT_TOL_FLOOR_M = 0.1
FIT_TOL_NOMINAL_WIDTH_M = 4.0

#: A centre vertex may lie at most this fraction of the lane width from the middle of its
#: bounds (measured across the road).
CENTRE_OFFSET_FRACTION = 0.25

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
    """Drop repeated vertices (and a closed loop's repeated start); also the indices, in the
    input, of the vertices kept."""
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

    return center[keep], sel(left), sel(right), np.nonzero(keep)[0]


def _check_bounds(
    c: np.ndarray, lft: np.ndarray, rgt: np.ndarray, psi: np.ndarray, where: Any
) -> None:
    """Refuse a lane that does not contain its centreline (module docstring); ``psi``: the
    fitted road's heading at each centre vertex."""
    t = np.stack([np.cos(psi), np.sin(psi)], 1)

    def across(p: np.ndarray) -> np.ndarray:  # signed offset, > 0 left of the direction
        return t[:, 0] * (p[:, 1] - c[:, 1]) - t[:, 1] * (p[:, 0] - c[:, 0])

    dl, dr = across(lft), across(rgt)
    offsets = "(the left bound {:+.3g} m, the right bound {:+.3g} m across the centreline, + left)"
    swapped = np.nonzero((dl <= 0) & (dr >= 0))[0]
    if swapped.size:
        i = int(swapped[0])
        raise InvalidInputError(
            f"the lane's bounds at {where(i)} are the wrong way round "
            f"{offsets.format(dl[i], dr[i])}: the left bound is not on the left of the driving "
            "direction nor the right bound on its right; swap left and right, or, if the "
            "centre vertices run against the lane, reverse the order of all three"
        )
    one_side = np.nonzero((dl <= 0) | (dr >= 0))[0]
    if one_side.size:
        i = int(one_side[0])
        side = "right" if dl[i] <= 0 else "left"
        raise InvalidInputError(
            f"the lane does not contain its centreline: at {where(i)} both bounds are on its "
            f"{side} {offsets.format(dl[i], dr[i])}; give the bounds of the lane the centre "
            "vertices run along, the centre the middle of them ((left + right) / 2)"
        )
    w = np.hypot(*(lft - rgt).T)
    off = np.abs(0.5 * (dl + dr))
    ratio = off / (CENTRE_OFFSET_FRACTION * w)
    i = int(np.argmax(ratio))
    if ratio[i] > 1.0:
        raise InvalidInputError(
            f"the centreline is not in the middle of the lane: {where(i)} lies {off[i]:.3g} m "
            f"across the road from the middle of its bounds (lane {w[i]:.3g} m wide), more than "
            f"{CENTRE_OFFSET_FRACTION:g} x the width ({CENTRE_OFFSET_FRACTION * w[i]:.3g} m) "
            f"{offsets.format(dl[i], dr[i])}; the road's lane is +-w/2 about its centreline, "
            "so give the middle of the bounds as the centre ((left + right) / 2)"
        )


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
    describe_vertex: Callable[[int], str] | None = None,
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
    describe_vertex : callable, optional
        ``describe_vertex(i)`` names the input's centre vertex ``i`` in an error (default
        ``"vertex i"``; a CommonRoad road adds its lanelet).

    Returns
    -------
    Track
        With ``track.source`` the :class:`RoadFit`.

    Raises
    ------
    InvalidInputError
        What :meth:`lmpcil.road.Track.from_polyline` lists (the module docstring says what is
        refused and why): malformed or too few vertices, a knot spacing or smoothing out of
        range, a road too short or needing more pieces than a track holds, a lane that does not
        contain its centreline, a ``lane_width`` that is not a number > 0, a closed loop that
        does not close or turn, a fitted road a track file cannot hold, or a fit error beyond
        the fit tolerance.
    """
    c, lft, rgt, where = _check_polyline(
        center, left, right, closed, knot_spacing, smoothing, describe_vertex
    )
    n = c.shape[0]
    ell, chord_at, w_at, beta, turn = _chords(c, lft, rgt, closed, where)
    n_int, n_knots = _pieces(float(ell.sum()), closed, knot_spacing)
    track, S, h = _fit_curvature(
        track_type, c, ell, beta, turn, closed, name, n_int, n_knots, float(smoothing)
    )
    width_pts, w_range, constant = _fitted_width(lane_width, w_at, S, n, closed, track.length)
    track = track_type(
        track.segments,
        name=name,
        x0=track.x0,
        y0=track.y0,
        psi0=track.psi0,
        closed=closed,
        lane_width=width_pts,
    )
    _check_curvature(track, S[:n], where, h, float(smoothing))
    _check_track_format(track, h)
    dev_np = _check_fit(track, c, S, lft, rgt, w_at, chord_at, lane_width, where, h, smoothing)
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


def _check_polyline(center, left, right, closed, knot_spacing, smoothing, describe_vertex):
    """The checked, cleaned vertices ``(center, left, right)`` of :func:`fit_polyline` (at
    least 3 distinct) and ``where(i)``, which names the kept vertex ``i`` as the input numbers
    it."""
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
    c, lft, rgt, kept = _clean(c, lft, rgt, closed)
    n = c.shape[0]

    def where(i: int) -> str:
        """The kept vertex ``i`` as the input numbers it."""
        j = int(kept[i])
        return describe_vertex(j) if describe_vertex is not None else f"vertex {j}"

    if n < 3:
        raise InvalidInputError(
            f"a road needs at least 3 distinct centre vertices to fit a curvature, got {n}"
        )
    return c, lft, rgt, where


def _chords(c, lft, rgt, closed: bool, where):
    """``(ell, chord_at, w_at, beta, turn)``: the chord lengths, the longer chord at each
    vertex, the width between the bounds at each vertex (None without bounds), the chord
    headings (unwrapped) and the turning angle at each vertex."""
    pts = np.vstack([c, c[:1]]) if closed else c
    chord = np.diff(pts, axis=0)
    ell = np.hypot(chord[:, 0], chord[:, 1])
    chord_at = _longer_chord(ell, closed)
    w_at = None
    if lft is not None and rgt is not None:
        w_at = np.hypot(*(lft - rgt).T)
        if not (w_at > 1e-3).all():
            i = int(np.argmin(w_at))
            raise InvalidInputError(
                f"the lane's left and right bounds meet at {where(i)} (width {w_at[i]:.3g} m); "
                "a lane needs a positive width"
            )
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
    return ell, chord_at, w_at, beta, turn


def _pieces(L0: float, closed: bool, knot_spacing: float) -> tuple[int, int]:
    """``(n_int, n_knots)``: the knot intervals of a road of length ``L0`` at
    ``knot_spacing`` and its knots (a closed loop's last knot is its first)."""
    n_int = max(3 if closed else 2, int(round(L0 / knot_spacing)))
    if L0 / n_int < 1e-2:
        raise InvalidInputError(f"the road is too short ({L0:.3g} m) to fit")
    if n_int > MAX_SEGMENTS:
        raise InvalidInputError(
            f"the road is {L0 / 1000:.3g} km long: at a knot spacing of {knot_spacing:g} m it "
            f"needs {n_int} pieces, more than the {MAX_SEGMENTS} a track holds; use "
            f"knot_spacing >= {L0 / MAX_SEGMENTS:.3g}"
        )
    return n_int, n_int if closed else n_int + 1


def _design(ell: np.ndarray, n_int: int, n_knots: int, closed: bool):
    """Stations, knot spacing, chord midpoints and the turning-angle rows (in curvature
    units, weighted by their span: int (kappa - kappa_data)^2 ds) for chord lengths
    ``ell``."""
    import scipy.sparse as sp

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


def _fit_curvature(track_type, c, ell, beta, turn, closed, name, n_int, n_knots, smoothing):
    """The curvature fit (module docstring): ``(track, S, h)``, the fitted road (no lane
    width yet), the vertices' stations and the knot spacing. Twice (the second time on the
    chord lengths corrected to arc lengths); a closed loop with its closure as constraints,
    the end point's linearized and iterated."""
    D = _second_differences(n_knots, closed)
    S, h, mid, A_k, span = _design(ell, n_int, n_knots, closed)
    kappa = _solve(A_k, turn / span, span, D, smoothing * h)
    # a chord is shorter than its arc by (kappa l)^2 / 24: correct the stations once
    ell = ell * (1.0 + (_at(kappa, mid, h, n_knots, closed) * ell) ** 2 / 24.0)
    S, h, mid, A_k, span = _design(ell, n_int, n_knots, closed)
    lam = smoothing * h
    if not closed:
        kappa = _solve(A_k, turn / span, span, D, lam)
        return _track(track_type, kappa, h, False, c, beta, mid, name), S, h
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
    return track, S, h


def _fitted_width(lane_width, w_at, S, n: int, closed: bool, length: float):
    """``(width, (narrowest, widest), constant)`` of the fitted road: ``lane_width`` when
    given, else the bounds' (a number when it varies by at most :data:`CONSTANT_WIDTH_TOL_M`,
    else ``(stations, widths)``), else none (``(None, (nan, nan), True)``)."""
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
    elif w_at is not None:
        w = w_at
        if w.max() - w.min() <= CONSTANT_WIDTH_TOL_M:
            width_pts = float(w.mean())
            w_range = (width_pts, width_pts)
        else:
            # linear between the vertices, as the bounds are: exact at every vertex, never
            # beyond the widths given (a smoothed fit would overshoot where vertices are sparse)
            stations = S[: n + 1].copy() if closed else S[:n].copy()
            if closed:  # the loop's end station is the fitted lap's length
                stations[-1] = length
            wv = np.append(w, w[0]) if closed else w
            width_pts = (stations, wv)
            w_range = (float(wv.min()), float(wv.max()))
            constant = False
    return width_pts, w_range, constant


def _check_fit(track, c, S, lft, rgt, w_at, chord_at, lane_width, where, h, smoothing):
    """The fit's own check: the centre vertices' distances from the fitted centreline (each
    projected near its own station: a road that crosses itself has other branches nearby)
    within the fit tolerance, and the lane containing its centreline; returns the
    distances."""
    import torch

    n = c.shape[0]
    x_t = torch.as_tensor(c[:, 0], dtype=torch.float64)
    y_t = torch.as_tensor(c[:, 1], dtype=torch.float64)
    s_t = torch.as_tensor(S[:n] * (track.length / S[-1]), dtype=torch.float64)
    with torch.no_grad():
        s_fit, dev, _ = track.to_frenet(x_t, y_t, s_guess=s_t)
        psi_fit = track.heading(s_fit).numpy()
    dev_np = np.abs(dev.numpy())
    if lane_width is not None:
        w_tol = np.full(n, float(lane_width))
    elif lft is not None:
        w_tol = w_at
    else:
        w_tol = np.full(n, FIT_TOL_NOMINAL_WIDTH_M)
    _check_fit_error(
        dev_np,
        w_tol,
        chord_at,
        lft is not None or lane_width is not None,
        where,
        h,
        float(smoothing),
    )
    if lft is not None and rgt is not None:
        _check_bounds(c, lft, rgt, psi_fit, where)
    return dev_np


def _longer_chord(ell: np.ndarray, closed: bool) -> np.ndarray:
    """The longer of each vertex's two chords (``ell``: the chords, a closed loop's closing
    chord last); an open road's end vertices have one."""
    if closed:
        return np.maximum(ell, np.roll(ell, 1))
    return np.maximum(np.append(ell, 0.0), np.insert(ell, 0, 0.0))


def fit_tolerance(width: Any, chord: Any) -> np.ndarray:
    """The fit tolerance [m] at vertices of lane width ``width`` whose longer chord is
    ``chord`` (module docstring): ``min(0.25 * width, max(0.5 * chord, 0.1 m))``."""
    w = np.asarray(width, dtype=np.float64)
    ell = np.asarray(chord, dtype=np.float64)
    return np.minimum(
        FIT_TOL_WIDTH_FRACTION * w,
        np.maximum(FIT_TOL_SPACING_FRACTION * ell, FIT_TOL_FLOOR_M),
    )


def _check_curvature(track: Any, stations: np.ndarray, where: Any, h: float, lam: float) -> None:
    """Refuse a fitted curvature beyond what a track file holds (``|kappa| <=
    MAX_ABS_KAPPA``, the declared schema's bound)."""
    if track.kappa_max <= MAX_ABS_KAPPA:
        return
    s0 = np.concatenate([[0.0], np.cumsum([seg.length for seg in track.segments])])
    ks = [(seg.kappa_start, s0[i]) for i, seg in enumerate(track.segments)]
    ks += [(seg.kappa_end, s0[i + 1]) for i, seg in enumerate(track.segments)]
    k, s = max(ks, key=lambda ks_: abs(ks_[0]))
    i = int(np.argmin(np.abs(stations - s)))
    raise InvalidInputError(
        f"the fitted curvature reaches {k:+.3g} 1/m (a radius of {1.0 / abs(k):.3g} m) at "
        f"s = {s:.4g} m, near {where(i)}: more than the {MAX_ABS_KAPPA:g} 1/m (a radius of "
        f"{1.0 / MAX_ABS_KAPPA:g} m) a track file holds (lmpcil.road.schema.MAX_ABS_KAPPA), so "
        "save() would write a file that load_track refuses. The polyline turns more sharply "
        "than a road does there (a corner, a staircase, a place where it turns back on "
        "itself): give a polyline whose curves have radii of at least 1 m, with denser "
        "vertices along them, or smooth it (if the sharp turns are noise, a larger "
        f"smoothing, now {lam:g}, or knot_spacing, now {h:.3g} m, also evens them out)"
    )


def _check_track_format(track: Any, h: float) -> None:
    """Refuse a fitted road that a track file cannot hold: the loader's own checks
    (:func:`lmpcil.road.schema.check_track_data`, :func:`~lmpcil.road.schema.check_closure`)
    on its :meth:`~lmpcil.road.Track.to_dict`."""
    label = f"<the road fitted as {track.name[:40]!r}>"

    def fail(field: str, msg: str) -> DataFormatError:
        return DataFormatError(f"field {field!r}: {msg}")

    hints = {
        "name": "give a shorter name",
        "start": "shift the vertices' coordinates towards the origin (subtract an offset)",
        "lane_width": "check the bounds' coordinates (metres) and the lane_width",
        "segments": f"check the vertices (metres); a different knot_spacing (now {h:.3g} m) "
        "changes the pieces",
    }
    try:
        spec = check_track_data(track.to_dict(), label, track.name, fail)
    except DataFormatError as exc:
        field = str(exc).split("'", 2)[1] if "'" in str(exc) else ""
        key = next((k for k in hints if field.startswith(k)), "segments")
        raise InvalidInputError(
            f"the road fitted to the polyline is not one a track file holds, so save() would "
            f"write a file that load_track refuses: {exc}; {hints[key]}"
        ) from exc
    try:
        check_closure(track, spec)
    except DataFormatError as exc:
        gap, dpsi = track.closure_error()
        raise InvalidInputError(
            f"the fitted loop does not close as a track file's lap must (its end is {gap:.3g} "
            f"m from its start, at most {_schema.CLOSURE_GAP_M:g} m; heading residual "
            f"{dpsi:+.3g} rad, at most {_schema.CLOSURE_HEADING_RAD:g}), so load_track would "
            "refuse the file save() writes; the loop's data are too "
            "far from a closed curve for the fit: check the vertices' order, or give "
            "closed=False for an open road"
        ) from exc


def _check_fit_error(
    dev: np.ndarray,
    width: np.ndarray,
    chord: np.ndarray,
    has_width: bool,
    where: Any,
    h: float,
    lam: float,
) -> None:
    """Refuse a fit that misses a centre vertex by more than the fit tolerance."""
    tol = fit_tolerance(width, chord)
    over = np.nonzero(dev > tol)[0]
    if over.size == 0:
        return
    i = int(over[np.argmax(dev[over])])  # the largest error among the vertices beyond it
    w_text = (
        f"a lane {width[i]:.3g} m wide"
        if has_width
        else f"no lane width of its own, so {FIT_TOL_NOMINAL_WIDTH_M:g} m"
    )
    raise InvalidInputError(
        f"the fitted centreline misses {where(i)} by {dev[i]:.3g} m ({over.size} of "
        f"{dev.size} vertices are off by more than the fit tolerance), more than the "
        f"{tol[i]:.3g} m the fit tolerance allows there: min({FIT_TOL_WIDTH_FRACTION:g} x the "
        f"lane width, max({FIT_TOL_SPACING_FRACTION:g} x the longer chord, "
        f"{FIT_TOL_FLOOR_M:g} m)), with {w_text} and chords up to {chord[i]:.3g} m. The road "
        "does not follow its data there (a tight corner or U-turn, a zig-zag or a vertex out "
        f"of place does this): a smaller knot_spacing (now {h:.3g} m) or less smoothing (now "
        f"{lam:g}) follows tighter curves; or give a polyline with larger radii and denser "
        "vertices along its curves. Noisy vertices (a recorded trace) make the fit drift: "
        "thin them to one every few metres or smooth their positions first"
    )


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
    "CENTRE_OFFSET_FRACTION",
    "FIT_TOL_FLOOR_M",
    "FIT_TOL_NOMINAL_WIDTH_M",
    "FIT_TOL_SPACING_FRACTION",
    "FIT_TOL_WIDTH_FRACTION",
    "fit_tolerance",
    "RoadFit",
    "fit_polyline",
]
