"""The demonstrations as Minari datasets: an exact round trip (the ``minari`` extra)."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("minari")

from lmpcil import _io  # noqa: E402
from lmpcil.cli import main  # noqa: E402
from lmpcil.errors import DataFormatError, OutputExistsError  # noqa: E402
from lmpcil.human import SHIPPED_DEMOS, load_dataset  # noqa: E402
from lmpcil.human.minari_io import export_minari, load_minari  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("minari") / "root"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's notes on scores it does not compute
        paths = export_minari(SHIPPED_DEMOS, out)
    return out, paths


@pytest.mark.parametrize("name", ["D1", "D2"])
def test_round_trip_is_exact(exported, name):
    out, paths = exported
    back = load_minari(out / "lmpcil" / f"{name}-v0")
    orig = load_dataset(name=name)
    assert back.name == name and back.lane_width == orig.lane_width and back.meta == orig.meta
    assert [lap.number for lap in back.laps] == [lap.number for lap in orig.laps]
    for a, b in zip(back.laps, orig.laps, strict=True):
        assert set(a.data) == set(b.data)
        for col in b.data:
            assert np.array_equal(a.data[col], b.data[col]), col  # bit for bit


def test_episodes_and_metadata_are_what_minari_users_read(exported):
    import minari

    out, _ = exported
    mds = minari.MinariDataset(str(out / "lmpcil" / "D1-v0" / "data"))
    orig = load_dataset(name="D1")
    assert mds.total_episodes == len(orig.laps)
    ep = next(mds.iterate_episodes())
    lap = orig.laps[0]
    assert ep.observations.shape == (lap.n, 6) and ep.actions.shape == (lap.n - 1, 1)
    assert np.array_equal(ep.observations, lap.states)
    assert np.array_equal(ep.actions[:, 0], lap["steering_rate"][:-1])
    assert bool(ep.truncations[-1]) and not np.any(ep.terminations)
    md = mds.storage.metadata
    assert md["lmpcil_lane_width_m"] == 4.5
    assert "HumanDriver" in json.loads(md["lmpcil_driver"])["model"]
    assert json.loads(md["lmpcil_road"])["name"] == orig.meta["track"]["name"]
    assert json.loads(md["lmpcil_car"]) == orig.meta["plant"]


def test_cli_export_refuses_an_existing_out_and_names_foreign_data(tmp_path, capsys, exported):
    out, _ = exported
    rc = main(["demos", "export", "--format", "minari", "--out", str(out)])
    assert rc == 2 and "already exists" in capsys.readouterr().err
    new = tmp_path / "m"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["demos", "export", "--format", "minari", "--datasets", "D2", "--out", str(new)])
    assert rc == 0 and (new / "lmpcil" / "D2-v0").is_dir()
    assert not (new / "lmpcil" / "D1-v0").exists()
    _io.verify_manifest(new, kind="demos export")
    with pytest.raises(OutputExistsError):
        export_minari(SHIPPED_DEMOS, new)
    with pytest.raises(DataFormatError, match="not a Minari dataset"):
        load_minari(tmp_path)


def test_without_minari_the_extra_is_named():
    code = (
        "import sys; sys.modules['minari'] = None\n"
        "from lmpcil.human.minari_io import load_minari\n"
        "try:\n    load_minari('x')\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert "pip install 'lmpcil[minari]'" in out.stdout, out.stderr[-2000:]
