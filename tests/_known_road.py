"""The known road of the road-fit tests (``road/test_road_fit.py`` without commonroad-io,
``road/test_commonroad.py`` through a scenario file): its pieces, its lane width, and the
error of a fitted curvature against it."""

from __future__ import annotations

import numpy as np

from lmpcil.road import Segment, Track

#: Straight, clothoid into a left arc of radius 50 m, S-bend clothoid into a right arc of
#: radius 66.7 m, clothoid back, straight (290 m).
ROAD = (
    Segment("straight", 30.0),
    Segment("clothoid", 40.0, 0.0, 0.02),
    Segment("arc", 60.0, 0.02, 0.02),
    Segment("clothoid", 30.0, 0.02, -0.015),
    Segment("arc", 40.0, -0.015, -0.015),
    Segment("clothoid", 30.0, -0.015, 0.0),
    Segment("straight", 60.0),
)


def widening(s):
    """3.5 m, widening linearly to 4.5 m between s = 100 and 160 m."""
    return 3.5 + np.clip((np.asarray(s) - 100.0) / 60.0, 0.0, 1.0)


def curvature_error(fitted: Track, truth: Track) -> tuple[float, float]:
    """Largest and RMS error of ``fitted``'s curvature against ``truth``'s [1/m], on 4000
    stations (``fitted``'s scaled to its own length)."""
    s = np.linspace(0.0, truth.length, 4000)
    err = (fitted.curvature(s * fitted.length / truth.length) - truth.curvature(s)).numpy()
    return float(np.abs(err).max()), float(np.sqrt(np.mean(err**2)))
