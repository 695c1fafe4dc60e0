"""The lane-keeping task as a Gymnasium environment (``lmpcil.envs``, the ``envs`` extra)."""

from __future__ import annotations

import re
import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from lmpcil.envs import ENV_ID, LaneKeepingEnv, as_env_policy, run_episode  # noqa: E402
from lmpcil.human import load_dataset  # noqa: E402
from lmpcil.learning import MPCPolicy, closed_loop, lap_steps  # noqa: E402
from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig  # noqa: E402
from lmpcil.road import load_track  # noqa: E402
from lmpcil.vehicle import NonlinearPlant, VehicleParams  # noqa: E402

THETA = {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0}  # lmpcil lap's MPC


def _mpc(track, lane_width=4.5):
    return MPCPolicy(QPMPC(track, VehicleParams(), LaneKeepingConfig(lane_width=lane_width)), THETA)


@pytest.mark.parametrize("plant", ["nonlinear", "commonroad"])
def test_check_env_passes_and_seeded_resets_repeat(plant):
    from gymnasium.utils.env_checker import check_env

    env = LaneKeepingEnv(plant=plant, laps=0.05, random_start=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a warning from the checker
        check_env(env, skip_render_check=True)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert env.observation_space.contains(a) and a.shape == (13,)
    obs, r, term, trunc, info = env.step(np.array([0.01]))
    assert env.observation_space.contains(obs) and not term and not trunc
    assert set(info) == {"state", "t", "a_y"}


def test_an_mpc_episode_is_the_closed_loop_of_lmpcil_lap():
    """The same policy on the shipped lap: the episode's states equal `closed_loop` (what
    `lmpcil lap` runs) on the Pacejka plant to 1e-9, step for step."""
    track = load_track()
    laps = 0.05
    env = LaneKeepingEnv(track, plant="nonlinear", laps=laps)
    ep = run_episode(env, _mpc(track))
    steps = lap_steps(track.length * laps, VehicleParams().vx)
    ref = closed_loop(NonlinearPlant(VehicleParams(), track), _mpc(track), np.zeros(6), steps)
    assert ep["truncated"] and not ep["terminated"] and len(ep["actions"]) == steps
    assert np.max(np.abs(ep["states"] - ref.x)) < 1e-9
    assert np.max(np.abs(ep["actions"] - ref.u)) < 1e-9
    assert np.all(ep["rewards"] > 0.9)  # stays near the centreline


def test_the_vectorized_env_equals_single_envs():
    kw = dict(laps=0.02, random_start=0.4)
    vec = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync", **kw)
    obs, _ = vec.reset(seed=11)
    actions = np.array([[0.02], [-0.01], [0.0]])
    vobs, vr, *_ = vec.step(actions)
    for i in range(3):  # gymnasium seeds sub-environment i with seed + i
        env = LaneKeepingEnv(**kw)
        o, _ = env.reset(seed=11 + i)
        assert np.array_equal(o, obs[i])
        o2, r2, *_ = env.step(actions[i])
        assert np.array_equal(o2, vobs[i]) and r2 == vr[i]
    vec.close()


def test_demonstration_reward_termination_and_truncation():
    ds = load_dataset(name="D1")
    lap = ds.laps[0]
    env = LaneKeepingEnv(plant="nonlinear", demonstration=lap, lane_width=ds.lane_width)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.array([0.0]))
    assert r == pytest.approx(-((info["state"][3] - lap.d[1]) ** 2), abs=1e-15)
    assert env.max_steps <= lap.n - 1
    # full steering left leaves the road: terminated, not truncated
    env = LaneKeepingEnv(plant="nonlinear", laps=1.0)
    env.reset(seed=0)
    for _ in range(env.max_steps):
        _, _, term, trunc, info = env.step(env.action_space.high)
        if term or trunc:
            break
    assert term and not trunc and abs(info["state"][3]) > 3 * 4.5
    # an episode ends at the end of its laps
    env = LaneKeepingEnv(plant="nonlinear", laps=0.01)
    env.reset(seed=0)
    for k in range(1, env.max_steps + 1):
        *_, term, trunc, _ = env.step(np.zeros(1))
        assert trunc == (k == env.max_steps) and not term


def test_bad_arguments_are_refused():
    from lmpcil.errors import InvalidInputError

    for kw, words in [
        (dict(plant="bicycle"), "plant must be one of"),
        (dict(lane_width=0), "lane_width must be a number > 0"),
        (dict(laps=0), "laps must be a number in (0, 100]"),
        (dict(random_start=3.0), "random_start must be in [0, lane_width / 2)"),
        (dict(demonstration=[1.0]), "at least 2 finite offsets"),
    ]:
        with pytest.raises(InvalidInputError, match=re.escape(words)):
            LaneKeepingEnv(**kw)
    env = LaneKeepingEnv()
    with pytest.raises(InvalidInputError, match="call reset"):
        env.step(np.zeros(1))
    env.reset()
    with pytest.raises(InvalidInputError, match="one finite steering rate"):
        env.step(np.array([np.nan]))


def test_an_mpc_policy_acts_on_observations():
    track = load_track()
    env = LaneKeepingEnv(track, laps=0.01)
    act = as_env_policy(_mpc(track))
    obs, _ = env.reset(seed=0, options={"x0": [0, 0, 0, 1.0, 0, 0]})
    a = act(obs)
    # steers back right, within the limit up to the QP's tolerance (the env clips to it)
    assert a.shape == (1,) and a[0] < 0 and abs(a[0]) <= env.action_space.high[0] + 1e-6


def test_without_gymnasium_the_extra_is_named():
    code = (
        "import sys; sys.modules['gymnasium'] = None\n"
        "try:\n    import lmpcil.envs\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert "pip install 'lmpcil[envs]'" in out.stdout, out.stderr[-2000:]


def test_a_road_with_its_own_width_sets_reward_and_termination():
    from lmpcil.road import Segment, Track

    road = Track(
        (Segment("straight", 200.0),),
        closed=False,
        lane_width=([0.0, 50.0, 200.0], [6.0, 3.0, 3.0]),
    )
    env = LaneKeepingEnv(road)
    assert env.follows_track and env.lane_width == 3.0
    assert env.width_at(0.0) == 6.0 and env.width_at(100.0) == 3.0
    env.reset(options={"x0": [0, 0, 0, 1.5, 0, 0]})
    _, r0, _, _, info = env.step(np.zeros(1))
    d, s = info["state"][3], info["state"][2]
    assert 1.0 < s < 2.0 and r0 == pytest.approx(1.0 - (2 * d / (6.0 - 3.0 * s / 50.0)) ** 2)
    # 10 m off the centreline: inside 3 x 6 m at the start, outside 3 x 3 m further on
    env.reset(options={"x0": [0, 0, 0.0, 10.0, 0, 0]})
    assert not env.step(np.zeros(1))[2]
    env.reset(options={"x0": [0, 0, 100.0, 10.0, 0, 0]})
    assert env.step(np.zeros(1))[2]
    # a number is the user's choice over the road's width
    fixed = LaneKeepingEnv(road, lane_width=4.0)
    assert not fixed.follows_track and fixed.width_at(0.0) == 4.0
