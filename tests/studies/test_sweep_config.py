"""Bad sweep files (issue 32): each refused by ``load_config`` before any point runs, with the
file, the table and the field named. Nothing here trains: every check is at load time."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lmpcil.cli import main
from lmpcil.errors import DataFormatError, InvalidInputError, LmpcilError
from lmpcil.studies.settings import parse_laps
from lmpcil.studies.sweep import (
    CONDITION_METRICS,
    LEARNED_METRICS,
    ROW_METRICS,
    grid_points,
    load_config,
)

BASE = """[sweep]
experiment = "d1-static"
quick = true
val_laps = "9"
test_laps = "10"
{sweep}

[settings]
epochs = 1

[grid]
{grid}
"""


def _write(tmp_path: Path, grid: str = "seed = [0]", sweep: str = "", name="s.toml") -> Path:
    path = tmp_path / name
    path.write_text(BASE.format(sweep=sweep, grid=grid), encoding="utf-8")
    return path


def _refused(path: Path, *fragments: str, error: type[Exception] = InvalidInputError) -> str:
    with pytest.raises(error) as info:
        load_config(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


# ------------------------------------------------------------------------------ encodings
def test_a_utf16_sweep_file_is_refused_naming_the_encoding(tmp_path):
    path = tmp_path / "utf16.toml"
    path.write_bytes(BASE.format(sweep="", grid="seed = [0]").encode("utf-16"))  # with a BOM
    msg = _refused(path, "sweep config", "not UTF-8", "UTF-16", error=DataFormatError)
    assert "save it as UTF-8" in msg


def test_a_latin1_sweep_file_is_refused_naming_the_encoding(tmp_path):
    path = tmp_path / "latin1.toml"
    text = BASE.format(sweep='# r\u00e9glage: "caf\u00e9"', grid="seed = [0]")
    path.write_bytes(text.encode("latin-1"))
    _refused(path, "not UTF-8", "byte 0xe9", "latin-1", "save it as UTF-8", error=DataFormatError)
    # the same text as UTF-8, with or without a byte-order mark, reads
    path.write_bytes(text.encode("utf-8"))
    assert load_config(path)["grid"] == {"seed": [0]}
    path.write_bytes(text.encode("utf-8-sig"))
    assert load_config(path)["grid"] == {"seed": [0]}


# ------------------------------------------------------------------------------ types
def test_condition_as_a_list_is_refused_with_the_accepted_type(tmp_path):
    _refused(
        _write(tmp_path, sweep='condition = ["nominal", "displaced"]'),
        "[sweep] condition must be the name of one condition (a string)",
        "got an array ['nominal', 'displaced']",
        "[grid] as condition = [...]",
    )
    _refused(
        _write(tmp_path, grid='condition = [["nominal"], ["displaced"]]'),
        "[grid] condition entry 1 must be one of condition names (strings)",
        "got an array ['nominal']",
    )
    _refused(_write(tmp_path, grid="condition = [1]"), "[grid] condition entry 1", "an integer 1")
    cfg = load_config(_write(tmp_path, grid='condition = ["nominal", "displaced"]'))
    assert [p["values"]["condition"] for p in grid_points(cfg)] == ["nominal", "displaced"]


@pytest.mark.parametrize("key", ["quick", "allow_overlap"])
@pytest.mark.parametrize("value", ['"no"', '"false"', "0", "1", "[true]"])
def test_boolean_fields_must_be_toml_booleans(tmp_path, key, value):
    # BASE sets quick = true: give the value by replacing that line
    path = _write(tmp_path, sweep="" if key == "quick" else f"{key} = {value}")
    if key == "quick":
        path.write_text(path.read_text().replace("quick = true", f"quick = {value}"))
    _refused(path, f"[sweep] {key} must be true or false (a TOML boolean", "got ")


def test_real_booleans_are_taken(tmp_path):
    path = _write(tmp_path, sweep="allow_overlap = true")
    path.write_text(path.read_text().replace("quick = true", "quick = false"))
    cfg = load_config(path)
    assert cfg["sweep"]["quick"] is False and cfg["sweep"]["allow_overlap"] is True


def test_eval_laps_in_settings_or_grid_must_be_a_boolean(tmp_path):
    _refused(
        _write(tmp_path, grid='eval_laps = ["no"]'),
        "eval_laps=",
        "eval_laps must be True or False, got 'no'",
    )
    path = _write(tmp_path)
    path.write_text(path.read_text().replace("epochs = 1", "epochs = 1\neval_laps = 0"))
    _refused(path, "eval_laps must be True or False, got 0")


@pytest.mark.parametrize(
    ("line", "fragments"),
    [
        ("experiment = 5", ["[sweep] experiment must be a name (a string)", "an integer 5"]),
        ('eval_plant = ["nonlinear"]', ["[sweep] eval_plant must be a name", "an array"]),
        ("metric = 1.5", ["[sweep] metric must be a name (a string)", "a float 1.5"]),
        ("data = 5", ["[sweep] data must be a file or directory name", "an integer 5"]),
        ("track = false", ["[sweep] track must be a file or directory name", "a boolean"]),
        ("val_laps = [9]", ["[sweep] val_laps must be a lap text", "an array [9]"]),
        ("test_laps = true", ["[sweep] test_laps must be a lap text", "a boolean True"]),
        ("test_laps = 10.0", ["[sweep] test_laps must be a lap text", "a float 10.0"]),
        ("max_points = true", ["[sweep] max_points must be an integer >= 1"]),
        ('eval_plant = "pacejka"', ["[sweep] eval_plant must be one of", "got 'pacejka'"]),
    ],
)
def test_sweep_fields_of_the_wrong_type_are_refused(tmp_path, line, fragments):
    key = line.split(" =")[0]
    path = _write(tmp_path)
    text = path.read_text()
    if f"\n{key} = " in text:  # a line BASE gives: replace it
        start = text.index(f"\n{key} = ") + 1
        text = text[:start] + line + text[text.index("\n", start) :]
    else:
        text = text.replace("[settings]", f"{line}\n\n[settings]")
    path.write_text(text)
    _refused(path, *fragments)


def test_grid_special_keys_take_strings(tmp_path):
    _refused(
        _write(tmp_path, grid='laps = [["1-2"], ["3-4"]]'),
        "[grid] laps entry 1 must be one of lap texts",
        "an array ['1-2']",
    )
    _refused(_write(tmp_path, grid="laps = [true]"), "[grid] laps entry 1", "a boolean True")
    path = _write(tmp_path, grid="experiment = [1]")
    path.write_text(path.read_text().replace('experiment = "d1-static"\n', "", 1))
    _refused(path, "[grid] experiment entry 1", "an integer")
    _refused(_write(tmp_path, grid='data = ["D1", 2]'), "[grid] data entry 2", "an integer 2")
    cfg = load_config(_write(tmp_path, grid='laps = [1, "3-4"]'))  # a lap number is a lap text
    assert [p["values"]["laps"] for p in grid_points(cfg)] == [1, "3-4"]


def test_tables_must_be_tables(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("sweep = 5\n[grid]\nseed = [0]\n")
    _refused(path, "sweep must be a table ([sweep] on a line of its own)", "an integer 5")
    path.write_text('settings = "epochs=2"\n[grid]\nseed = [0]\n')
    _refused(path, "settings must be a table", "a string")
    path.write_text("grid = [1, 2]\n")
    _refused(path, "grid must be a table", "an array")


def test_special_keys_in_settings_are_pointed_to_the_grid(tmp_path):
    path = _write(tmp_path)
    path.write_text(path.read_text().replace("epochs = 1", 'laps = "3-4"'))
    _refused(path, "[settings] has unknown field(s) ['laps']", "['laps'] go in [grid]")


def test_a_key_in_both_sweep_and_grid_is_refused(tmp_path):
    _refused(
        _write(tmp_path, sweep='condition = "nominal"', grid='condition = ["displaced"]'),
        "field(s) ['condition'] are in both [sweep] and [grid]",
    )
    path = _write(tmp_path, grid='experiment = ["d1-static", "bco"]')  # BASE names one
    _refused(path, "field(s) ['experiment'] are in both [sweep] and [grid]")
    path.write_text(path.read_text().replace('experiment = "d1-static"\n', "", 1))
    cfg = load_config(path)
    assert cfg["grid"]["experiment"] == ["d1-static", "bco"]


# ------------------------------------------------------------------------------ metric
def test_a_misspelt_metric_is_refused_listing_the_known_ones(tmp_path):
    msg = _refused(
        _write(tmp_path, sweep='metric = "imitation_sqr"'),
        "[sweep] metric 'imitation_sqr' is not a metric of the rows",
    )
    for name in ROW_METRICS:
        assert name in msg
    for name in ROW_METRICS:  # each known one is taken
        assert load_config(_write(tmp_path, sweep=f'metric = "{name}"'))["sweep"]["metric"] == name


def test_a_condition_metric_needs_a_condition(tmp_path):
    for name in CONDITION_METRICS:
        _refused(
            _write(tmp_path, sweep=f'metric = "{name}"'),
            f"[sweep] metric {name!r} is measured only under a condition",
        )
        cfg = load_config(
            _write(tmp_path, sweep=f'metric = "{name}"', grid='condition = ["nominal"]')
        )
        assert cfg["sweep"]["metric"] == name
        cfg = load_config(_write(tmp_path, sweep=f'metric = "{name}"\ncondition = "displaced"'))
        assert cfg["sweep"]["metric"] == name


def test_a_learned_parameter_is_a_metric_only_where_every_point_learns_it(tmp_path):
    assert load_config(_write(tmp_path, sweep='metric = "dbar"'))["sweep"]["metric"] == "dbar"
    path = _write(tmp_path, sweep='metric = "W_d"', grid='experiment = ["d1-static", "bco"]')
    path.write_text(path.read_text().replace('experiment = "d1-static"\n', "", 1))
    msg = _refused(path, "[sweep] metric 'W_d' is not in the rows of experiment(s) bco")
    assert "W_d," not in msg.split("choose one of")[1]  # the list holds what every row holds
    path.write_text(path.read_text().replace('"bco"', '"d1-indirect"'))
    assert load_config(path)["sweep"]["metric"] == "W_d"
    path.write_text(path.read_text().replace('"W_d"', '"dbar"'))
    _refused(path, "metric 'dbar' is not in the rows of experiment(s) d1-indirect")
    _refused(  # under a condition the rows hold no learned parameter
        _write(tmp_path, sweep='metric = "dbar"', grid='condition = ["nominal"]'),
        "metric 'dbar' is not in the rows of experiment(s) d1-static (a learned parameter",
    )


def test_the_learned_metrics_are_what_each_experiment_learns():
    """LEARNED_METRICS (what load_config accepts as a metric) against the policies' own
    learned values (what a row holds), for every experiment."""
    from lmpcil.road import load_track
    from lmpcil.studies.evaluation import learned_values
    from lmpcil.studies.settings import EXPERIMENTS
    from lmpcil.studies.training import make_policy
    from lmpcil.vehicle import VehicleParams

    track = load_track(None)
    for kind in EXPERIMENTS:
        policy = make_policy(kind, track, 4.5, VehicleParams())
        assert set(learned_values(policy)) == set(LEARNED_METRICS.get(kind, ())), kind


# ------------------------------------------------------------------------------ duplicates
@pytest.mark.parametrize(
    ("grid", "fragments"),
    [
        ('laps = ["1-2", "01-02"]', ["'1-2' and '01-02' are the same laps [1, 2]"]),
        ('laps = ["1-2", "2, 1", "3-4"]', ["'1-2' and '2, 1' are the same laps [1, 2]"]),
        ('laps = [3, "3", "03-3"]', ["3 and '3' and '03-3' are the same laps [3]"]),
        ("seed = [0, 1, 0]", ["[grid] seed", "(0 and 0)"]),
        ("lr = [1, 1.0, 0.1]", ["[grid] lr", "(1 and 1.0)"]),
        ('condition = ["nominal", "nominal"]', ["[grid] condition"]),
        ('data = ["d/../D1", "D1"]', ["[grid] data", "are the same directory"]),
    ],
)
def test_grid_values_denoting_the_same_point_are_refused(tmp_path, grid, fragments):
    _refused(
        _write(tmp_path, grid=grid),
        "names the same value more than once",
        "give each value once",
        *fragments,
    )


def test_experiment_named_twice_in_the_grid_is_refused(tmp_path):
    path = _write(tmp_path, grid='experiment = ["bco", "bco"]')
    path.write_text(path.read_text().replace('experiment = "d1-static"\n', "", 1))
    _refused(path, "[grid] experiment names the same value more than once ('bco' and 'bco')")


# laps of their own: not the validation lap 9 nor the test lap 10
_LAPS = st.lists(
    st.sampled_from([*range(1, 9), *range(11, 25)]), min_size=1, max_size=6, unique=True
)


@st.composite
def _spelling(draw, laps: list[int]) -> str:
    """One text that parse_laps reads as ``laps`` (in some order): runs of consecutive laps
    as ranges or not, zero-padded or not, parts shuffled, spaces around."""
    nums = sorted(laps)
    runs: list[list[int]] = []
    for n in nums:
        if runs and runs[-1][-1] == n - 1 and draw(st.booleans()):
            runs[-1].append(n)
        else:
            runs.append([n])
    parts = []
    for run in runs:
        pad = draw(st.integers(1, 3))
        if len(run) > 1:
            parts.append(f"{run[0]:0{pad}d}{' ' * draw(st.integers(0, 1))}-{run[-1]:0{pad}d}")
        else:
            parts.append(f"{run[0]:0{pad}d}")
    parts = draw(st.permutations(parts))
    return ",".join(" " * draw(st.integers(0, 1)) + p for p in parts)


@settings(
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    max_examples=60,
)
@given(data=st.data(), laps=_LAPS, other=_LAPS)
def test_lap_spellings_of_the_same_laps_are_one_point(tmp_path, data, laps, other):
    """Two spellings of the same laps are refused as one point named twice; two different
    lap sets are two points."""
    a, b = data.draw(_spelling(laps)), data.draw(_spelling(laps))
    assert sorted(parse_laps(a)) == sorted(parse_laps(b)) == sorted(laps)
    path = _write(tmp_path, grid=f"laps = [{a!r}, {b!r}]".replace("'", '"'))
    _refused(path, "are the same laps", str(sorted(laps)))
    c = data.draw(_spelling(other))
    path = _write(tmp_path, grid=f"laps = [{a!r}, {c!r}]".replace("'", '"'))
    if sorted(other) == sorted(laps):
        _refused(path, "are the same laps")
    else:
        assert [p["values"]["laps"] for p in grid_points(load_config(path))] == [a, c]


# ------------------------------------------------------------------------------ test laps
def test_training_or_validation_laps_that_are_test_laps_are_refused(tmp_path):
    _refused(
        _write(tmp_path, grid='laps = ["10"]'),
        "[grid] laps '10': lap(s) [10] are both training laps [10] and [sweep] test_laps [10]",
        "allow_overlap = true",
    )
    path = _write(tmp_path)
    path.write_text(path.read_text().replace('test_laps = "10"', 'test_laps = "9"'))
    _refused(path, "lap(s) [9] are both [sweep] val_laps [9] and test_laps [9]")
    assert load_config(_write(tmp_path, sweep="allow_overlap = true", grid='laps = ["10"]'))
    # under a condition on another road the test laps are that road's: no overlap to refuse
    cfg = load_config(_write(tmp_path, grid='laps = ["10"]\ncondition = ["unseen-road"]'))
    assert cfg["grid"]["laps"] == ["10"]
    _refused(
        _write(tmp_path, grid='laps = ["10"]\ncondition = ["unseen-road", "nominal"]'),
        "are both training laps [10] and [sweep] test_laps [10]",
    )


# ------------------------------------------------------------------------------ the CLI
@pytest.mark.parametrize(
    "content",
    [
        BASE.format(sweep='metric = "imitation_sqr"', grid="seed = [0]").encode(),
        BASE.format(sweep='condition = ["nominal"]', grid="seed = [0]").encode(),
        BASE.format(sweep="", grid="seed = [0]").encode("utf-16"),
        BASE.format(sweep="# caf\u00e9", grid="seed = [0]").encode("latin-1"),
        BASE.format(sweep="", grid='laps = ["1-2", "01-02"]').encode(),
        BASE.format(sweep="", grid="seed = [0]").replace("quick = true", 'quick = "no"').encode(),
    ],
    ids=["metric", "condition-list", "utf16", "latin1", "same-laps", "quick-string"],
)
def test_lmpcil_sweep_with_a_bad_config_exits_2_before_any_point(
    tmp_path, capsys, monkeypatch, content
):
    from lmpcil.studies import sweep as sweep_mod

    def no_training(*args, **kwargs):
        raise AssertionError("a point ran")

    monkeypatch.setitem(sys.modules, "ray", None)
    monkeypatch.setattr(sweep_mod, "run_point", no_training)
    cfg = tmp_path / "bad.toml"
    cfg.write_bytes(content)
    out = tmp_path / "out"
    rc = main(["sweep", "--config", str(cfg), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("lmpcil: error: ") and "bad.toml" in err and "Traceback" not in err
    assert not out.exists()  # refused before anything is written


def test_every_refusal_is_an_lmpcil_error(tmp_path):
    """The two error kinds are both LmpcilError and ValueError (what the CLI and callers
    catch), never a TypeError or UnicodeDecodeError."""
    path = tmp_path / "x.toml"
    path.write_bytes(b"\xff\xfe" + "[grid]\nseed = [0]\n".encode("utf-16-le"))
    with pytest.raises(LmpcilError) as info:
        load_config(path)
    assert isinstance(info.value, ValueError) and not isinstance(info.value, UnicodeError)
    path.write_text('[sweep]\ncondition = [["a"]]\n[grid]\nseed = [0]\n')
    with pytest.raises(LmpcilError) as info:
        load_config(path)
    assert isinstance(info.value, ValueError) and not isinstance(info.value, TypeError)


def test_an_unreadable_sweep_file_is_a_clear_error(tmp_path, monkeypatch):
    from lmpcil.studies import sweep as sweep_mod

    def denied(path, what="file"):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(sweep_mod, "read_text", denied)  # (as root, chmod 000 still reads)
    _refused(_write(tmp_path), "cannot be read (Permission denied); check its permissions")
