"""Design the two unseen roads of the generalization study (``lmpcil.studies.conditions``).

Both differ from the shipped 1200 m lap (radii 68-200 m, peak centerline lateral acceleration
under 3 m/s^2 at 50 km/h):

* ``tight-lap``: a closed lap with tighter and longer curves (radii 50-60 m, up to 165 deg) and
  two S-bends (a curve straight into one of the other direction). Unknowns solved so the lap
  closes: the arc of the last curve and the straights before curves 1 and 4.
* ``hairpin-road``: an open road with a 180 deg hairpin of radius 40 m (4.8 m/s^2 at 50 km/h,
  half of what a dry road's friction allows) and an S-bend.

Usage::

    python provenance/design_roads.py [--write] [--plot DIR]

``--write`` saves both to ``src/lmpcil/data/roads/`` (``examples/roads`` links there).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from lmpcil.road import Track, build_curve_track
from lmpcil.road.geometry import Segment  # the hairpin road's closing straight

VX = 50.0 / 3.6
ROADS = Path(__file__).resolve().parents[1] / "src" / "lmpcil" / "data" / "roads"

# (direction, radius m, clothoid length m, arc length m); None = solved.
TIGHT_CURVES: list[tuple[int, float, float, float | None]] = [
    (+1, 55.0, 25.0, 130.0),  # 1: long tight left (~162 deg)
    (-1, 50.0, 20.0, 40.0),  # 2: S-bend, right ...
    (+1, 50.0, 20.0, 45.0),  # 3: ... into left
    (+1, 60.0, 25.0, 140.0),  # 4: long left
    (-1, 55.0, 20.0, 35.0),  # 5: S-bend, right ...
    (+1, 50.0, 25.0, None),  # 6: ... into the closing tight left
]
TIGHT_STRAIGHTS: list[float | None] = [None, 40.0, 0.0, None, 30.0, 0.0]
GUESS = np.array([60.0, 80.0, 60.0])


def tight_layout(z):
    it = iter(z[1:])
    straights = [float(next(it)) if v is None else v for v in TIGHT_STRAIGHTS]
    curves = [(d, r, lc, float(z[0]) if la is None else la) for d, r, lc, la in TIGHT_CURVES]
    return straights, curves


def tight_residual(z):
    if np.any(z <= 1.0):
        return np.full(3, 1e3) + np.abs(z)
    segs = _segments(*tight_layout(z))
    track = Track(segs, name="tight-lap", closed=False)
    x_end, y_end, psi_end = track.end_pose()
    return np.array([psi_end - 2.0 * math.pi, x_end - track.x0, y_end - track.y0])


def _segments(straights, curves):
    """The segments of :func:`build_curve_track`'s layout (to build an open road of it)."""
    return list(build_curve_track(straights, curves).segments)


def tight_lap() -> Track:
    sol = least_squares(tight_residual, GUESS, bounds=(1.0, 500.0), xtol=1e-15, ftol=1e-15)
    if not sol.success or np.abs(sol.fun).max() > 1e-9:
        raise SystemExit(f"the lap does not close: {sol.message}, residual {sol.fun}")
    print("tight-lap unknowns (arc 6, straight 1, straight 4):", sol.x, tight_residual(sol.x))
    return build_curve_track(*tight_layout(sol.x), name="tight-lap")


def hairpin_road() -> Track:
    r_hp, lc_hp = 40.0, 25.0
    arc_hp = (math.pi - lc_hp / r_hp) * r_hp  # 180 deg in all
    segs = _segments(
        [60.0, 40.0, 50.0, 0.0],
        [
            (-1, 120.0, 20.0, 40.0),
            (+1, r_hp, lc_hp, arc_hp),
            (-1, 60.0, 20.0, 40.0),
            (+1, 60.0, 20.0, 40.0),
        ],
    )
    segs.append(Segment("straight", 60.0, 0.0, 0.0))
    return Track(segs, name="hairpin-road", closed=False)


def min_gap(track: Track, step: float = 1.0, neighbour: float = 50.0) -> float:
    s = np.arange(0.0, track.length, step)
    x, y, _ = (v.numpy() for v in track.centerline(s))
    dist = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    ds = np.abs(s[:, None] - s[None, :])
    if track.closed:
        ds = np.minimum(ds, track.length - ds)
    return float(dist[ds > neighbour].min())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--plot", type=Path, default=None)
    args = ap.parse_args()
    for track, text in (
        (
            tight_lap(),
            "A closed lap with tighter and longer curves than the shipped one (radii 50-60 m, "
            "up to 162 deg) and two S-bends; peak centerline lateral acceleration 3.9 m/s^2 at "
            "50 km/h. Unseen by every policy (provenance/design_roads.py).",
        ),
        (
            hairpin_road(),
            "An open road with a 180 deg hairpin of radius 40 m (4.8 m/s^2 at 50 km/h) and an "
            "S-bend, driven once from start to end. Unseen by every policy "
            "(provenance/design_roads.py).",
        ),
    ):
        print(
            f"{track.name}: {track.length:.1f} m, closed={track.closed}, "
            f"max a_y {track.max_lateral_acceleration(VX):.2f} m/s^2, "
            f"min gap {min_gap(track):.1f} m"
        )
        if track.closed:
            print("  closure", track.closure_error())
        if args.write:
            spec = track.to_dict()
            spec = {**{k: v for k, v in spec.items() if k != "segments"}, "description": text}
            spec["segments"] = track.to_dict()["segments"]
            ROADS.mkdir(parents=True, exist_ok=True)
            body = json.dumps(spec, indent=2) + "\n"
            (ROADS / f"{track.name}.json").write_text(body, encoding="utf-8", newline="\n")
            print("  wrote", ROADS / f"{track.name}.json")
        if args.plot is not None:
            from lmpcil.road import plot_track

            args.plot.mkdir(parents=True, exist_ok=True)
            plot_track(track, lane_width=4.5).savefig(args.plot / f"{track.name}.png", dpi=80)


if __name__ == "__main__":
    main()
