"""The application's jobs on an open road (moved here from ``tests/road/test_open_road.py``,
whose tests stay below the application): ``reproduce`` and ``lmpcil sweep`` take the road
their demonstrations were recorded on and refuse another before anything is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.human import generate_demos
from lmpcil.road import Track
from lmpcil.studies.reproduction import reproduce
from lmpcil.studies.sweep import load_config, run_sweep

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "open-road.json"


def test_reproduce_and_sweep_take_the_track_and_refuse_another(tmp_path):
    generate_demos(
        tmp_path / "demos",
        laps=1,
        plant="nonlinear",
        progress=False,
        track=Track.load(EXAMPLE),
        plots=False,
        max_steps=20,
    )
    with pytest.raises(InvalidInputError, match="recorded on track 's-bend'"):
        reproduce(tmp_path / "out", tmp_path / "demos", quick=True, progress=False)
    assert not (tmp_path / "out").exists()  # refused before anything is written
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(f'[sweep]\ntrack = "{tmp_path / "none.json"}"\n[grid]\nseed = [0]\n')
    with pytest.raises(FileNotFoundError):
        load_config(cfg)
    cfg.write_text(f'[sweep]\ntrack = "{EXAMPLE}"\n[grid]\nseed = [0]\n')
    assert load_config(cfg)["sweep"]["track"] == str(EXAMPLE.resolve())
    # a sweep over data of another road than its track is refused before any point runs
    cfg.write_text(f'[sweep]\ndata = "{tmp_path / "demos"}"\n[grid]\nseed = [0]\n')
    with pytest.raises(InvalidInputError, match="sweep config .*recorded on track 's-bend'"):
        run_sweep(cfg, tmp_path / "sw", progress=False)
    assert not (tmp_path / "sw").exists()
