"""Property-based tests of the Gymnasium environment (issue 32): random reset seeds and
options and random action sequences, good and bad, on both plants, a closed lap, an open road
with its own width and a short demonstration.

Every call either succeeds, with the observation inside the observation space, a finite
reward and the step counter moving by one, or raises the project's error type
(:class:`~lmpcil.errors.LmpcilError`) and changes nothing (a refused action), or leaves the
environment needing a reset (a refused reset). An independent oracle decides which inputs
are valid: an accepted action must equal, bit for bit, the float64 ``(1,)`` array of its
clipped value stepped in a twin environment. After ``terminated`` or ``truncated`` every step
raises, naming ``reset()``, until the next reset.

``N_EPISODES`` examples run (up to 40 calls each), ``N_EPISODES_SLOW`` more in the ``slow``
test; ``test_the_generator_drew_every_case`` prints the tally of what they exercised.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("hypothesis", reason="the 'dev' extra provides hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from lmpcil.envs import LaneKeepingEnv  # noqa: E402
from lmpcil.errors import InvalidInputError, LmpcilError, SolverError  # noqa: E402
from lmpcil.road import Segment, Track  # noqa: E402

N_EPISODES, N_EPISODES_SLOW = 200, 800
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
TALLY: Counter[str] = Counter()

_ROAD = Track((Segment("straight", 40.0),), closed=False, lane_width=([0.0, 40.0], [6.0, 3.0]))
CONFIGS = {
    "lap": dict(laps=0.03),
    "lap-commonroad": dict(plant="commonroad", laps=0.03, random_start=1.0),
    "open-road": dict(track=_ROAD, random_start=0.5),
    "demonstration": dict(demonstration=np.linspace(0.0, 0.6, 9), random_start=0.3),
    "wide-lane": dict(laps=0.03, lane_width=12.0, road_factor=1.0),
}

# ------------------------------------------------------------------ inputs, good and bad
finite = st.floats(-2.0, 2.0, allow_nan=False)  # beyond the 0.4 rad/s limit too
good_actions = st.one_of(
    finite.map(lambda v: np.array([v])),
    finite,  # one Python float
    finite.map(lambda v: [v]),
    finite.map(lambda v: (v,)),
    finite.map(np.float32),
    finite.map(np.array),  # 0-d
    st.integers(-3, 3),
    st.integers(-3, 3).map(lambda v: np.array([v], dtype=np.int32)),
)
bad_actions = st.one_of(
    st.sampled_from(["0.1", b"0.1", ["0.1"], True, False, np.True_, None, {}, "nan"]),
    st.sampled_from([np.array([True]), [0.1, "a"], [[0.1], [0.2, 0.3]]]),
    st.complex_numbers(max_magnitude=2.0, allow_nan=False),
    finite.map(lambda v: np.array([v + 0j])),
    st.sampled_from([math.nan, math.inf, -math.inf]).map(lambda v: np.array([v])),
    st.sampled_from([math.nan, math.inf]),
    st.integers(0, 3).filter(lambda n: n != 1).map(np.zeros),  # shape (0,), (2,), (3,)
    finite.map(lambda v: np.array([[v]])),
    finite.map(lambda v: [v, v]),
)


def _mostly(good, bad, share: int = 4):
    """``good`` ``share`` times in ``share + 1``, else ``bad``."""
    return st.integers(0, share).flatmap(lambda k: bad if k == share else good)


mixed = st.lists(_mostly(good_actions, bad_actions, 2), min_size=1, max_size=30)
held = st.tuples(st.sampled_from([-1.0, 1.0]), st.floats(0.3, 5.0), st.integers(20, 40)).map(
    lambda t: [t[0] * t[1]] * t[2]  # steering held (clipped at 0.4 rad/s): off the road
)
actions = _mostly(mixed, held, 2)

near = st.tuples(
    st.floats(-0.5, 0.5),
    st.floats(-0.1, 0.1),
    st.floats(0.0, 30.0),
    st.floats(-2.0, 2.0),
    st.floats(-0.2, 0.2),
    st.floats(-0.1, 0.1),
)
edge = st.tuples(  # inside the control limits, up to them: the car may spin out
    st.floats(-20, 20),
    st.floats(-4, 4),
    st.floats(0.0, 30.0),
    st.floats(-15, 15),
    st.floats(-math.pi / 2, math.pi / 2),
    st.floats(-0.91, 0.91),
)
anywhere = st.tuples(
    st.floats(-60, 60),
    st.floats(-12, 12),
    st.floats(-5, 50),
    st.floats(-30, 30),
    st.floats(-14, 14),
    st.floats(-1.6, 1.6),
)
malformed = st.sampled_from(
    [
        [0.0] * 5,
        np.zeros((1, 6)),
        ["0"] * 6,
        [True] * 6,
        None,
        np.zeros(6) + 1j,
        [0.0, 0.0, 1.0, math.nan, 0.0, 0.0],
        "000000",
    ]
)
x0s = st.one_of(near.map(list), near.map(np.array), edge.map(list), anywhere.map(list), malformed)
good_options = st.one_of(st.none(), st.just({}), st.fixed_dictionaries({"x0": x0s}))
bad_options = st.one_of(
    st.dictionaries(st.sampled_from(["xo", "X0", "seed", "x0 ", 0]), st.just(0.0), min_size=1),
    st.sampled_from([[1], "x0", 3, ("x0",)]),
)
options = _mostly(good_options, bad_options)
seeds = _mostly(
    st.one_of(st.none(), st.integers(0, 2**31 - 1)),
    st.one_of(st.integers(-5, -1), st.sampled_from([np.int64(7), True, 1.5, "3"])),
)


# ------------------------------------------------------------------ the oracle
def _valid_action(a) -> float | None:
    """The clipped steering rate of an action the contract accepts, else None."""
    if isinstance(a, (bool, np.bool_, str, bytes, complex)) or a is None:
        return None
    if isinstance(a, (int, float, np.integer, np.floating)):
        v = float(a)
    elif isinstance(a, (list, tuple)):
        if len(a) != 1 or not isinstance(a[0], (int, float)) or isinstance(a[0], bool):
            return None
        v = float(a[0])
    elif isinstance(a, np.ndarray):
        if a.dtype.kind not in "iuf" or a.shape not in ((), (1,)):
            return None
        v = float(a.reshape(-1)[0])
    else:
        return None
    return min(max(v, -0.4), 0.4) if math.isfinite(v) else None


def _x0_verdict(env, x0) -> str:
    """``"valid"``, ``"invalid"`` or ``"either"`` (the random offset decides) for a start."""
    if isinstance(x0, np.ndarray):
        if x0.dtype.kind not in "iuf" or x0.shape != (6,):
            return "invalid"
        x = x0.astype(float)
    elif isinstance(x0, list) and len(x0) == 6:
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in x0):
            return "invalid"
        x = np.asarray(x0, dtype=float)
    else:
        return "invalid"
    if not np.all(np.isfinite(x)) or not 0 <= x[2] < env.track.length or abs(x[5]) > 0.91:
        return "invalid"
    if abs(x[0]) > 20 or abs(x[1]) > 4 or abs(x[4]) > math.pi / 2:  # CONTROL_LIMITS
        return "invalid"
    d, spread, d_max = abs(x[3]), env.random_start, env.observation_space.high[3]
    if d + spread <= d_max:
        return "valid"
    return "invalid" if d - spread > d_max else "either"


def _outside(env, obs) -> str:
    low, high = env.observation_space.low, env.observation_space.high
    bad = [(i, float(obs[i])) for i in range(obs.size) if not low[i] <= obs[i] <= high[i]]
    return f"(index, value) outside the observation space: {bad}"


def _valid_seed(seed) -> bool:
    if seed is None:
        return True
    return isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0


def _assert_needs_reset(env, tally_key: str) -> None:
    with pytest.raises(InvalidInputError, match=r"call reset\(\)"):
        env.step(np.zeros(1))
    TALLY[tally_key] += 1


def _run(config: str, seed, opts, acts) -> None:
    kw = dict(CONFIGS[config])
    env, twin = LaneKeepingEnv(**kw), LaneKeepingEnv(**kw)
    if config != "lap":  # an episode under way first: a refused reset must not leave it
        for e in (env, twin):  # ("lap" has no random start: its generator is never drawn)
            e.reset(seed=0)
            e.step(np.zeros(1))
    verdict = "valid" if _valid_seed(seed) else "invalid"
    if not (opts is None or (isinstance(opts, dict) and set(opts) <= {"x0"})):
        verdict = "invalid"
    elif verdict == "valid" and opts and "x0" in opts:
        verdict = _x0_verdict(env, opts["x0"])
    try:
        obs, info = env.reset(seed=seed, options=opts)
    except LmpcilError as exc:
        TALLY["reset refused"] += 1
        assert isinstance(exc, ValueError)  # InvalidInputError / UnknownOptionError
        assert verdict != "valid", f"a valid reset was refused: {exc}"
        _assert_needs_reset(env, "step after a refused reset raised")
        return
    assert verdict != "invalid", f"reset(seed={seed!r}, options={opts!r}) was accepted"
    assert env.observation_space.contains(obs), _outside(env, obs)
    TALLY["reset"] += 1
    twin_obs, _ = twin.reset(seed=seed, options=opts)
    assert np.array_equal(obs, twin_obs)
    t = 0
    for a in acts:
        value = _valid_action(a)
        try:
            obs, reward, terminated, truncated, info = env.step(a)
        except SolverError:  # the plant failed: allowed, and the episode is over
            TALLY["plant failed"] += 1
            _assert_needs_reset(env, "step after a plant failure raised")
            return
        except LmpcilError as exc:
            assert isinstance(exc, InvalidInputError), exc
            assert value is None, f"the valid action {a!r} was refused: {exc}"
            TALLY["action refused"] += 1
            continue
        assert value is not None, f"the action {a!r} was accepted"
        t += 1
        TALLY["step"] += 1
        want = twin.step(np.array([value], dtype=np.float64))
        assert np.array_equal(obs, want[0]) and reward == want[1], (a, value)
        assert (terminated, truncated) == want[2:4]
        assert env.observation_space.contains(obs), _outside(env, obs)
        assert isinstance(reward, float) and math.isfinite(reward)
        assert isinstance(terminated, bool) and isinstance(truncated, bool)
        assert not (terminated and truncated) and info["t"] == t
        if terminated or truncated:
            TALLY["terminated" if terminated else "truncated"] += 1
            _assert_needs_reset(env, "step after the end raised")
            obs, _ = env.reset(seed=seed, options=opts)  # and a reset starts it again
            assert env.observation_space.contains(obs)
            twin.reset(seed=seed, options=opts)
            t = 0


@settings(max_examples=N_EPISODES, **SETTINGS)
@given(st.sampled_from(sorted(CONFIGS)), seeds, options, actions)
def test_every_call_is_valid_or_a_clear_error(config, seed, opts, acts):
    _run(config, seed, opts, acts)


@pytest.mark.slow
@settings(max_examples=N_EPISODES_SLOW, **SETTINGS)
@given(st.sampled_from(sorted(CONFIGS)), seeds, options, actions)
def test_every_call_is_valid_or_a_clear_error_many(config, seed, opts, acts):
    _run(config, seed, opts, acts)


def test_the_generator_drew_every_case():
    """Run after the property test: it exercised refusals, steps and both endings."""
    if not TALLY:
        pytest.skip("the property test did not run in this session")
    print(f"environment property test, {N_EPISODES} examples: {dict(sorted(TALLY.items()))}")
    for key in ("reset", "reset refused", "step", "action refused", "terminated", "truncated"):
        assert TALLY[key] > 0, (key, TALLY)
