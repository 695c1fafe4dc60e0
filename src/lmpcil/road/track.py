"""Closed laps and open roads described by a piecewise-linear curvature profile.

A :class:`Track` is a sequence of :class:`~lmpcil.road.geometry.Segment` objects (straights,
clothoids and circular arcs) whose curvature ``kappa(s)`` is continuous and piecewise linear
in the arc length ``s``. Everything else (heading, centerline, Frenet <-> Cartesian maps)
is derived from that profile.

Conventions (shared by the whole package)
-----------------------------------------
* Global frame: ``x`` east, ``y`` north, heading ``psi`` counter-clockwise from the ``x`` axis.
* Frenet frame: ``s`` is the arc length along the centerline (m), ``d`` the lateral offset
  (m, ``d > 0`` is LEFT of the centerline), ``th = psi - psi_road(s)`` the heading error
  (rad, positive counter-clockwise).
* ``kappa > 0`` is a LEFT turn (1/m).
* All tensors are ``torch.float64``. On a closed lap (the default) every query is periodic
  (``s mod length``, negative ``s`` allowed). On an open road (``closed=False``) nothing
  wraps: ``s`` runs from 0 at the start to ``length`` at the end, and beyond either end the
  road continues as the circular arc (or straight) of its end curvature, so a prediction
  horizon that looks past the end still sees a smooth road.

One job per module: :class:`Track` (here) checks and holds the segments and answers for the
road's structure (curves, closure); it is built on :class:`~lmpcil.road.tables.TrackTables`
(the lookup tables: the centerline table, the curvature as one
:class:`~lmpcil.mpc.PiecewiseLinear` that every curvature read evaluates, the lane width) and
:class:`~lmpcil.road.frenet.FrenetFrame` (heading, centerline, the Frenet <-> Cartesian maps).
The file format (``.json``) is written and read by :mod:`lmpcil.road.schema`; the factories
:meth:`Track.from_polyline` and :meth:`Track.from_commonroad` are the fits of
:mod:`lmpcil.road.centerline` and :mod:`lmpcil.road.commonroad`; the paper's lap and other
layouts are built in :mod:`lmpcil.road.layouts`. A :class:`Track` is a
:class:`lmpcil.interfaces.Road`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from .centerline import DEFAULT_KNOT_SPACING_M, DEFAULT_SMOOTHING
from .frenet import FrenetFrame
from .geometry import Curve, Segment
from .schema import load_track_file, track_from_dict, track_to_dict, write_track_file
from .tables import DEFAULT_LOOKAHEAD

_CONTINUITY_TOL = 1e-9


# --------------------------------------------------------------------------------------------
# Track
# --------------------------------------------------------------------------------------------
class Track(FrenetFrame):
    """A lap or an open road described by a continuous, piecewise-linear curvature ``kappa(s)``.

    Parameters
    ----------
    segments : sequence of Segment
        The pieces of the road in driving order (at least one).
    name : str, optional
        Human-readable name.
    x0, y0, psi0 : float, optional
        Start pose of the centerline at ``s = 0`` (m, m, rad). Default 0.
    closed : bool, optional
        True (default): a closed lap, driven periodically (every query wraps ``s mod
        length``). False: an open road from ``s = 0`` to ``s = length`` that never wraps;
        beyond its ends it continues as the arc of its end curvature (curvature held,
        ``d kappa / d s = 0``), which is what a prediction horizon sees near the end.
    lane_width : float or (stations, widths), optional
        The road's own lane width [m], when it has one (a CommonRoad road,
        :meth:`from_commonroad`, has it from its lane bounds): a number for a constant width,
        or two sequences, the stations ``s`` (m, increasing) and the width at each, linear in
        between and held beyond the ends. On a closed lap the stations run from 0 to the
        length and the width at both ends is the same. None (default): the road has no width
        of its own, and the lane is a setting of whatever drives it
        (:class:`~lmpcil.problems.lane_keeping.LaneKeepingConfig`'s ``lane_width``).

    Raises
    ------
    InvalidInputError
        If ``segments`` is empty or not made of :class:`Segment`, if the start pose is not
        finite, if ``closed`` is not a bool, or if the curvature jumps by more than 1e-9 1/m
        between consecutive segments (the last -> first wrap-around included on a closed lap);
        if ``lane_width`` is not a positive number or a valid width profile.

    Notes
    -----
    Knot tensors and a centerline table (every <= 0.25 m, integrated with a 6-point
    Gauss-Legendre rule per table interval) are precomputed once, so all queries are vectorized
    torch operations. Curvature, heading and centerline are differentiable w.r.t. ``s``.
    """

    def __init__(
        self,
        segments: Sequence[Segment],
        name: str = "track",
        x0: float = 0.0,
        y0: float = 0.0,
        psi0: float = 0.0,
        closed: bool = True,
        lane_width: Any = None,
    ) -> None:
        if not isinstance(closed, (bool, np.bool_)):
            raise InvalidInputError(
                f"closed must be True (a lap) or False (an open road), got {closed!r}"
            )
        self.closed = bool(closed)
        segs = tuple(segments)
        if len(segs) == 0:
            raise InvalidInputError("a track needs at least one segment")
        for i, seg in enumerate(segs):
            if not isinstance(seg, Segment):
                raise InvalidInputError(
                    f"segments[{i}] must be a Segment, got {type(seg).__name__}"
                )
        for name_, v in (("x0", x0), ("y0", y0), ("psi0", psi0)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)):
                raise InvalidInputError(f"{name_} must be a real number, got {type(v).__name__}")
            if not math.isfinite(float(v)):
                raise InvalidInputError(f"{name_} must be finite, got {v}")
        n = len(segs)
        for i in range(n if self.closed else n - 1):
            a, b = segs[i], segs[(i + 1) % n]
            jump = abs(a.kappa_end - b.kappa_start)
            if jump > _CONTINUITY_TOL:
                where = "last -> first (lap wrap-around)" if i == n - 1 else f"{i} -> {i + 1}"
                raise InvalidInputError(
                    f"curvature is discontinuous between segments {where}: "
                    f"{a.kappa_end} -> {b.kappa_start} (jump {jump:.3g} 1/m > "
                    f"{_CONTINUITY_TOL:g}); insert a clothoid transition"
                )
        self._segments = segs
        self.name = str(name)
        self.x0 = float(x0)
        self.y0 = float(y0)
        self.psi0 = float(psi0)

        self._build_tables(lane_width)
        #: How the road was fitted, when it was (a :class:`~lmpcil.road.centerline.RoadFit`
        #: for :meth:`from_polyline` and :meth:`from_commonroad`), else None.
        self.source: Any = None

    # ---- basic properties ------------------------------------------------------------------
    @property
    def segments(self) -> tuple[Segment, ...]:
        """The segments of the lap (immutable)."""
        return self._segments

    @property
    def length(self) -> float:
        """Lap length, or the length of an open road from start to end (m)."""
        return self._length

    @property
    def heading_change(self) -> float:
        """Total heading change over one lap (or the whole open road), ``integral kappa ds``
        (rad)."""
        return self._heading_total

    @property
    def kappa_max(self) -> float:
        """Maximum absolute curvature over the lap or road (1/m)."""
        return self._kappa_max

    @property
    def knots(self) -> np.ndarray:
        """Arc length of the segment boundaries, shape ``(n_segments + 1,)`` (m)."""
        return self._np["s0"].copy()

    def __repr__(self) -> str:
        kind = "" if self.closed else ", open road"
        return (
            f"Track(name={self.name!r}, length={self._length:.3f} m, "
            f"segments={len(self._segments)}, curves={len(self.curves())}{kind})"
        )

    # ---- structure -------------------------------------------------------------------------
    def curves(self) -> list[Curve]:
        """Group consecutive non-straight segments into curves.

        Returns
        -------
        list of Curve
            In driving order; a curve crossing the start line of a closed lap is reported once
            (first). An open road's curves never wrap.
        """
        segs, s0 = self._segments, self._np["s0"]
        n = len(segs)
        curved = [seg.kind != "straight" for seg in segs]
        if self.closed and all(curved):
            runs = [list(range(n))]
        else:
            if self.closed:  # scan once round, beginning after a straight
                start = next(i for i in range(n) if not curved[i])
                order = [(start + k) % n for k in range(1, n + 1)]
            else:
                order = list(range(n))
            runs, cur = [], []
            for i in order:
                if curved[i]:
                    cur.append(i)
                elif cur:
                    runs.append(cur)
                    cur = []
            if cur:
                runs.append(cur)

            def key(r: list[int]) -> float:
                return float(s0[r[0]]) - (self._length if r[0] > r[-1] else 0.0)

            runs.sort(key=key)
        out = []
        for num, run in enumerate(runs, start=1):
            a = s0[run[0]] - (self._length if run[0] > run[-1] else 0.0)
            b = s0[run[-1] + 1]
            kap = [k for i in run for k in (segs[i].kappa_start, segs[i].kappa_end)]
            peak = max(kap, key=abs)
            arc = sum(segs[i].length for i in run if segs[i].kind == "arc")
            dpsi = math.fsum(segs[i].heading_change for i in run)
            out.append(Curve(num, float(a), float(b), float(peak), float(arc), float(dpsi)))
        return out

    def closure_error(self) -> tuple[float, float]:
        """Mismatch between the end pose of the lap and the start pose.

        Returns
        -------
        position_error : float
            Distance between ``centerline(L)`` (integrated) and the start point (m).
        heading_error : float
            ``heading_change - 2 pi * turns`` with ``turns`` the nearest integer (rad, signed).
        """
        x_end, y_end, _ = self.end_pose()
        pos = math.hypot(x_end - self.x0, y_end - self.y0)
        turns = round(self._heading_total / (2.0 * math.pi))
        return float(pos), float(self._heading_total - 2.0 * math.pi * turns)

    # ---- persistence -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Return the JSON-ready description (format: :mod:`lmpcil.road.schema`)."""
        return track_to_dict(
            self.name,
            (self.x0, self.y0, self.psi0),
            self.closed,
            self._segments,
            self.lane_width_points,
        )

    def save(self, path: str | Path) -> Path:
        """Write the track as JSON (floats with full precision), atomically
        (:func:`lmpcil._io.write_text`).

        Parameters
        ----------
        path : str or Path
            Destination; must end in ``.json``.

        Returns
        -------
        Path
            The written path.
        """
        return write_track_file(self, path)

    @classmethod
    def from_polyline(
        cls,
        center: Any,
        left: Any = None,
        right: Any = None,
        *,
        closed: bool = False,
        name: str = "road",
        knot_spacing: float = DEFAULT_KNOT_SPACING_M,
        smoothing: float = DEFAULT_SMOOTHING,
        lane_width: float | None = None,
    ) -> Track:
        """A road fitted to a centreline polyline (and its lane's bounds).

        The curvature is fitted as a continuous piecewise-linear ``kappa(s)`` on knots every
        ``knot_spacing`` m, by least squares to the polyline's turning angles with a
        second-difference penalty of weight ``smoothing``; a closed loop is fitted
        periodically with its closure enforced; the lane width is the distance between the
        ``left`` and ``right`` bound vertices (one per centre vertex), per station when it
        varies, or ``lane_width`` (:mod:`lmpcil.road.centerline` describes the fit).
        ``track.source`` (a :class:`~lmpcil.road.centerline.RoadFit`) reports the fit and its
        error. NumPy and SciPy only.

        The road returned is always one that :meth:`save` writes and :meth:`load` reads back
        (the loader's own checks are run on it); what would not be is refused.

        Raises
        ------
        InvalidInputError
            Malformed vertices, fewer than 3 distinct vertices, a knot spacing or smoothing
            out of range, bounds that meet, a lane that does not contain its centreline (both
            bounds on one side of it, the bounds swapped, or the centre vertex off their
            middle by more than a quarter of the width), or a closed loop that does not turn
            or close. A fitted road a track file cannot hold: a curvature beyond ``|kappa| <=
            1`` 1/m (:data:`lmpcil.road.schema.MAX_ABS_KAPPA`; a staircase, a polyline that
            turns back on itself) or anything else the loader refuses (a name over 200
            characters, coordinates beyond 1e7 m). A fit that does not follow its data: a
            centre vertex further from the fitted centreline than the fit tolerance
            ``min(0.25 * w, max(0.5 * l, 0.1 m))``, ``w`` the lane width at the vertex (4 m
            without one) and ``l`` the longer of its chords (e.g. a U-turn of radius 0.5 m).
            Each error names the value measured, the limit and what to do.
        """
        from .centerline import fit_polyline

        return fit_polyline(
            cls,
            center,
            left,
            right,
            closed=closed,
            name=name,
            knot_spacing=knot_spacing,
            smoothing=smoothing,
            lane_width=lane_width,
        )

    @classmethod
    def from_commonroad(
        cls,
        path: str | Path,
        lanelets: Sequence[int] | None = None,
        route: Sequence[int] | None = None,
        *,
        knot_spacing: float = DEFAULT_KNOT_SPACING_M,
        smoothing: float = DEFAULT_SMOOTHING,
        closed: bool | None = None,
    ) -> Track:
        """A road from a CommonRoad scenario (``.xml`` or ``.pb``; the ``commonroad`` extra).

        The lanelets ``lanelets`` (ids in driving order) or ``route=(start, goal)`` (along
        successors; ``start == goal`` for a loop) are chained
        (:func:`lmpcil.road.commonroad.read_lanelets`; without either, a scenario whose
        lanelets form one chain or one loop is taken whole), and their centre and bound
        vertices fitted by :meth:`from_polyline`: the curvature on knots every
        ``knot_spacing`` m, the lane width from the bounds, per station when it varies. The
        result is a closed lap when the last lanelet's successor is the first (or
        ``closed=True``); ``track.source`` reports the fit, its error and the lanelets.

        Example
        -------
        >>> road = Track.from_commonroad("ZAM_Example-1.xml", lanelets=[3, 4, 7])
        ... # doctest: +SKIP
        >>> mpc = QPMPC(road, config=LaneKeepingConfig(lane_width="track"))  # doctest: +SKIP

        Raises
        ------
        MissingDependencyError
            Without ``commonroad-io``, naming the extra.
        DataFormatError, MissingFileError
            A file that is not a readable scenario.
        InvalidInputError
            Lanelets not in the scenario or not connected, a scenario that branches when
            neither ``lanelets`` nor ``route`` chooses, or a fit that fails or that
            :meth:`from_polyline` refuses (a lane not containing its centreline, a curvature
            or anything else a track file cannot hold, a fit error beyond the fit
            tolerance); a vertex is named with its lanelet.
        """
        from .commonroad import fit_commonroad

        return fit_commonroad(
            cls,
            path,
            lanelets,
            route,
            knot_spacing=knot_spacing,
            smoothing=smoothing,
            closed=closed,
        )

    @classmethod
    def from_dict(cls, data: Any, where: str = "track") -> Track:
        """Build a track from its JSON-ready description (:meth:`to_dict`, a track file's
        content), checked as :meth:`load` checks a file; errors name ``where``.

        Raises
        ------
        DataFormatError
            If ``data`` is not a track's description, naming the field.
        """
        return track_from_dict(cls, data, where)

    @classmethod
    def load(cls, path: str | Path) -> Track:
        """Read a track file written by :meth:`save` (format in the module docstring).

        Parameters
        ----------
        path : str or Path
            A ``.json`` file.

        Returns
        -------
        Track

        Raises
        ------
        DataFormatError
            If the file has the wrong extension, is not JSON, or any field is missing, of the
            wrong type or out of range; the message names the file and the field.
        MissingFileError
            If the file does not exist (also a ``FileNotFoundError``).
        """
        return load_track_file(cls, path)


__all__ = [
    "DEFAULT_LOOKAHEAD",
    "Track",
]
