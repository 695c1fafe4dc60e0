"""The d3rlpy baselines (the ``baselines`` extra): transitions from the Minari export, training
and the observation policy (their rows in the reproduction's tables:
``tests/studies/test_offline_rows.py``)."""

from __future__ import annotations

import importlib.util
import os
import warnings

import numpy as np
import pytest
import torch

from lmpcil.errors import InvalidInputError, MissingDependencyError
from lmpcil.learning.offline import ObservationPolicy
from lmpcil.road import load_track

HAVE_D3RLPY = importlib.util.find_spec("d3rlpy") is not None
needs_d3rlpy = pytest.mark.skipif(not HAVE_D3RLPY, reason="the 'baselines' extra (d3rlpy)")


def test_d3rlpy_is_there_where_required():
    """``.ci/test_baselines.sh`` (CI) sets LMPCIL_REQUIRE_BASELINES=1: there the tests of this
    module must run, not skip."""
    if os.environ.get("LMPCIL_REQUIRE_BASELINES") == "1" and not HAVE_D3RLPY:
        pytest.fail("LMPCIL_REQUIRE_BASELINES=1 but d3rlpy is not importable")


def test_without_the_extra_the_extra_is_named():
    if HAVE_D3RLPY:
        pytest.skip("d3rlpy is installed")
    from lmpcil.learning.offline import train_offline

    with pytest.raises(MissingDependencyError, match=r"lmpcil\[baselines\]"):
        train_offline("d3rlpy_bc", None, 1e-3, 10, 0)


def test_the_observation_policy_sees_what_the_environment_observes():
    pytest.importorskip("gymnasium")
    from lmpcil.envs import LaneKeepingEnv

    env = LaneKeepingEnv(lane_width=4.5, random_start=1.0)
    obs, _ = env.reset(seed=4)
    seen = []
    policy = ObservationPolicy(lambda o: seen.append(o) or -o[:, 3] * 0.1, env.track, limit=0.05)
    x = torch.as_tensor(obs[:6]).reshape(1, 6)
    u = policy(torch.cat([x, x], dim=0))
    assert np.array_equal(seen[0][0], obs)  # the environment's observation, bit for bit
    assert u.shape == (2, 1) and u.dtype == torch.float64
    assert torch.all(u.abs() <= 0.05)  # clipped to the limit


def test_an_act_that_gives_the_wrong_number_of_rates_is_refused():
    policy = ObservationPolicy(lambda o: np.zeros(3), load_track())
    with pytest.raises(InvalidInputError, match="gave 3 steering rates for 2 states"):
        policy(torch.zeros(2, 6, dtype=torch.float64))
    policy = ObservationPolicy(lambda o: np.full(2, np.nan), load_track())
    with pytest.raises(InvalidInputError, match="non-finite"):
        policy(torch.zeros(2, 6, dtype=torch.float64))


@needs_d3rlpy
def test_transitions_training_and_a_policy_from_the_minari_export(tmp_path):
    from lmpcil.human import SHIPPED_DEMOS
    from lmpcil.human.minari_io import export_minari
    from lmpcil.learning.offline import offline_policy, train_offline, transitions

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_minari(SHIPPED_DEMOS / "D1", tmp_path / "m")
    data, limit = transitions(tmp_path / "m" / "lmpcil" / "D1-v0", [1, 2])
    assert limit == pytest.approx(0.4)
    assert data.size() == 2  # two episodes, one per lap
    ep = data.episodes[0]
    assert ep.observations.shape[1] == 13 and ep.actions.shape[1] == 1
    assert np.all(np.abs(data.episodes[1].actions) <= limit)
    with pytest.raises(InvalidInputError, match="holds laps"):
        transitions(tmp_path / "m" / "lmpcil" / "D1-v0", [11])
    cwd = sorted(os.listdir("."))
    algo = train_offline("d3rlpy_bc", data, 1e-3, 20, seed=0)
    assert sorted(os.listdir(".")) == cwd  # no log directory written
    policy = offline_policy(algo, load_track(), limit)
    x = torch.as_tensor(np.stack([ep.observations[0, :6], ep.observations[5, :6]]))
    u = policy(x.to(torch.float64))
    assert u.shape == (2, 1) and torch.all(u.abs() <= limit)
    again = offline_policy(train_offline("d3rlpy_bc", data, 1e-3, 20, seed=0),
                           load_track(), limit)  # fmt: skip
    assert torch.equal(again(x.to(torch.float64)), u)  # seeded: the same policy
    with pytest.raises(InvalidInputError, match="unknown offline method"):
        train_offline("cql", data, 1e-3, 20, seed=0)
