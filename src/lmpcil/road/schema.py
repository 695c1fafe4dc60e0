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
      ],
      "lane_width": {"s": [0.0, 120.0, 400.0], "width": [3.5, 4.0, 4.0]}  # optional
    }

``lane_width`` (optional) is the road's own lane width in metres at stations ``s``, linear in
between and held beyond the ends (on a closed lap ``s`` runs from 0 to the lap length, with
the same width at both ends); a road read from a CommonRoad scenario has one
(:meth:`lmpcil.road.Track.from_commonroad`).

``kind`` is one of ``"straight"`` (both curvatures 0), ``"clothoid"`` (curvature linear from
``kappa_start`` to ``kappa_end``) or ``"arc"`` (``kappa_start == kappa_end``). ``length`` is
in metres, positive and at most :data:`MAX_SEGMENT_LENGTH_M` (the whole track at most
:data:`MAX_TOTAL_LENGTH_M`, at most :data:`MAX_SEGMENTS` segments); curvatures are in 1/m,
``|kappa| <= 1``. Consecutive segments (including the
last -> first wrap-around of a closed lap) must have matching curvature. A closed lap must
close: its end point within :data:`CLOSURE_GAP_M` of the start and its total heading change
within :data:`CLOSURE_HEADING_RAD` of a whole number of turns. An open road
(``"closed": false``) has neither requirement and is never wrapped. Unknown keys are rejected.

The structure, types and ranges are declared once, as a JSON Schema (draft 2020-12) shipped
with the data: ``lmpcil/data/schemas/track.schema.json`` (:func:`load_schema`; other tools can
validate a file against it). What a schema cannot say (the total length, each kind's
curvature rule, continuity, closure) is checked in code after it. The file is read as UTF-8
(a byte-order mark accepted). :func:`read_track_file` (used by :meth:`lmpcil.road.Track.load`)
raises :class:`~lmpcil.errors.DataFormatError` naming the file and the offending field as a
path (``segments[3].length``) and what was expected, for any violation.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .._io import read_text, shipped, write_text
from ..errors import DataFormatError, InvalidInputError, MissingFileError
from .geometry import Segment

FORMAT_NAME = "lmpcil-track"
FORMAT_VERSION = 1
UNITS = {"length": "m", "curvature": "1/m", "angle": "rad"}
#: Largest end-point gap and heading residual a closed lap's file may have.
CLOSURE_GAP_M = 0.5
CLOSURE_HEADING_RAD = 0.01
#: Caps that refuse absurd sizes before memory is spent (a segment's length, the number of
#: segments and |kappa| are also in the declared schema, ``data/schemas/track.schema.json``).
MAX_SEGMENT_LENGTH_M = 1.0e5
MAX_TOTAL_LENGTH_M = 1.0e6
MAX_SEGMENTS = 10_000
MAX_ABS_KAPPA = 1.0
#: The largest JSON data file (a track file, a dataset's ``meta.json``) read [bytes].
MAX_JSON_BYTES = 16 * 2**20


# ============================================================================================
# the declared schemas and their validation
# ============================================================================================
@functools.cache
def load_schema(name: str) -> dict[str, Any]:
    """The declared JSON Schema (draft 2020-12) ``name`` shipped with the package:
    ``"track"`` (track files) or ``"meta"`` (a demonstration dataset's ``meta.json``), read
    from ``lmpcil/data/schemas/<name>.schema.json``."""
    path = shipped("schemas", f"{name}.schema.json")
    return json.loads(path.read_text(encoding="utf-8"))


@functools.cache
def _validator(name: str) -> Any:
    """A draft 2020-12 validator of schema ``name`` for which NaN and infinities are not
    numbers (Python's ``json`` reads them; strict JSON has none)."""
    from jsonschema import Draft202012Validator, validators

    base = Draft202012Validator.TYPE_CHECKER

    def finite(kind: str) -> Callable[[Any, Any], bool]:
        def check(checker: Any, instance: Any) -> bool:
            return bool(base.is_type(instance, kind) and math.isfinite(instance))

        return check

    checker = base.redefine_many({"number": finite("number"), "integer": finite("integer")})
    cls = validators.extend(Draft202012Validator, type_checker=checker)
    return cls(load_schema(name))


def field_path(path: Iterable[Any]) -> str:
    """``["segments", 3, "length"]`` as ``"segments[3].length"`` (``"<root>"`` if empty)."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "<root>"


_TYPE_NAMES = {
    "number": "a number",
    "integer": "an integer",
    "string": "a string",
    "boolean": "true or false",
    "object": "an object",
    "array": "a list",
    "null": "null",
}


def _got(value: Any) -> str:
    """What a JSON value is, for a message: ``string 'abc'``, ``number 1e+308``, ..."""
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if value is None:
        return "null"
    if isinstance(value, float) and not math.isfinite(value):
        return f"non-finite number {value} (strict JSON has no NaN or Infinity)"
    if isinstance(value, (int, float)):
        return f"number {value!r}"
    if isinstance(value, str):
        text = repr(value)
        return f"string {text if len(text) <= 60 else text[:57] + '...'}"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    return type(value).__name__


def _explain(error: Any) -> tuple[str, str]:
    """The field (a path) and the message of one :class:`jsonschema.ValidationError`."""
    path = list(error.absolute_path)
    kw, want, inst, sub = error.validator, error.validator_value, error.instance, error.schema
    if kw == "required":
        missing = next((k for k in want if k not in inst), want[0])
        return field_path([*path, missing]), "missing required key"
    if kw == "additionalProperties":
        known = sorted(sub.get("properties", {}))
        extra = sorted(k for k in inst if k not in known)
        return field_path([*path, extra[0]]), f"unknown key; allowed keys are {known}"
    field = field_path(path)
    last = path[-1] if path else None
    hint = f" ({sub['description']})" if "description" in sub else ""
    if kw == "type":
        kinds = [want] if isinstance(want, str) else list(want)
        names = " or ".join(_TYPE_NAMES.get(k, k) for k in kinds)
        if "number" in kinds or "integer" in kinds:
            names = names.replace("a number", "a finite number")
        return field, f"must be {names}{hint}, got {_got(inst)}"
    if kw == "const":
        if last == "version":
            return field, f"unsupported version {inst!r}, expected {want!r} (the supported version)"
        if last == "format":
            return field, f"unknown format {inst!r}, expected {want!r}"
        return field, f"must be {want!r}, got {inst!r}"
    if kw == "enum":
        return field, f"must be one of {list(want)}, got {_got(inst)}"
    bounds = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}
    if kw in bounds:
        return field, f"must be {bounds[kw]} {want!r}, got {inst!r}"
    if kw == "minItems":
        if want == 1:
            return field, "must not be empty"
        return field, f"must have at least {want} entries, got {len(inst)}"
    if kw == "maxItems":
        return field, f"must have at most {want} entries, got {len(inst)}"
    if kw == "uniqueItems":
        dup = next((v for i, v in enumerate(inst) if v in inst[:i]), None)
        return field, f"must not list an entry twice; {dup!r} is listed more than once"
    if kw == "pattern":
        return field, f"must match the pattern {want!r}{hint}, got {_got(inst)}"
    if kw == "maxLength":
        return field, f"must be at most {want} characters long, got {len(inst)}"
    return field, error.message


def validate(data: Any, schema: str, fail: Callable[[str, str], DataFormatError]) -> None:
    """Validate ``data`` against the declared schema ``schema`` (:func:`load_schema`).

    The error reported is the most relevant one (:func:`jsonschema.exceptions.best_match`),
    an unsupported ``format`` or ``version`` first (it explains every other difference).

    Raises
    ------
    DataFormatError
        ``fail(field, message)``: the field as a path (``segments[3].length``) and what was
        expected (``must be a number, got string 'abc'``, ``must be <= 100000``).
    """
    from jsonschema.exceptions import best_match

    errors = list(_validator(schema).iter_errors(data))
    if not errors:
        return
    first = [e for e in errors if list(e.absolute_path)[:1] in (["format"], ["version"])]
    error = best_match(first or errors)
    raise fail(*_explain(error))


def read_json(path: Path, what: str) -> Any:
    """Read a JSON data file: UTF-8 (:func:`lmpcil._io.read_text`), at most
    :data:`MAX_JSON_BYTES`, strict JSON, no key given twice in an object.

    Raises
    ------
    DataFormatError
        Naming the file and what is wrong.
    """
    fname = str(path)
    size = path.stat().st_size
    if size > MAX_JSON_BYTES:
        raise DataFormatError(
            f"{what} {fname!r} is {size} bytes, larger than any valid one "
            f"(at most {MAX_JSON_BYTES} bytes)"
        )
    text = read_text(path, what)

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise DataFormatError(f"{what} {fname!r}: key {k!r} is given twice in an object")
            out[k] = v
        return out

    try:
        return json.loads(text, object_pairs_hook=pairs)
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{what} {fname!r}: not valid JSON ({exc})") from exc


# ============================================================================================
# track files
# ============================================================================================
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
    lane_width: tuple[list[float], list[float]] | None = None

    def fail(self, field: str, msg: str) -> DataFormatError:
        """The error for ``field`` of this file."""
        return DataFormatError(f"track file {self.path!r}: field {field!r}: {msg}")


def read_track_file(path: str | Path) -> TrackFile:
    """Read and check a track file (format in the module docstring).

    The file is read as UTF-8 and validated against the declared schema
    ``lmpcil/data/schemas/track.schema.json`` (:func:`load_schema`); then what a schema
    cannot say is checked: the total length (at most :data:`MAX_TOTAL_LENGTH_M`) and each
    kind's curvature rule (a straight's curvatures 0, an arc's equal). Curvature continuity
    and the closure of a lap are checked by :meth:`lmpcil.road.Track.load`.

    Raises
    ------
    DataFormatError
        If the file has the wrong extension, is not UTF-8 or not JSON, or any field is
        missing, of the wrong type or out of range; the message names the file and the field.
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
    data = read_json(p, "track file")
    return check_track_data(data, fname, p.stem, fail)


def check_track_data(
    data: Any, fname: str, default_name: str, fail: Callable[[str, str], DataFormatError]
) -> TrackFile:
    """The checks of :func:`read_track_file` on a track file's parsed content ``data``: the
    declared schema, the total length (at most :data:`MAX_TOTAL_LENGTH_M`), each kind's
    curvature rule and the shape of ``lane_width``. Also used on a fitted road's
    :meth:`~lmpcil.road.Track.to_dict` before it is returned (:mod:`lmpcil.road.centerline`),
    so that a road :meth:`~lmpcil.road.Track.save` writes is one the loader reads.

    Raises
    ------
    DataFormatError
        ``fail(field, message)`` for the first violation.
    """
    validate(data, "track", fail)
    raw = data["segments"]
    total = math.fsum(item["length"] for item in raw)
    if total > MAX_TOTAL_LENGTH_M:
        raise fail(
            "segments",
            f"the total length is {total:.6g} m, more than the {MAX_TOTAL_LENGTH_M:g} m a "
            "track may have (wrong units?)",
        )
    segs = []
    for i, item in enumerate(raw):
        try:
            segs.append(
                Segment(item["kind"], item["length"], item["kappa_start"], item["kappa_end"])
            )
        except InvalidInputError as exc:
            raise fail(f"segments[{i}]", str(exc)) from exc
    start = data.get("start", {})
    return TrackFile(
        fname,
        data.get("name", default_name),
        float(start.get("x", 0.0)),
        float(start.get("y", 0.0)),
        float(start.get("psi", 0.0)),
        data.get("closed", True),
        tuple(segs),
        _lane_width(data.get("lane_width"), fail),
    )


def _lane_width(raw: Any, fail: Callable[[str, str], DataFormatError]) -> Any:
    """The optional ``lane_width`` entry as ``(stations, widths)`` (shape checked here, the
    rest by the track)."""
    if raw is None:
        return None
    s, w = raw["s"], raw["width"]
    if len(s) != len(w):
        raise fail("lane_width", f"{len(s)} stations 's' and {len(w)} widths; give one each")
    return list(s), list(w)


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
                "Close the lap (e.g. with provenance/design_track.py) or add the missing "
                'segments, or, if this is an open road, say so with "closed": false'
                " (it is then driven once from start to end and never wraps)"
            ),
        )


def write_track_file(track: Any, path: str | Path) -> Path:
    """Write ``track`` (a :class:`~lmpcil.road.Track`) as a track file: JSON, floats with full
    precision, atomically (:func:`lmpcil._io.write_text`); :meth:`lmpcil.road.Track.save`.

    Raises
    ------
    InvalidInputError
        A path that does not end in ``.json``, or more than :data:`MAX_SEGMENTS` segments.
    """
    p = Path(path)
    if p.suffix.lower() != ".json":
        raise InvalidInputError(f"track files must have a .json extension, got {str(p)!r}")
    if len(track.segments) > MAX_SEGMENTS:
        raise InvalidInputError(
            f"track {track.name!r} has {len(track.segments)} segments, more than the "
            f"{MAX_SEGMENTS} a track file holds"
        )
    return write_text(p, json.dumps(track.to_dict(), indent=2) + "\n")


def load_track_file(track_type: Any, path: str | Path) -> Any:
    """Read a track file (:func:`read_track_file`) and build it as ``track_type`` (the
    :class:`~lmpcil.road.Track` class), with the checks only a built track can make (curvature
    continuity, the lane width's profile, the closure of a lap); :meth:`lmpcil.road.Track.load`.

    Raises
    ------
    DataFormatError
        As :func:`read_track_file`, and for a track that cannot be built, naming the field.
    MissingFileError
        If the file does not exist.
    """
    return build_track(track_type, read_track_file(path))


def track_from_dict(track_type: Any, data: Any, where: str = "track") -> Any:
    """Build a track (``track_type``, the :class:`~lmpcil.road.Track` class) from a track
    file's parsed content ``data`` (a :meth:`~lmpcil.road.Track.to_dict`), with every check
    :func:`load_track_file` makes; :meth:`lmpcil.road.Track.from_dict`.

    Raises
    ------
    DataFormatError
        As :func:`load_track_file`, naming ``where`` and the field.
    """

    def fail(field: str, msg: str) -> DataFormatError:
        return DataFormatError(f"{where}: field {field!r}: {msg}")

    if not isinstance(data, Mapping):
        raise DataFormatError(
            f"{where}: expected a track's JSON object (Track.to_dict()), got "
            f"{type(data).__name__} {data!r:.80}"
        )
    return build_track(track_type, check_track_data(dict(data), where, "track", fail))


def build_track(track_type: Any, spec: TrackFile) -> Any:
    """The track of a checked :class:`TrackFile`, with the checks only a built track can
    make (curvature continuity, the lane width's profile, the closure of a lap)."""
    try:
        track = track_type(
            spec.segments,
            name=spec.name,
            x0=spec.x0,
            y0=spec.y0,
            psi0=spec.psi0,
            closed=spec.closed,
        )
    except InvalidInputError as exc:
        raise spec.fail("segments", str(exc)) from exc
    if spec.lane_width is not None:
        try:
            track._set_lane_width(spec.lane_width)
        except InvalidInputError as exc:
            raise spec.fail("lane_width", str(exc)) from exc
    check_closure(track, spec)
    return track


def track_to_dict(
    name: str, start: tuple[float, float, float], closed: bool, segments, lane_width=None
) -> dict:
    """The JSON-ready description of a track (see the module docstring); ``lane_width``: the
    road's own ``(stations, widths)``, or None."""
    x0, y0, psi0 = start
    width = {}
    if lane_width is not None:
        width = {
            "lane_width": {
                "s": [float(v) for v in lane_width[0]],
                "width": [float(v) for v in lane_width[1]],
            }
        }
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "name": name,
        "units": dict(UNITS),
        "start": {"x": x0, "y": y0, "psi": psi0},
        **({} if closed else {"closed": False}),
        "segments": [seg.to_dict() for seg in segments],
        **width,
    }


__all__ = [
    "CLOSURE_GAP_M",
    "CLOSURE_HEADING_RAD",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAX_ABS_KAPPA",
    "MAX_JSON_BYTES",
    "MAX_SEGMENTS",
    "MAX_SEGMENT_LENGTH_M",
    "MAX_TOTAL_LENGTH_M",
    "UNITS",
    "TrackFile",
    "build_track",
    "check_closure",
    "check_track_data",
    "field_path",
    "load_schema",
    "load_track_file",
    "read_json",
    "read_track_file",
    "track_from_dict",
    "track_to_dict",
    "validate",
    "write_track_file",
]
