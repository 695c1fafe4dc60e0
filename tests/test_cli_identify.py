"""The ``identify`` command and ``demos generate --vehicle``."""

from __future__ import annotations

import pytest

from lmpcil.cli import build_parser, main
from lmpcil.human import generate_demos
from lmpcil.vehicle import load_car


@pytest.fixture(scope="module")
def data(tmp_path_factory, track):
    root = tmp_path_factory.mktemp("demos")
    generate_demos(
        root, datasets=("D2",), laps=1, plant="nonlinear", progress=False, max_steps=70,
        track=track, plots=False,
    )  # fmt: skip
    return root / "D2"


def test_identify_writes_a_loadable_car_file(data, tmp_path, capsys):
    out = tmp_path / "car.json"
    argv = ["identify", "--data", str(data), "--laps", "1", "--val-laps", "1"]
    argv += ["--model", "linear-bicycle", "--max-iter", "5", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "| identified |" in text and "| default |" in text and f"wrote {out}" in text
    car = load_car(out)
    assert car.model == "linear-bicycle" and car.source["laps"] == [1]
    assert main(argv) == 2  # an existing --out is refused
    assert "already exists" in capsys.readouterr().err
    assert main([*argv, "--overwrite"]) == 0
    assert load_car(out).model == "linear-bicycle"


def test_identify_refuses_laps_the_data_lacks(data, tmp_path, capsys):
    out = tmp_path / "car.json"
    argv = ["identify", "--data", str(data), "--out", str(out), "--no-progress"]
    assert main(argv) == 2  # default --laps 1-2 --val-laps 9-10: the data have one lap
    assert "not in the dataset" in capsys.readouterr().err
    assert not out.exists()


def test_demos_generate_takes_a_vehicle(tmp_path, capsys):
    parser = build_parser()
    assert parser.parse_args(["demos", "generate"]).vehicle == 1
    assert parser.parse_args(["demos", "generate", "--vehicle", "3"]).vehicle == 3
    assert main(["demos", "generate", "--vehicle", "4", "--out", str(tmp_path / "d")]) == 2
    assert "no multi-body model" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
