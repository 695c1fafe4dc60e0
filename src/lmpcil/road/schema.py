"""The track file format (``.json``): reading and checking it.

A track is stored as a UTF-8 JSON object with the following keys::

    {
      "format": "lmpcil-track",          # required, exactly this string
      "version": 1,                       # required, integer, only 1 is supported
      "name": "paper",                    # optional string (default: the file stem)
      "description": "...",               # optional free text
      "units": {"length": "m", "curvature": "1/m", "angle": "rad"},   # optional, these values
      "start": {"x": 0.0, "y": 0.0, "psi": 0.0},                      # optional start pose
      "closed": true,                     # optional, default true; false declares an open road
      "segments": [                       # required, non-empty list, in driving order
        {"kind": "straight", "length": 100.0, "kappa_start": 0.0, "kappa_end": 0.0},
        {"kind": "clothoid", "length": 20.0,  "kappa_start": 0.0, "kappa_end": 0.01},
        {"kind": "arc",      "length": 50.0,  "kappa_start": 0.01, "kappa_end": 0.01},
        ...
      ]
    }

``kind`` is one of ``"straight"`` (both curvatures 0), ``"clothoid"`` (curvature linear from
``kappa_start`` to ``kappa_end``) or ``"arc"`` (``kappa_start == kappa_end``). ``length`` is
in metres and must be positive; curvatures are in 1/m. Consecutive segments (including the
last -> first wrap-around of a closed lap) must have matching curvature. A closed lap must
close: its end point within :data:`CLOSURE_GAP_M` of the start and its total heading change
within :data:`CLOSURE_HEADING_RAD` of a whole number of turns. An open road
(``"closed": false``) has neither requirement and is never wrapped. Unknown keys are rejected.
:func:`read_track_file` (used by :meth:`lmpcil.road.Track.load`) raises
:class:`~lmpcil.errors.DataFormatError` naming the file and the offending field for any
violation.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import DataFormatError, InvalidInputError, MissingFileError
from .geometry import SEGMENT_KINDS, Segment

FORMAT_NAME = "lmpcil-track"
FORMAT_VERSION = 1
UNITS = {"length": "m", "curvature": "1/m", "angle": "rad"}
#: Largest end-point gap and heading residual a closed lap's file may have.
CLOSURE_GAP_M = 0.5
CLOSURE_HEADING_RAD = 0.01


@dataclass(frozen=True)
class TrackFile:
    """The checked content of a track file (what :class:`~lmpcil.road.Track` is built from)."""

    path: str
    name: str
    x0: float
    y0: float
    psi0: float
    closed: bool
    segments: tuple[Segment, ...]

    def fail(self, field: str, msg: str) -> DataFormatError:
        """The error for ``field`` of this file."""
        return DataFormatError(f"track file {self.path!r}: field {field!r}: {msg}")


def read_track_file(path: str | Path) -> TrackFile:
    """Read and check a track file (format in the module docstring).

    Raises
    ------
    DataFormatError
        If the file has the wrong extension, is not JSON, or any field is missing, of the
        wrong type or out of range; the message names the file and the field.
    MissingFileError
        If the file does not exist (also a ``FileNotFoundError``).
    """
    p = Path(path)
    fname = str(p)

    def fail(field: str, msg: str) -> DataFormatError:
        return DataFormatError(f"track file {fname!r}: field {field!r}: {msg}")

    if p.suffix.lower() != ".json":
        raise DataFormatError(
            f"track file {fname!r}: wrong file extension {p.suffix!r} (expected '.json')"
        )
    if not p.is_file():
        raise MissingFileError(
            f"track file {fname!r} does not exist; give a .json track file (format in "
            "lmpcil.road.schema), or leave the track out for the shipped lap"
        )
    text = p.read_text(encoding="utf-8")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"track file {fname!r}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise fail("<root>", f"must be a JSON object, got {type(data).__name__}")
    allowed = {
        "format",
        "version",
        "name",
        "description",
        "units",
        "start",
        "closed",
        "segments",
    }
    extra = sorted(set(data) - allowed)
    if extra:
        raise fail(extra[0], f"unknown key; allowed keys are {sorted(allowed)}")
    for key in ("format", "version", "segments"):
        if key not in data:
            raise fail(key, "missing required key")
    if data["format"] != FORMAT_NAME:
        raise fail("format", f"unknown format {data['format']!r}, expected {FORMAT_NAME!r}")
    ver = data["version"]
    if isinstance(ver, bool) or not isinstance(ver, int):
        raise fail("version", f"must be an integer, got {type(ver).__name__}")
    if ver != FORMAT_VERSION:
        raise fail("version", f"unsupported version {ver}, expected {FORMAT_VERSION}")
    name = data.get("name", p.stem)
    if not isinstance(name, str):
        raise fail("name", f"must be a string, got {type(name).__name__}")
    if "description" in data and not isinstance(data["description"], str):
        raise fail("description", "must be a string")
    if "units" in data:
        units = data["units"]
        if not isinstance(units, dict):
            raise fail("units", f"must be an object, got {type(units).__name__}")
        for k, v in units.items():
            if k not in UNITS:
                raise fail(f"units.{k}", f"unknown unit key; allowed {sorted(UNITS)}")
            if v != UNITS[k]:
                raise fail(f"units.{k}", f"must be {UNITS[k]!r}, got {v!r}")

    def number(obj: dict, key: str, field: str, default: float | None = None) -> float:
        if key not in obj:
            if default is None:
                raise fail(field, "missing required key")
            return default
        v = obj[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise fail(field, f"must be a number, got {type(v).__name__}")
        if not math.isfinite(v):
            raise fail(field, f"must be finite, got {v}")
        return float(v)

    start = data.get("start", {})
    if not isinstance(start, dict):
        raise fail("start", f"must be an object, got {type(start).__name__}")
    for k in start:
        if k not in ("x", "y", "psi"):
            raise fail(f"start.{k}", "unknown key; allowed 'x', 'y', 'psi'")
    x0 = number(start, "x", "start.x", 0.0)
    y0 = number(start, "y", "start.y", 0.0)
    psi0 = number(start, "psi", "start.psi", 0.0)

    closed = data.get("closed", True)
    if not isinstance(closed, bool):
        raise fail(
            "closed",
            f"must be true (a closed lap) or false (an open road), got {closed!r}",
        )
    raw = data["segments"]
    if not isinstance(raw, list):
        raise fail("segments", f"must be a list, got {type(raw).__name__}")
    if len(raw) == 0:
        raise fail("segments", "must not be empty")
    segs = []
    seg_keys = ("kind", "length", "kappa_start", "kappa_end")
    for i, item in enumerate(raw):
        f = f"segments[{i}]"
        if not isinstance(item, dict):
            raise fail(f, f"must be an object, got {type(item).__name__}")
        for k in item:
            if k not in seg_keys:
                raise fail(f"{f}.{k}", f"unknown key; allowed {list(seg_keys)}")
        if "kind" not in item:
            raise fail(f"{f}.kind", "missing required key")
        kind = item["kind"]
        if not isinstance(kind, str):
            raise fail(f"{f}.kind", f"must be a string, got {type(kind).__name__}")
        if kind not in SEGMENT_KINDS:
            raise fail(f"{f}.kind", f"unknown kind {kind!r}, expected one of {SEGMENT_KINDS}")
        length = number(item, "length", f"{f}.length")
        if length <= 0.0:
            raise fail(f"{f}.length", f"must be > 0, got {length}")
        ks = number(item, "kappa_start", f"{f}.kappa_start")
        ke = number(item, "kappa_end", f"{f}.kappa_end")
        try:
            segs.append(Segment(kind, length, ks, ke))
        except InvalidInputError as exc:
            raise fail(f, str(exc)) from exc
    return TrackFile(fname, name, x0, y0, psi0, closed, tuple(segs))


def check_closure(track: Any, spec: TrackFile) -> None:
    """Refuse a closed lap whose end misses its start (:data:`CLOSURE_GAP_M`,
    :data:`CLOSURE_HEADING_RAD`); ``track`` is the :class:`~lmpcil.road.Track` built from
    ``spec``."""
    closed = spec.closed
    gap, dpsi = track.closure_error()
    if closed and (gap > CLOSURE_GAP_M or abs(dpsi) > CLOSURE_HEADING_RAD):
        raise spec.fail(
            "segments",
            (
                f"the lap does not close: its end point is {gap:.3g} m from the start and its "
                f"total heading change is {math.degrees(track.heading_change):.2f} deg "
                f"({math.degrees(dpsi):+.2f} deg from a whole number of turns); a track is a "
                f"closed lap (tolerances {CLOSURE_GAP_M} m, "
                f"{math.degrees(CLOSURE_HEADING_RAD):.2f} deg) and is driven periodically. "
                "Close the lap (e.g. with scripts/design_track.py) or add the missing "
                'segments, or, if this is an open road, say so with "closed": false'
                " (it is then driven once from start to end and never wraps)"
            ),
        )


def track_to_dict(name: str, start: tuple[float, float, float], closed: bool, segments) -> dict:
    """The JSON-ready description of a track (see the module docstring)."""
    x0, y0, psi0 = start
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "name": name,
        "units": dict(UNITS),
        "start": {"x": x0, "y": y0, "psi": psi0},
        **({} if closed else {"closed": False}),
        "segments": [seg.to_dict() for seg in segments],
    }


__all__ = [
    "CLOSURE_GAP_M",
    "CLOSURE_HEADING_RAD",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "UNITS",
    "TrackFile",
    "check_closure",
    "read_track_file",
    "track_to_dict",
]
