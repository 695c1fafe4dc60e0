"""Real roads from CommonRoad scenarios (the ``commonroad`` extra) and the centreline fit.

:func:`read_commonroad` (also :meth:`lmpcil.road.Track.from_commonroad`) reads a scenario
(``.xml`` or ``.pb``) with ``commonroad-io``, chains the chosen lanelets (``lanelets=[ids]`` in
driving order, or ``route=(start, goal)`` along their successors) and hands their centre and
bound vertices to :func:`fit_centerline`, which needs nothing but NumPy and SciPy:

* **Curvature.** ``kappa(s)`` is continuous and piecewise linear on knots every
  ``knot_spacing`` metres (default 2 m). It is fitted by least squares to the polyline's turning
  angles: for each vertex ``i`` the integral of ``kappa`` between the midpoints of its two
  chords must equal the angle between them (the chord direction is the curve's heading at its
  midpoint to second order). The fit is smoothed by the penalty ``smoothing * sum_j h
  (kappa_{j-1} - 2 kappa_j + kappa_{j+1})^2`` (``h`` the knot spacing; default
  ``smoothing=0.1``), each data row weighted by its length, so both terms are integrals over
  the road. A closed loop (the last lanelet's successor is the first) is fitted periodically,
  with its closure (total heading a whole number of turns, end point on the start point) as
  equality constraints, linearized and iterated. Knots within 1e-6 1/m of zero on both sides of
  a piece make it a straight (merged with its straight neighbours).
* **Lane width.** The width at each vertex is the distance between its left and right bound
  points, fitted on the same knots with the same smoothing; a width that varies by at most
  1 mm (:data:`CONSTANT_WIDTH_TOL_M`) is taken as constant. The MPC's lane rows follow it
  (``LaneKeepingConfig(lane_width="track")``).
* **Start pose.** ``s = 0`` at the first vertex; the start heading is the least-squares offset
  of the fitted heading against the chord headings.

The fit's own check is reported in ``track.source`` (:class:`RoadFit`): the largest and RMS
distance of the scenario's centre vertices from the fitted centreline, the closure, the knots.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataFormatError, InvalidInputError, MissingFileError
from ..mpc.errors import import_optional
from .geometry import Segment

#: A lane width that varies by at most this much along the road is taken as constant [m].
CONSTANT_WIDTH_TOL_M = 1e-3

#: Default knot spacing of the curvature and width fit [m].
DEFAULT_KNOT_SPACING_M = 2.0

#: Default smoothing weight of the fit (dimensionless, see the module docstring).
DEFAULT_SMOOTHING = 0.1

#: Curvature below which a piece of the fitted road is a straight [1/m] (a radius of 1000 km).
STRAIGHT_KAPPA = 1e-6

#: Consecutive lanelets whose end and start vertices are further apart are not joined [m].
JOIN_GAP_M = 0.5

_MIN_VERTEX_SPACING = 1e-3  # m: closer vertices are merged before the fit


@dataclass(frozen=True)
class RoadFit:
    """What :func:`fit_centerline` fitted, and how well (``track.source``)."""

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
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        out = asdict(self)
        out["lanelets"] = list(self.lanelets)
        out["lane_width_m"] = list(self.lane_width_m)
        out["notes"] = list(self.notes)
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


def fit_centerline(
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
    """A :class:`~lmpcil.road.Track` fitted to a centreline polyline (module docstring).

    Parameters
    ----------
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
        range, a road too short for two knot intervals, bounds that cross (zero width), or a
        closed loop whose fit does not close.
    """
    from .track import Track

    c = _points("center", center)
    n_in = c.shape[0]
    lft = None if left is None else _points("left", left, n_in)
    rgt = None if right is None else _points("right", right, n_in)
    if (lft is None) != (rgt is None):
        raise InvalidInputError("give both the left and the right bound, or neither")
    if isinstance(closed, bool) is False:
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
    if closed:  # the angle at vertex 0, between the closing chord and the first
        turn = np.diff(np.concatenate([[beta[-1] - 2 * np.pi * _turns(beta)], beta]))
    else:
        turn = np.diff(beta)
    L0 = float(ell.sum())
    n_int = max(3 if closed else 2, int(round(L0 / knot_spacing)))
    if L0 / n_int < 1e-2:
        raise InvalidInputError(f"the road is too short ({L0:.3g} m) to fit")
    n_knots = n_int if closed else n_int + 1
    D = _second_differences(n_knots, closed)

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

    import scipy.sparse as sp

    notes: list[str] = []
    S, h, mid, A_k, span = design(ell)
    kappa = _solve(A_k, turn / span, span, D, float(smoothing) * h)
    # a chord is shorter than its arc by (kappa l)^2 / 24: correct the stations once
    ell = ell * (1.0 + (_at(kappa, mid, h, n_knots, closed) * ell) ** 2 / 24.0)
    S, h, mid, A_k, span = design(ell)
    lam = float(smoothing) * h
    if not closed:
        kappa = _solve(A_k, turn / span, span, D, lam)
        track = _track(kappa, h, False, c, beta, mid, name)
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
        track = _track(kappa, h, True, c, beta, mid, name)
        for _ in range(6):  # the end point on the start point, linearized and iterated
            gap = np.array(track.end_pose()[:2]) - np.array([track.x0, track.y0])
            if np.hypot(*gap) < 1e-9:
                break
            J = _end_point_jacobian(track, h, n_knots)
            C = np.vstack([ones, J])
            e = np.concatenate([[2 * np.pi * n_turns], J @ kappa - gap])
            kappa = _solve(A_k, turn / span, span, D, lam, C, e)
            track = _track(kappa, h, True, c, beta, mid, name)
    width_pts: Any = None
    w_range = (math.nan, math.nan)
    constant = True
    if lane_width is not None:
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
            rr, cc, vv = _value_rows(S[:n], h, n_knots, closed)
            B = sp.csr_matrix((vv, (rr, cc)), shape=(n, n_knots))
            wk = _solve(B, w, np.ones(n), D, lam)
            stations = np.arange(n_knots + (1 if closed else 0)) * h
            stations[-1] = track.length
            wv = np.append(wk, wk[0]) if closed else wk
            width_pts = (stations, wv)
            w_range = (float(wv.min()), float(wv.max()))
            constant = False
    track = Track(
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
    if closed and gap > 0.5:
        raise InvalidInputError(
            f"the fitted loop does not close (end {gap:.3g} m from its start); check that the "
            "lanelets form a loop, or give the road as open"
        )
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
        notes=tuple(notes),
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


def _track(kappa, h, closed, c, beta, mid, name):
    """The Track of knot curvatures ``kappa`` starting at the first vertex, its start heading
    the least-squares offset against the chord headings."""
    from .track import Track

    segs = _build_segments(kappa, h, closed)
    probe = Track(segs, name=name, closed=closed)
    import torch

    with torch.no_grad():
        psi_mid = probe.heading(torch.as_tensor(mid, dtype=torch.float64)).numpy()
    psi0 = float(np.mean(beta - psi_mid))
    return Track(segs, name=name, x0=float(c[0, 0]), y0=float(c[0, 1]), psi0=psi0, closed=closed)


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


# --------------------------------------------------------------------------------------------
# reading a scenario (commonroad-io)
# --------------------------------------------------------------------------------------------
def _open_scenario(path: Path):
    import_optional(
        "commonroad", "commonroad", "reading CommonRoad scenarios (Track.from_commonroad)"
    )
    from commonroad.common.file_reader import CommonRoadFileReader

    if path.suffix.lower() not in (".xml", ".pb"):
        raise DataFormatError(
            f"CommonRoad scenario {str(path)!r}: wrong file extension {path.suffix!r} "
            "(expected '.xml' or '.pb')"
        )
    if not path.is_file():
        raise MissingFileError(f"CommonRoad scenario {str(path)!r} does not exist")
    try:
        scenario, _ = CommonRoadFileReader(str(path)).open()
    except Exception as exc:  # noqa: BLE001 - commonroad-io raises many kinds
        raise DataFormatError(
            f"CommonRoad scenario {str(path)!r} could not be read by commonroad-io: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    return scenario


def _describe(network, limit: int = 20) -> str:
    parts = []
    for ll in sorted(network.lanelets, key=lambda x: x.lanelet_id)[:limit]:
        cv = ll.center_vertices
        length = float(np.hypot(*np.diff(cv, axis=0).T).sum())
        parts.append(f"{ll.lanelet_id} ({length:.0f} m, successors {list(ll.successor)})")
    more = len(network.lanelets) - limit
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def _route(network, start: int, goal: int) -> list[int]:
    """Fewest lanelets from ``start`` to ``goal`` along successors; ``start == goal``: the
    shortest loop through ``start`` (the chain up to the lanelet whose successor it is)."""
    from collections import deque

    prev: dict[int, int | None] = {start: None}
    queue = deque([start])
    while queue:
        cur = queue.popleft()
        for nxt in network.find_lanelet_by_id(cur).successor:
            if nxt == goal:
                path = [cur]
                while (before := prev[path[-1]]) is not None:
                    path.append(before)
                chain = path[::-1]
                return chain if start == goal else [*chain, goal]
            if nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
    raise InvalidInputError(
        f"no route along lanelet successors from {start} to {goal}"
        + (" (back to itself: the lanelets do not form a loop)" if start == goal else "")
    )


def _chain(network, lanelets, route) -> list[int]:
    ids = {ll.lanelet_id for ll in network.lanelets}
    if not ids:
        raise InvalidInputError("the scenario has no lanelets")
    if lanelets is not None and route is not None:
        raise InvalidInputError("give lanelets=[...] or route=(start, goal), not both")
    if route is not None:
        if len(route) != 2:
            raise InvalidInputError(f"route must be (start, goal), got {route!r}")
        for r in route:
            if int(r) not in ids:
                raise InvalidInputError(
                    f"route: lanelet {r} is not in the scenario; its lanelets: {_describe(network)}"
                )
        return _route(network, int(route[0]), int(route[1]))
    if lanelets is None:
        if len(ids) == 1:
            return list(ids)
        starts = [ll for ll in network.lanelets if not (set(ll.predecessor) & ids)]
        single = all(len(set(ll.successor) & ids) <= 1 for ll in network.lanelets)
        if single and len(starts) <= 1:
            first = starts[0].lanelet_id if starts else min(ids)
            chain = [first]
            while True:
                nxt = [i for i in network.find_lanelet_by_id(chain[-1]).successor if i in ids]
                if not nxt or nxt[0] == chain[0] or nxt[0] in chain:
                    break
                chain.append(nxt[0])
            if len(chain) == len(ids):
                return chain
        raise InvalidInputError(
            "the scenario's lanelets do not form one chain; choose the road with "
            f"lanelets=[ids in driving order] or route=(start, goal). Its lanelets: "
            f"{_describe(network)}"
        )
    chain = [int(i) for i in lanelets]
    if not chain:
        raise InvalidInputError("lanelets must name at least one lanelet")
    for i in chain:
        if i not in ids:
            raise InvalidInputError(
                f"lanelet {i} is not in the scenario; its lanelets: {_describe(network)}"
            )
    if len(set(chain)) != len(chain):
        raise InvalidInputError(f"lanelets {chain} names a lanelet twice")
    for a, b in zip(chain[:-1], chain[1:], strict=True):
        succ = list(network.find_lanelet_by_id(a).successor)
        if b not in succ:
            raise InvalidInputError(
                f"lanelet {b} does not follow lanelet {a} (its successors are {succ}); give "
                "the lanelets in driving order, each a successor of the one before"
            )
    return chain


def read_commonroad(
    path: str | Path,
    lanelets: Sequence[int] | None = None,
    route: Sequence[int] | None = None,
    *,
    knot_spacing: float = DEFAULT_KNOT_SPACING_M,
    smoothing: float = DEFAULT_SMOOTHING,
    closed: bool | None = None,
):
    """A :class:`~lmpcil.road.Track` from a CommonRoad scenario's lanelets (module docstring).

    Parameters
    ----------
    path : str or Path
        The scenario, ``.xml`` or ``.pb`` (read by ``commonroad-io``; the ``commonroad``
        extra).
    lanelets : sequence of int, optional
        Lanelet ids in driving order, each a successor of the one before.
    route : (int, int), optional
        ``(start, goal)``: the fewest lanelets from ``start`` to ``goal`` along successors;
        ``start == goal`` asks for a loop.
    knot_spacing, smoothing
        Of the fit (:func:`fit_centerline`).
    closed : bool, optional
        Default: closed when the last lanelet's successors include the first.

    Raises
    ------
    MissingDependencyError
        Without ``commonroad-io`` (names the extra).
    DataFormatError, MissingFileError
        A file that is not a readable scenario.
    InvalidInputError
        Lanelets not in the scenario or not connected, a scenario whose lanelets branch when
        neither ``lanelets`` nor ``route`` chooses, lanelets that do not meet, or a failed fit.
    """
    p = Path(path)
    scenario = _open_scenario(p)
    network = scenario.lanelet_network
    chain = _chain(network, lanelets, route)
    if closed is None:
        closed = chain[0] in network.find_lanelet_by_id(chain[-1]).successor
    centers: list[np.ndarray] = []
    lefts: list[np.ndarray] = []
    rights: list[np.ndarray] = []
    for k, lid in enumerate(chain):
        ll = network.find_lanelet_by_id(lid)
        cv = np.asarray(ll.center_vertices, dtype=np.float64)
        lv = np.asarray(ll.left_vertices, dtype=np.float64)
        rv = np.asarray(ll.right_vertices, dtype=np.float64)
        if k > 0:
            gap = float(np.hypot(*(cv[0] - centers[-1][-1])))
            if gap > JOIN_GAP_M:
                raise InvalidInputError(
                    f"lanelet {lid} starts {gap:.3g} m from the end of lanelet {chain[k - 1]}; "
                    f"consecutive lanelets must meet (within {JOIN_GAP_M} m)"
                )
            cv, lv, rv = cv[1:], lv[1:], rv[1:]
        centers.append(cv)
        lefts.append(lv)
        rights.append(rv)
    sid = str(getattr(scenario, "scenario_id", p.stem))
    name = f"{sid} lanelets {'-'.join(str(i) for i in chain)}"
    return fit_centerline(
        np.vstack(centers),
        np.vstack(lefts),
        np.vstack(rights),
        closed=bool(closed),
        name=name if len(name) <= 200 else name[:197] + "...",
        knot_spacing=knot_spacing,
        smoothing=smoothing,
        source=str(p.name),
        lanelets=chain,
    )


__all__ = [
    "CONSTANT_WIDTH_TOL_M",
    "DEFAULT_KNOT_SPACING_M",
    "DEFAULT_SMOOTHING",
    "JOIN_GAP_M",
    "STRAIGHT_KAPPA",
    "RoadFit",
    "fit_centerline",
    "read_commonroad",
]
