"""The road: closed laps and open roads described by a piecewise-linear curvature profile.

* :mod:`~lmpcil.road.geometry` -- the pieces: :class:`Segment`, :class:`Curve`.
* :mod:`~lmpcil.road.track` -- :class:`Track`: the segments, the structure (curves, closure),
  the file and the factories; a :class:`~lmpcil.interfaces.Road`.
* :mod:`~lmpcil.road.tables` -- its lookup tables: the centerline table, the curvature
  (handed to the layer as a :class:`~lmpcil.mpc.PiecewiseLinear` table), the lane width.
* :mod:`~lmpcil.road.frenet` -- its Frenet frame: heading, centerline, the Frenet <->
  Cartesian maps and the tracking projection.
* :mod:`~lmpcil.road.schema` -- the track file format, read, checked and written.
* :mod:`~lmpcil.road.layouts` -- the paper's lap, compact layouts, the shipped track.
* :mod:`~lmpcil.road.plot` -- a figure of a road.
* :mod:`~lmpcil.road.centerline` -- the fit of a road to a centreline polyline
  (:meth:`Track.from_polyline`).
* :mod:`~lmpcil.road.commonroad` -- reading a CommonRoad scenario's lanelets
  (:meth:`Track.from_commonroad`, the ``commonroad`` extra).
"""

from ..interfaces import Road
from .centerline import RoadFit
from .commonroad import LaneletChain, read_lanelets
from .geometry import SEGMENT_KINDS, Curve, Segment
from .layouts import (
    PAPER_CURVES,
    PAPER_STRAIGHTS,
    SHIPPED_TRACK,
    build_curve_track,
    load_track,
    paper_track,
)
from .plot import plot_track
from .schema import CLOSURE_GAP_M, CLOSURE_HEADING_RAD, FORMAT_NAME, FORMAT_VERSION, read_track_file
from .track import DEFAULT_LOOKAHEAD, Track

__all__ = [
    "CLOSURE_GAP_M",
    "CLOSURE_HEADING_RAD",
    "DEFAULT_LOOKAHEAD",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "PAPER_CURVES",
    "PAPER_STRAIGHTS",
    "SEGMENT_KINDS",
    "SHIPPED_TRACK",
    "Curve",
    "LaneletChain",
    "Road",
    "RoadFit",
    "Segment",
    "Track",
    "build_curve_track",
    "load_track",
    "paper_track",
    "plot_track",
    "read_lanelets",
    "read_track_file",
]
