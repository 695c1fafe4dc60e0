"""Design the closed 1200 m test lap of :func:`lmpcil.road.paper_track`.

The layout (curve order, directions, radii, clothoid lengths, most arc and straight lengths) is
chosen by hand below. Four quantities are then solved with :func:`scipy.optimize.root` so that
the lap closes exactly:

* unknowns: the arc length of curve 7 and the straights before curves 1, 3 and 5;
* equations: total heading change = 2 pi, x_end = x_start, y_end = y_start, length = 1200 m.

The script prints the literals to paste into ``PAPER_CURVES`` / ``PAPER_STRAIGHTS`` in
``src/lmpcil/road/layouts.py``, checks the design (closure, lateral acceleration at 50 km/h, no
self-intersection) and, with ``--write-json``, saves ``paper_track()`` to the shipped
``src/lmpcil/data/track.json`` (``data/`` links there).

Usage::

    python provenance/design_track.py [--write-json] [--plot out.png]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from scipy.optimize import root

from lmpcil.road import Track, build_curve_track, paper_track

LAP_LENGTH = 1200.0
VX = 50.0 / 3.6  # m/s
A_LAT_MAX = 3.0  # m/s^2
MIN_GAP = 20.0  # m, minimum distance between non-neighbouring centerline points
NEIGHBOUR_ARC = 50.0  # m, points closer than this along the lap count as neighbours

# (direction, radius m, clothoid length m, arc length m); None = solved.
CURVES: list[tuple[int, float, float, float | None]] = [
    (+1, 200.0, 20.0, 85.0),  # 1: long gentle left
    (+1, 72.0, 25.0, 95.0),  # 2: tight left
    (-1, 150.0, 20.0, 45.0),  # 3: medium right
    (+1, 70.0, 25.0, 170.0),  # 4: hairpin left (~160 deg)
    (-1, 85.0, 20.0, 25.0),  # 5: short tight right
    (+1, 160.0, 15.0, 70.0),  # 6: gentle left
    (+1, 68.0, 30.0, None),  # 7: tightest left, closes the heading
]
# Straight before curve i (i = 1..7); None = solved. Straight 1 holds the start line.
STRAIGHTS: list[float | None] = [None, 50.0, None, 50.0, None, 40.0, 40.0]
GUESS = np.array([90.0, 50.0, 50.0, 40.0])  # arc of curve 7, straights 1, 3, 5


def layout(z: np.ndarray) -> tuple[list[float], list[tuple[int, float, float, float]]]:
    """Fill the unknowns ``z = (arc7, straight1, straight3, straight5)`` into the layout."""
    it = iter(z[1:])
    straights = [float(next(it)) if v is None else v for v in STRAIGHTS]
    curves = [(d, r, lc, float(z[0]) if la is None else la) for d, r, lc, la in CURVES]
    return straights, curves


def residual(z: np.ndarray) -> np.ndarray:
    """Heading, x and y closure and length error of the layout with unknowns ``z``."""
    if np.any(z <= 0.0):
        return np.full(4, 1e3) + np.abs(z)
    track = build_curve_track(*layout(z))
    x_end, y_end, _ = track.end_pose()
    return np.array(
        [
            track.heading_change - 2.0 * math.pi,
            x_end - track.x0,
            y_end - track.y0,
            track.length - LAP_LENGTH,
        ]
    )


def min_gap(track: Track, step: float = 1.0) -> float:
    """Minimum distance between centerline points more than NEIGHBOUR_ARC apart along s."""
    s = np.arange(0.0, track.length, step)
    x, y, _ = (v.numpy() for v in track.centerline(s))
    dist = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    ds = np.abs(s[:, None] - s[None, :])
    ds = np.minimum(ds, track.length - ds)
    return float(dist[ds > NEIGHBOUR_ARC].min())


def report(track: Track) -> None:
    """Print the segment table and the design checks."""
    print(f"{'curve':>5} {'dir':>5} {'R (m)':>8} {'arc (m)':>9} {'total (m)':>9} {'deg':>7}")
    for c in track.curves():
        print(
            f"{c.number:>5} {c.direction:>5} {c.radius:8.1f} {c.arc_length:9.3f} "
            f"{c.length:9.3f} {math.degrees(c.heading_change):7.2f}"
        )
    pos, head = track.closure_error()
    print(f"length           = {track.length!r} m")
    print(f"closure error    = {pos:.3e} m, heading {head:.3e} rad")
    print(f"max lateral acc  = {track.max_lateral_acceleration(VX):.4f} m/s^2 at {VX:.4f} m/s")
    print(f"min gap          = {min_gap(track):.2f} m (non-neighbouring points)")


def main() -> None:
    """Solve, print literals, check, and optionally write the JSON file and a plot."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write-json", action="store_true", help="save paper_track() as JSON")
    ap.add_argument("--plot", type=Path, default=None, help="save a PNG of the solved layout")
    args = ap.parse_args()

    sol = root(residual, GUESS, method="hybr", options={"xtol": 1e-14})
    if not sol.success:
        raise SystemExit(f"root finding failed: {sol.message}")
    straights, curves = layout(sol.x)
    print("residual:", residual(sol.x))
    print("PAPER_CURVES = (")
    for d, r, lc, la in curves:
        print(f"    ({d:+d}, {r!r}, {lc!r}, {la!r}),")
    print(")")
    print("PAPER_STRAIGHTS = (" + ", ".join(repr(v) for v in straights) + ")")

    track = build_curve_track(straights, curves, name="paper")
    report(track)
    if track.max_lateral_acceleration(VX) > A_LAT_MAX:
        raise SystemExit("lateral acceleration limit violated")
    if min_gap(track) <= MIN_GAP:
        raise SystemExit("centerline comes too close to itself")

    shipped = paper_track()
    same = [a.to_dict() for a in shipped.segments] == [b.to_dict() for b in track.segments]
    print("paper_track() matches the solved design:", same)
    if args.write_json:
        out = Path(__file__).resolve().parents[1] / "src" / "lmpcil" / "data" / "track.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        shipped.save(out)
        print("wrote", out)
    if args.plot is not None:
        from lmpcil.road import plot_track

        plot_track(track, lane_width=7.0).savefig(args.plot, dpi=100)
        print("wrote", args.plot)


if __name__ == "__main__":
    main()
