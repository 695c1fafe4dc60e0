"""Minari datasets that are the environment's: ``recover_environment()`` builds
``lmpcil/LaneKeeping-v0`` with the dataset's car, road, lane width and speed; observations in
the environment's layout; a lap replays in it; ``demos export`` with a relative ``--out``,
and a failed export leaves nothing."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("minari")
pytest.importorskip("gymnasium")

import minari  # noqa: E402

from lmpcil.cli import main  # noqa: E402
from lmpcil.errors import InvalidInputError  # noqa: E402
from lmpcil.human import SHIPPED_DEMOS, generate_demos, load_dataset  # noqa: E402
from lmpcil.human.minari_io import export_minari, load_minari  # noqa: E402
from lmpcil.road import load_track  # noqa: E402


def _quiet_export(*args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's notes on scores it does not compute
        return export_minari(*args, **kw)


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    out = tmp_path_factory.mktemp("menv") / "root"
    _quiet_export(SHIPPED_DEMOS, out)
    return out


@pytest.fixture(scope="module")
def pacejka(tmp_path_factory):
    """Two laps of D1 on the Pacejka plant, every digit written, exported."""
    root = tmp_path_factory.mktemp("pacejka")
    generate_demos(
        root / "data", seed=3, datasets=("D1",), laps=2, plant="nonlinear", progress=False,
        plots=False, digits=17,
    )  # fmt: skip
    _quiet_export(root / "data", root / "out")
    return root


def _replay(env, ep):
    """Step ``env`` from the episode's first state with its actions: the observations and
    rewards it yields, as long as the episode (or until the environment ends it)."""
    obs, _ = env.reset(options={"x0": ep.observations[0, :6]})
    seen, rewards = [obs], []
    for a in ep.actions:
        obs, r, terminated, truncated, _ = env.step(a)
        seen.append(obs)
        rewards.append(r)
        if terminated or truncated:
            break
    return np.stack(seen), np.asarray(rewards)


@pytest.mark.parametrize("name", ["D1", "D2"])
def test_recover_environment_builds_the_datasets_environment(shipped, name):
    mds = minari.MinariDataset(str(shipped / "lmpcil" / f"{name}-v0" / "data"))
    meta = load_dataset(name=name).meta
    spec = mds.env_spec
    assert spec.id == "lmpcil/LaneKeeping-v0"
    assert spec.kwargs["plant"] == meta["plant"]  # the demonstrator's car, not a default
    assert spec.kwargs["lane_width"] == meta["lane_width_m"]
    assert spec.kwargs["vehicle"]["vx"] == meta["speed_mps"]
    for eval_env in (False, True):
        env = mds.recover_environment(eval_env=eval_env).unwrapped
        assert env.plant_name == "commonroad" and env.lane_width == meta["lane_width_m"]
        assert env.track.length == meta["track"]["length_m"]
        assert env.observation_space == mds.observation_space
        assert env.action_space == mds.action_space
        env.close()
    env = mds.recover_environment()
    for k, ep in enumerate(mds.iterate_episodes()):
        assert all(mds.observation_space.contains(o) for o in ep.observations[::50])
        assert np.all(np.abs(ep.actions) <= mds.action_space.high)
        if k == 0:
            # the observation the environment starts an episode with, from the lap's state
            obs, _ = env.reset(options={"x0": ep.observations[0, :6]})
            assert np.array_equal(obs, ep.observations[0])
    # the shipped laps are written with 9 digits and driven by CommonRoad's own function:
    # their first lap replays on the multi-body car to a few micrometres
    seen, rewards = _replay(env, next(mds.iterate_episodes()))
    first = next(mds.iterate_episodes())
    assert len(seen) == len(first.observations)
    assert np.max(np.abs(seen - first.observations)) < 1e-3
    assert np.max(np.abs(rewards - first.rewards)) < 1e-3


def test_a_lap_replays_in_the_recovered_environment_on_the_pacejka_plant(pacejka):
    mds = minari.MinariDataset(str(pacejka / "out" / "lmpcil" / "D1-v0" / "data"))
    assert mds.env_spec.kwargs["plant"]["options"]["substeps"] == 10  # as it was driven
    env = mds.recover_environment()
    ep = next(mds.iterate_episodes())
    seen, rewards = _replay(env, ep)
    assert seen.shape == ep.observations.shape  # the whole lap, not ended early
    assert np.max(np.abs(seen - ep.observations)) <= 1e-9
    assert np.max(np.abs(rewards - ep.rewards)) <= 1e-9
    # the 6-state layout kept in the infos, under the lap file's names
    names = ("vy", "yaw_rate", "s", "d", "heading_error", "steering_angle")
    assert np.array_equal(np.stack([ep.infos[n] for n in names], axis=1), ep.observations[:, :6])


def test_the_round_trip_stays_exact_with_the_environments_layout(pacejka):
    back = load_minari(pacejka / "out" / "lmpcil" / "D1-v0")
    orig = load_dataset(pacejka / "data" / "D1")
    for a, b in zip(back.laps, orig.laps, strict=True):
        for col in b.data:
            assert np.array_equal(a.data[col], b.data[col]), col


def test_an_export_from_before_the_environment_is_named_on_loading(tmp_path, pacejka):
    import shutil

    ds = tmp_path / "D1-v0"
    shutil.copytree(pacejka / "out" / "lmpcil" / "D1-v0", ds)
    path = ds / "data" / "metadata.json"
    md = json.loads(path.read_text())
    del md["lmpcil_lookahead_m"]
    path.write_text(json.dumps(md))
    with pytest.raises(Exception, match="lmpcil_lookahead_m.*exported before"):
        load_minari(ds)


def test_a_track_that_is_not_the_datasets_is_refused_before_writing(tmp_path):
    other = load_track(SHIPPED_DEMOS.parent / "roads" / "tight-lap.json")
    with pytest.raises(InvalidInputError, match="recorded on"):
        _quiet_export(SHIPPED_DEMOS, tmp_path / "out", track=other)
    assert not (tmp_path / "out").exists() and os.listdir(tmp_path) == []


def test_cli_export_with_a_relative_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["demos", "export", "--format", "minari", "--datasets", "D2", "--out", "mexp"])
    assert rc == 0, capsys.readouterr().err
    back = load_minari(Path("mexp") / "lmpcil" / "D2-v0")
    assert back.name == "D2"
    assert sorted(os.listdir(tmp_path)) == ["mexp"]  # no partial directory left
    assert not (tmp_path / "mexp" / ".mexp").exists()


def test_an_export_that_fails_midway_leaves_nothing(tmp_path, monkeypatch):
    calls = []
    real = minari.create_dataset_from_buffers

    def second_fails(*args, **kw):
        calls.append(args[0])
        if len(calls) == 2:
            raise OSError("disk full (simulated)")
        return real(*args, **kw)

    monkeypatch.setattr(minari, "create_dataset_from_buffers", second_fails)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OSError, match="simulated"):
        _quiet_export(SHIPPED_DEMOS, "mexp")
    assert calls == ["lmpcil/D1-v0", "lmpcil/D2-v0"]  # D1 was written, then D2 failed
    assert os.listdir(tmp_path) == []  # neither mexp/ nor a hidden partial directory


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"track": {"segments": []}}, "track's description, Track.to_dict"),
        ({"track": 3.5}, "track must be a Track"),
        ({"vehicle": {"vx": 13.9, "speed": 1.0}}, "vehicle: unknown vehicle parameters speed"),
        ({"vehicle": {"vx": "fast"}}, "vehicle: vehicle parameter 'vx' must be a number"),
        ({"vehicle": [13.9]}, "vehicle must be a VehicleParams, a dict"),
        ({"plant": {"name": "nonlinear", "options": {"substep": 10}}}, "unknown plant options"),
        ({"plant": {"name": "nonlinear", "options": {"saturate": "yes"}}}, "true or false"),
        ({"plant": {"name": "my-car"}}, "cannot build from a record"),
    ],
)
def test_environment_spec_arguments_that_are_not_as_documented_are_refused(kwargs, says):
    from lmpcil.envs import LaneKeepingEnv
    from lmpcil.errors import DataFormatError

    with pytest.raises((InvalidInputError, DataFormatError), match=re.escape(says)):
        LaneKeepingEnv(**kwargs)


@pytest.mark.parametrize("digits", [5, 18, 9.0, True, "17"])
def test_generate_refuses_digits_it_cannot_write(tmp_path, digits):
    with pytest.raises(InvalidInputError, match="digits must be a whole number from 6 to 17"):
        generate_demos(tmp_path / "d", datasets=("D1",), laps=1, plant="nonlinear",
                       progress=False, plots=False, digits=digits)  # fmt: skip
    assert os.listdir(tmp_path) == []


def test_the_spec_names_the_registered_environment():
    import gymnasium

    import lmpcil.envs  # noqa: F401 - registers it
    from lmpcil.human import minari_io

    registered = gymnasium.spec(minari_io.ENV_ID)
    assert registered.entry_point == minari_io.ENTRY_POINT


def _hostile(src: Path, dst: Path, edit) -> Path:
    import shutil

    shutil.copytree(src, dst)
    path = dst / "data" / "metadata.json"
    md = json.loads(path.read_text())
    edit(md)
    path.write_text(json.dumps(md))
    return dst


def _spec_with(md, **changes):
    spec = json.loads(md["env_spec"])
    spec.update(changes)
    md["env_spec"] = json.dumps(spec)


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        # no spaces stored: Minari would build the environment the spec names to find them
        (
            lambda md: [
                md.pop("observation_space"),
                md.pop("action_space"),
                _spec_with(md, entry_point="builtins:print"),
            ],
            "has no observation_space",
        ),
        (lambda md: _spec_with(md, entry_point="builtins:print"), "names the entry point"),
        (lambda md: _spec_with(md, entry_point="os:system"), "names the entry point"),
        (
            lambda md: _spec_with(
                md, additional_wrappers=[{"name": "x", "entry_point": "os:system", "kwargs": {}}]
            ),
            "adds wrappers",
        ),
        (lambda md: md.update(env_spec="{not json"), "'env_spec' is not JSON"),
    ],
    ids=["no-spaces", "print", "system", "wrappers", "not-json"],
)
def test_loading_a_dataset_never_runs_what_its_file_names(pacejka, tmp_path, capfd, edit, says):
    """A Minari dataset whose metadata lacks its spaces makes Minari build the environment its
    env_spec names, running the entry point the file gives: refused before Minari reads it,
    by load_minari and by the d3rlpy transitions alike."""
    ds = _hostile(pacejka / "out" / "lmpcil" / "D1-v0", tmp_path / "D1-v0", edit)
    with pytest.raises(Exception, match=re.escape(says)) as info:
        load_minari(ds)
    assert type(info.value).__name__ == "DataFormatError"
    out = capfd.readouterr()
    assert "HOSTILE" not in out.out and "lmpcil.envs" not in out.err
    if importlib.util.find_spec("d3rlpy") is not None:
        from lmpcil.learning.offline import transitions

        with pytest.raises(Exception, match=re.escape(says)):
            transitions(ds, [1])


def test_a_dataset_whose_environment_is_not_its_cars_is_refused(pacejka, tmp_path):
    ds = _hostile(
        pacejka / "out" / "lmpcil" / "D1-v0", tmp_path / "D1-v0",
        lambda md: _spec_with(md, kwargs={**json.loads(md["env_spec"])["kwargs"],
                                          "lane_width": 8.0}),
    )  # fmt: skip
    with pytest.raises(Exception, match="env_spec.*lane_width 8"):
        load_minari(ds)


def test_a_plant_record_brings_its_car():
    from lmpcil.envs import LaneKeepingEnv
    from lmpcil.vehicle import NonlinearPlant, VehicleParams

    car = VehicleParams(vx=12.0, delta_rate_max=0.3)
    record = json.loads(json.dumps(NonlinearPlant(car, load_track(), substeps=7).describe()))
    env = LaneKeepingEnv(plant=record, laps=0.5)
    assert env.vehicle.vx == 12.0 and env._plant.params.vx == 12.0 and env._plant.substeps == 7
    assert float(env.action_space.high[0]) == 0.3  # the recorded car's limit, not a default
    mb = LaneKeepingEnv(plant={"name": "commonroad", "speed_set_point_mps": 13.0}, laps=0.1)
    assert mb.vehicle.vx == 13.0
