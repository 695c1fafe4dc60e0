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


# ------------------------------------------------------------------ bad input (issue 32)
def _steps_to_the_end(env, action):
    for _ in range(env.max_steps + 1):
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            return term, trunc
    raise AssertionError("the episode did not end")


def test_stepping_past_truncation_with_a_short_demonstration_names_reset():
    """Was an IndexError: the step after `truncated=True` read past the demonstration."""
    from lmpcil.errors import InvalidInputError

    env = LaneKeepingEnv(demonstration=np.zeros(5))
    env.reset(seed=0)
    assert _steps_to_the_end(env, np.zeros(1)) == (False, True)
    for _ in range(2):  # every further step, not only the first
        with pytest.raises(
            InvalidInputError,
            match=r"truncated at step 4 \(the end of the "
            r"demonstration \(5 offsets\)\); call reset\(\)",
        ):
            env.step(np.zeros(1))
    env.reset(seed=0)  # a new episode steps again
    assert env.step(np.zeros(1))[4]["t"] == 1


def test_stepping_after_termination_raises_until_reset():
    """Was silent: rewards kept coming after `terminated=True`."""
    from lmpcil.errors import InvalidInputError

    env = LaneKeepingEnv(laps=1.0)
    env.reset(seed=0)
    assert _steps_to_the_end(env, env.action_space.high) == (True, False)
    with pytest.raises(
        InvalidInputError,
        match=r"terminated at step \d+ \(the car left the "
        r"road: \|d\| = .* > road_factor \* w = 13.5 m\); call reset\(\)",
    ):
        env.step(np.zeros(1))
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and not env.step(np.zeros(1))[2]


def test_a_refused_reset_leaves_the_environment_needing_a_reset():
    """Was silent: a failed `reset` left the old, terminated episode steppable."""
    from lmpcil.errors import InvalidInputError

    env = LaneKeepingEnv(laps=1.0)
    env.reset(seed=0)
    _steps_to_the_end(env, env.action_space.high)
    with pytest.raises(InvalidInputError, match=re.escape("options['x0'] must be 6 finite")):
        env.reset(options={"x0": [1.0, 2.0]})
    with pytest.raises(
        InvalidInputError,
        match=re.escape("the last reset() was refused; call reset() before step()"),
    ):
        env.step(np.zeros(1))
    # also in the middle of an episode that was still running
    env.reset(seed=0)
    env.step(np.zeros(1))
    with pytest.raises(InvalidInputError, match="seed must be None or an integer >= 0"):
        env.reset(seed=-1)
    with pytest.raises(InvalidInputError, match=re.escape("reset() was refused")):
        env.step(np.zeros(1))
    env.reset(seed=0)
    assert env.step(np.zeros(1))[4]["t"] == 1


def test_reset_options_and_seeds_are_checked():
    """Was silent: a typo key or a list as `options` was ignored, and an `x0` outside the
    observation space accepted; seeds other than Gymnasium's gave gymnasium's own error."""
    from lmpcil.errors import InvalidInputError, LmpcilError, UnknownOptionError

    env = LaneKeepingEnv(laps=0.05)
    with pytest.raises(
        UnknownOptionError,
        match=re.escape("reset options has unknown key(s) ['xo']; the accepted keys are ['x0']"),
    ):
        env.reset(options={"xo": [0.0] * 6})
    for options, words in [
        ([1], "reset options must be a dict (keys ['x0']) or None, got list [1]"),
        ("x0", "reset options must be a dict"),
        ({"x0": [0, 0, 0, 100.0, 0, 0]}, "outside the observation space: d = 100 not in"),
        ({"x0": [0, 0, 0, 0, 20.0, 0]}, "starts a car out of control: |th| = 20 > 1.571"),
        ({"x0": [25.0, 6.0, 0, 0, 0, 0]}, "out of control: |vy| = 25 > 20; |r| = 6 > 4"),
        ({"x0": [0, 0, 5000.0, 0, 0, 0]}, "station s = 5000 m must be in [0, 1200)"),
        ({"x0": [0, 0, -1.0, 0, 0, 0]}, "station s = -1 m must be in [0, 1200)"),
        ({"x0": [0, 0, 0, 0, 0, 1.2]}, "delta = 1.2 rad is beyond the car's steering limit"),
        ({"x0": np.zeros((1, 6))}, "got shape (1, 6)"),
        ({"x0": [0, 0, 0, np.nan, 0, 0]}, "must be 6 finite numbers"),
        ({"x0": ["0"] * 6}, "dtype <U1; strings, bools and complex numbers are refused"),
        ({"x0": [True] * 6}, "of dtype bool"),
        ({"x0": np.zeros(6) + 0j}, "of dtype complex128"),
        ({"x0": None}, "of dtype object"),
    ]:
        with pytest.raises(InvalidInputError, match=re.escape(words)):
            env.reset(options=options)
    for seed in [-1, 1.5, "3", True, np.bool_(False)]:
        with pytest.raises(InvalidInputError, match="seed must be None or an integer >= 0"):
            env.reset(seed=seed)
    for bad in ({"xo": 1}, [1], -1):  # all of the project's error type (also ValueError)
        with pytest.raises(LmpcilError):
            env.reset(**({"seed": bad} if bad == -1 else {"options": bad}))
    # accepted: no options, an empty dict, a valid x0; a numpy seed as the same int seed
    a, _ = env.reset(seed=np.int64(3), options={})
    b, _ = env.reset(seed=3)
    assert np.array_equal(a, b)
    obs, info = env.reset(options={"x0": (0.1, 0.0, 10.0, 1.0, 0.05, 0.01)})
    assert env.observation_space.contains(obs) and info["state"][3] == 1.0


def test_actions_must_be_real_numbers_of_the_action_space_shape():
    """Was silent: the actions "0.1", True and (after a TypeError) complex numbers were taken.
    Refused actions leave the episode as it was; every accepted form equals the float64
    `(1,)` array of the same (clipped) value."""
    from lmpcil.errors import InvalidInputError

    env = LaneKeepingEnv(laps=0.05)
    env.reset(seed=0)
    for action, words in [
        ("0.1", "dtype <U3; strings, bools and complex numbers are refused"),
        (b"0.1", "dtype |S3"),
        (["0.1"], "dtype <U3"),
        (True, "dtype bool"),
        (np.array([True]), "dtype bool"),
        (0.1 + 0j, "dtype complex128"),
        (np.array([0.1j]), "dtype complex128"),
        (None, "dtype object"),
        (object(), "dtype object"),
        ([0.1, "a"], "dtype <U32"),
        (np.array([[0.1]]), "got shape (1, 1)"),
        ([[0.1]], "got shape (1, 1)"),
        ((0.1, 0.2), "got shape (2,)"),
        (np.zeros(0), "got shape (0,)"),
        (np.array([np.nan]), "one finite steering rate"),
        (np.inf, "one finite steering rate"),
        ([[0.1], [0.2, 0.3]], "one steering rate [rad/s] of shape (1,)"),  # ragged
    ]:
        with pytest.raises(InvalidInputError, match=re.escape(words)):
            env.step(action)
    import torch

    hi = float(env.action_space.high[0])
    for action, value in [
        (0.1, 0.1),
        (np.float32(0.25), float(np.float32(0.25))),
        (np.array(0.1), 0.1),
        ([0.1], 0.1),
        ((0.1,), 0.1),
        (torch.tensor([0.1], dtype=torch.float64), 0.1),
        (np.array([0], dtype=np.int64), 0.0),
        (5, hi),  # clipped to the action space
        (-1e300, -hi),
    ]:
        ref = LaneKeepingEnv(laps=0.05)
        ref.reset(seed=0)
        env.reset(seed=0)
        got, want = env.step(action), ref.step(np.array([value], dtype=np.float64))
        assert np.array_equal(got[0], want[0]) and got[1] == want[1], action
        assert got[4]["t"] == 1  # the refused actions above did not step


def test_lane_width_road_factor_and_laps_are_checked_as_lap_checks_them():
    """Was silent: `lane_width=inf` (reward 1 forever, never terminating) and a lane narrower
    than the car, both refused by `lmpcil lap`; the same checks, the same messages."""
    from lmpcil.errors import InvalidInputError
    from lmpcil.problems.feasibility import CAR_WIDTH, check_lane_width
    from lmpcil.road import Segment, Track

    with pytest.raises(InvalidInputError) as lap_error:
        check_lane_width(1.0, CAR_WIDTH, name="lane_width")
    with pytest.raises(InvalidInputError) as env_error:
        LaneKeepingEnv(lane_width=1.0)
    assert str(env_error.value) == str(lap_error.value)
    assert "narrower than the car (1.674 m wide)" in str(env_error.value)
    for kw, words in [
        (dict(lane_width=float("inf")), "lane_width must be finite, got inf"),
        (dict(lane_width=float("nan")), "lane_width must be a number > 0, got nan"),
        (dict(lane_width="4.5"), "lane_width must be a number > 0, got '4.5'"),
        (dict(lane_width=True), "lane_width must be a number > 0, got True"),
        (dict(road_factor=float("inf")), "road_factor must be finite, got inf"),
        (dict(road_factor=-1.0), "road_factor must be a number > 0"),
        (dict(road_factor=20.0), "reaches the centre of the tightest bend of 'paper'"),
        (dict(lane_width=150.0), "Frenet"),  # check_track_feasible, as lmpcil lap
        (dict(random_start=True), "random_start must be in [0, lane_width / 2)"),
        (dict(random_start=float("nan")), "random_start must be in"),
        (dict(random_start=1.0, road_factor=0.2), "would start the car off the road"),
        (dict(laps=float("nan")), "laps must be a number in (0, 100]"),
        (dict(laps=True), "laps must be a number in (0, 100]"),
        (dict(lookahead=[0.0, float("nan")]), "lookahead must be a 1-D sequence of finite"),
        (dict(lookahead="abc"), "dtype <U3"),
        (dict(vehicle=[10.0]), "vehicle must be a VehicleParams, a dict of its fields or None"),
        (dict(plant=["nonlinear"]), "plant must be one of"),
    ]:
        with pytest.raises(InvalidInputError, match=re.escape(words)):
            LaneKeepingEnv(**kw)
    # a road whose own width is narrower than the car somewhere: check_track_width's message
    narrow = Track(
        (Segment("straight", 200.0),), closed=False, lane_width=([0.0, 200.0], [4.0, 1.2])
    )
    with pytest.raises(InvalidInputError, match=re.escape("the narrowest lane of")):
        LaneKeepingEnv(narrow)
    # an open road: laps is the fraction driven (was ignored), at most 1 (as lmpcil lap)
    road = Track((Segment("straight", 200.0),), closed=False)
    with pytest.raises(InvalidInputError, match=re.escape("laps must be at most 1, got 2")):
        LaneKeepingEnv(road, laps=2)
    assert LaneKeepingEnv(road, laps=0.5).max_steps == lap_steps(100.0, VehicleParams().vx)
    assert LaneKeepingEnv(road, lane_width=np.float64(4.5)).lane_width == 4.5


def test_a_demonstration_must_be_one_dimensional_offsets():
    """Was silent: a `(T, 6)` state array was flattened into 6T offsets."""
    from lmpcil.errors import InvalidInputError

    for demo, words in [
        (
            np.zeros((50, 6)),
            "got an array of shape (50, 6); for states (T, 6) pass their d column, states[:, 3]",
        ),
        ([[0.0, 1.0], [0.0, 1.0]], "got an array of shape (2, 2)"),
        (["0.1", "0.2"], "dtype <U3"),
        (np.array([True, False]), "dtype bool"),
        (np.zeros(4) + 0j, "dtype complex128"),
        (np.array([0.0, np.inf]), "at least 2 finite offsets"),
    ]:
        with pytest.raises(InvalidInputError, match=re.escape(words)):
            LaneKeepingEnv(demonstration=demo)
    states = np.zeros((50, 6))
    assert LaneKeepingEnv(demonstration=states[:, 3]).max_steps == 49


def test_a_failing_plant_is_a_solver_error_and_ends_the_episode():
    import torch

    from lmpcil.errors import InvalidInputError, SolverError

    env = LaneKeepingEnv(laps=0.05)
    env.reset(seed=0)
    env._plant.step = lambda xp, u: torch.full_like(xp, float("nan"))  # a plant gone NaN
    with pytest.raises(SolverError, match=r"nonlinear plant failed at step 1: non-finite state"):
        env.step(np.zeros(1))
    with pytest.raises(InvalidInputError, match=r"the last episode failed .*call reset\(\)"):
        env.step(np.zeros(1))


def test_check_env_passes_with_a_demonstration_and_on_a_road_with_its_own_width():
    from gymnasium.utils.env_checker import check_env

    from lmpcil.road import Segment, Track

    road = Track((Segment("straight", 30.0),), closed=False, lane_width=([0.0, 30.0], [6.0, 3.0]))
    for env in (
        LaneKeepingEnv(demonstration=np.linspace(0.0, 0.5, 12), random_start=0.5),
        LaneKeepingEnv(road, plant="commonroad", random_start=0.5),
    ):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env, skip_render_check=True)


def test_losing_control_terminates_inside_the_observation_space():
    """A car turned across the road (or spinning) ends the episode, so no observation leaves
    the observation space (before, a start spinning at 6 rad/s reached vy = -55 m/s, outside
    the space, in 7 steps without terminating)."""
    from lmpcil.envs import CONTROL_LIMITS
    from lmpcil.errors import InvalidInputError

    assert CONTROL_LIMITS == {"vy": 20.0, "r": 4.0, "th": pytest.approx(np.pi / 2)}
    for plant in ("nonlinear", "commonroad"):
        env = LaneKeepingEnv(plant=plant, lane_width=12.0)  # a wide road: 36 m each side
        env.reset(options={"x0": [0.0, 0.5, 5.0, 0.0, 1.5, 0.5]})
        for _ in range(20):
            obs, _, term, trunc, info = env.step(0.4)
            assert env.observation_space.contains(obs)
            if term or trunc:
                break
        assert term and abs(info["state"][4]) > np.pi / 2 and abs(info["state"][3]) < 36
        with pytest.raises(
            InvalidInputError,
            match=r"the car lost control: \|th\| = 1.\d+ > "
            r"1.571\); call reset\(\)",
        ):
            env.step(0.0)
