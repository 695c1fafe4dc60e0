"""The command line: the main job writes its plot and a strict-JSON metrics file."""

import json

import pytest

from lmpcil.cli import main


def test_lap_writes_plot_and_metrics(tmp_path):
    out = tmp_path / "lap"
    rc = main(["lap", "--out", str(out), "--laps", "0.05", "--no-progress"])
    assert rc == 0
    assert (out / "lap.png").stat().st_size > 10_000
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["controllers"]) == {"baseline", "mpc"}
    for m in data["controllers"].values():
        assert m["safety_violations"] == 0
        assert m["max_abs_ay"] < 4.0


def test_unknown_subcommand_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["fly"])
    assert "invalid choice" in capsys.readouterr().err


def test_missing_track_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "track.txt"
    bad.write_text("not a track")
    rc = main(["lap", "--out", str(tmp_path / "o"), "--track", str(bad), "--no-progress"])
    assert rc == 2
    assert "track.txt" in capsys.readouterr().err
