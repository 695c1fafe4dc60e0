"""The track file's declared schema (``lmpcil/data/schemas/track.schema.json``): every shipped
track validates; bad input (types, ranges, caps, versions, encodings) is refused with the file
and the field named."""

from __future__ import annotations

import gzip
import json
import tracemalloc
from pathlib import Path

import pytest

from lmpcil._io import shipped
from lmpcil.errors import DataFormatError
from lmpcil.road import Track, paper_track
from lmpcil.road import schema as S

ROOT = Path(__file__).resolve().parents[2]
SHIPPED_TRACKS = [
    shipped("track.json"),
    *sorted(shipped("roads").glob("*.json")),
    ROOT / "examples" / "open-road.json",
]


def _validator(name: str):
    from jsonschema import Draft202012Validator

    schema = S.load_schema(name)
    Draft202012Validator.check_schema(schema)
    return Draft202012Validator(schema)


def _write(tmp_path: Path, data: dict, name: str = "bad.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data), encoding="utf-8")
    return p


def _load_error(tmp_path: Path, mutate) -> str:
    data = paper_track().to_dict()
    mutate(data)
    with pytest.raises(DataFormatError) as info:
        Track.load(_write(tmp_path, data))
    msg = str(info.value)
    assert "bad.json" in msg
    return msg


# ---- the schema and the shipped files --------------------------------------------------------
@pytest.mark.parametrize("path", SHIPPED_TRACKS, ids=lambda p: p.name)
def test_every_shipped_track_file_validates(path: Path) -> None:
    assert path.is_file()
    errors = list(_validator("track").iter_errors(json.loads(path.read_text(encoding="utf-8"))))
    assert errors == []
    Track.load(path)


def test_schemas_are_valid_draft_2020_12_and_match_the_caps() -> None:
    for name in ("track", "meta"):
        schema = S.load_schema(name)
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        _validator(name)
    seg = S.load_schema("track")["properties"]["segments"]
    assert seg["maxItems"] == S.MAX_SEGMENTS
    props = seg["items"]["properties"]
    assert props["length"]["maximum"] == S.MAX_SEGMENT_LENGTH_M
    assert props["kappa_start"]["maximum"] == S.MAX_ABS_KAPPA == -props["kappa_end"]["minimum"]
    assert S.load_schema("track")["properties"]["version"]["const"] == S.FORMAT_VERSION


# ---- types and ranges ------------------------------------------------------------------------
def test_segment_length_of_wrong_type_names_field_and_type(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d["segments"][3].update(length="abc"))
    assert "field 'segments[3].length'" in msg and "must be a finite number" in msg
    assert "got string 'abc'" in msg


def test_a_1e9_m_straight_is_refused_before_memory_is_spent(tmp_path: Path) -> None:
    tracemalloc.start()  # building its tables would ask for 29.8 GiB
    msg = _load_error(
        tmp_path,
        lambda d: d.update(
            closed=False,
            segments=[{"kind": "straight", "length": 1e9, "kappa_start": 0, "kappa_end": 0}],
        ),
    )
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50_000_000
    assert "field 'segments[0].length'" in msg and "must be <= 100000" in msg


def test_total_length_is_capped(tmp_path: Path) -> None:
    straight = {"kind": "straight", "length": 90000.0, "kappa_start": 0.0, "kappa_end": 0.0}
    msg = _load_error(tmp_path, lambda d: d.update(closed=False, segments=[straight] * 12))
    assert "field 'segments'" in msg and "total length is 1.08e+06 m" in msg and "1e+06" in msg


def test_number_of_segments_is_capped(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d.update(segments=d["segments"] * 1000))
    assert "field 'segments'" in msg and "must have at most 10000 entries" in msg


def test_curvature_is_bounded(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d["segments"][2].update(kappa_start=2.0, kappa_end=2.0))
    assert "field 'segments[2].kappa_start'" in msg and "must be <= 1" in msg


def test_unsupported_version_names_the_supported_one(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d.update(version=99, future_key=1))
    assert "field 'version'" in msg and "unsupported version 99, expected 1" in msg


def test_closed_as_a_string_is_refused(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d.update(closed="false"))
    assert "field 'closed'" in msg and "true or false" in msg and "got string 'false'" in msg


def test_unknown_kind_lists_the_kinds(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d["segments"][2].update(kind="spiral"))
    assert "field 'segments[2].kind'" in msg and "must be one of" in msg and "'clothoid'" in msg


def test_nan_is_not_a_number(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d["start"].update(x=float("nan")))
    assert "field 'start.x'" in msg and "non-finite" in msg


def test_a_key_given_twice_is_refused(tmp_path: Path) -> None:
    text = json.dumps(paper_track().to_dict())
    p = tmp_path / "bad.json"
    p.write_text(text[:-1] + ', "closed": true, "closed": false}', encoding="utf-8")
    with pytest.raises(DataFormatError, match="bad.json.*'closed' is given twice"):
        Track.load(p)


def test_kind_rules_stay_in_code(tmp_path: Path) -> None:
    msg = _load_error(tmp_path, lambda d: d["segments"][0].update(kappa_end=0.01))
    assert "field 'segments[0]'" in msg and "straight" in msg


# ---- encodings -------------------------------------------------------------------------------
def _text() -> str:
    return json.dumps(
        paper_track().to_dict() | {"description": "Ñürburgring-like"}, ensure_ascii=False
    )


@pytest.mark.parametrize(
    ("encode", "found"),
    [
        (lambda t: gzip.compress(t.encode("utf-8")), "gzip"),
        (lambda t: t.encode("latin-1"), "latin-1"),
        (lambda t: t.encode("utf-16"), "UTF-16"),
    ],
    ids=["gzip", "latin-1", "utf-16"],
)
def test_a_track_file_not_in_utf8_names_the_encoding_found(tmp_path: Path, encode, found) -> None:
    p = tmp_path / "bad.json"
    p.write_bytes(encode(_text()))
    with pytest.raises(DataFormatError) as info:
        Track.load(p)
    msg = str(info.value)
    assert "track file" in msg and "bad.json" in msg and "not UTF-8" in msg and found in msg


def test_a_track_file_with_a_byte_order_mark_loads(tmp_path: Path) -> None:
    p = tmp_path / "bom.json"
    p.write_bytes(b"\xef\xbb\xbf" + _text().encode("utf-8"))
    assert Track.load(p).segments == paper_track().segments
