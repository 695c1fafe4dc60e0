"""Library calls leave the process as they found it (issue 33, point 6).

Every library function that runs with one torch thread does so through
:func:`lmpcil._io.one_thread`: inside, one thread; after it, normal or by an exception, the
caller's thread count and torch's global random state are back. Each function is called with
the caller at 3 threads and a seeded random state; a spy inside checks the one thread (and
disturbs the random state, as the training's ``torch.manual_seed`` does). ``run_lap`` and
``generate_demos`` run for real; the heavy inner work of the others is replaced by stubs.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch

from lmpcil._io import one_thread
from lmpcil.errors import InvalidInputError

CALLER_THREADS = 3
SRC = Path(__file__).resolve().parents[1] / "src" / "lmpcil"


@pytest.fixture
def caller():
    """The caller's process: 3 threads and a seeded global random state (its snapshot)."""
    before = torch.get_num_threads()
    torch.set_num_threads(CALLER_THREADS)
    torch.manual_seed(20261220)
    yield torch.get_rng_state()
    torch.set_num_threads(before)


def _left_as_found(rng: torch.Tensor) -> None:
    assert torch.get_num_threads() == CALLER_THREADS
    assert torch.equal(torch.get_rng_state(), rng), "the caller's random state was changed"


class _Spy:
    """Records the thread count each time it runs, and reseeds torch's global generator."""

    def __init__(self, result=None, error: Exception | None = None, wrap=None):
        self.threads: list[int] = []
        self.result, self.error, self.wrap = result, error, wrap

    def __call__(self, *args, **kwargs):
        self.threads.append(torch.get_num_threads())
        torch.manual_seed(99)
        torch.rand(3)
        if self.error is not None:
            raise self.error
        return self.wrap(*args, **kwargs) if self.wrap is not None else self.result


class _Anything(dict):
    """A mapping that answers every missing key with ``value`` (for stubbed results)."""

    def __init__(self, value=None):
        super().__init__()
        self.value = value

    def __missing__(self, key):
        return self.value() if callable(self.value) else self.value


# --------------------------------------------------------------------------------------------
# the helper
# --------------------------------------------------------------------------------------------
def test_one_thread_restores_threads_and_random_state(caller):
    with one_thread():
        assert torch.get_num_threads() == 1
        torch.manual_seed(7)
        torch.rand(5)
    _left_as_found(caller)
    with pytest.raises(ZeroDivisionError), one_thread():
        torch.manual_seed(8)
        assert torch.get_num_threads() == 1
        _ = 1 / 0
    _left_as_found(caller)
    with one_thread():  # nested: the inner block gives back the outer block's one thread
        with one_thread():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 1
    _left_as_found(caller)
    expected = torch.rand(4)  # what the caller draws next, with or without a block between
    torch.set_rng_state(caller)
    with one_thread():
        torch.rand(100)
    assert torch.equal(torch.rand(4), expected)


def test_one_thread_as_a_decorator(caller):
    @one_thread()
    def threads(fail: bool = False) -> int:
        """Doc kept."""
        torch.manual_seed(3)
        if fail:
            raise ValueError("inside")
        return torch.get_num_threads()

    assert threads.__name__ == "threads" and threads.__doc__ == "Doc kept."
    assert threads() == 1 and threads() == 1  # usable again and again
    _left_as_found(caller)
    with pytest.raises(ValueError, match="inside"):
        threads(fail=True)
    _left_as_found(caller)


def test_only_the_command_line_and_the_helper_set_the_thread_count():
    """A library function that sets the thread count by hand is not restored on exit."""
    callers = []
    for path in SRC.rglob("*.py"):
        rel, text = path.relative_to(SRC).as_posix(), path.read_text()
        if "set_num_threads" not in text and "set_default_dtype" not in text:
            continue
        for node in ast.walk(ast.parse(text)):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in ("set_num_threads", "set_default_dtype")
            ):
                callers.append(f"{rel}:{node.lineno} {node.func.attr}")
    allowed = {"cli.py", "_io.py", "studies/bench/layers.py"}  # layers.py: a dtype context
    assert sorted(c for c in callers if c.split(":")[0] not in allowed) == []
    assert any(c.startswith("_io.py:") for c in callers)


# --------------------------------------------------------------------------------------------
# the library functions
# --------------------------------------------------------------------------------------------
def test_run_lap(caller, tmp_path, monkeypatch):
    import lmpcil.studies.lap as lap

    spy = _Spy(wrap=lap.closed_loop)
    monkeypatch.setattr(lap, "closed_loop", spy)
    res = lap.run_lap(tmp_path / "lap", laps=0.01, controllers=("baseline",), progress=False)
    assert spy.threads == [1] and res["controllers"]["baseline"]["whole_car_violations"] == 0
    assert (tmp_path / "lap" / "metrics.json").is_file()
    _left_as_found(caller)
    with pytest.raises(InvalidInputError, match="unknown controller"):
        lap.run_lap(tmp_path / "lap2", laps=0.01, controllers=("nope",), progress=False)
    _left_as_found(caller)
    spy = _Spy(error=RuntimeError("the plant broke"))
    monkeypatch.setattr(lap, "closed_loop", spy)
    with pytest.raises(RuntimeError, match="the plant broke"):
        lap.run_lap(tmp_path / "lap3", laps=0.01, controllers=("baseline",), progress=False)
    assert spy.threads == [1] and not (tmp_path / "lap3").exists()
    _left_as_found(caller)


def test_generate_demos(caller, tmp_path, monkeypatch):
    import lmpcil.human.generate as generate

    kw = dict(datasets=("D1",), laps=1, max_steps=5, plant="nonlinear", plots=False)
    spy = _Spy(wrap=generate._generate_one)
    monkeypatch.setattr(generate, "_generate_one", spy)
    paths = generate.generate_demos(tmp_path / "demos", progress=False, **kw)
    assert spy.threads == [1] and paths and all(Path(p).exists() for p in paths)
    _left_as_found(caller)
    spy = _Spy(error=RuntimeError("the driver fell asleep"))
    monkeypatch.setattr(generate, "_generate_one", spy)
    with pytest.raises(RuntimeError, match="fell asleep"):
        generate.generate_demos(tmp_path / "other", progress=False, **kw)
    assert spy.threads == [1]
    _left_as_found(caller)


def test_executor_in_process(caller):
    from lmpcil.studies.parallel import Executor

    spy = _Spy(result=5)
    with Executor(1) as ex:
        assert ex.map([(spy, (), {}), (spy, (), {})]) == [5, 5]
    assert spy.threads == [1, 1]
    _left_as_found(caller)
    spy = _Spy(error=ValueError("a task failed"))
    with Executor(1) as ex, pytest.raises(ValueError, match="a task failed"):
        ex.map([(spy, (), {})])
    assert spy.threads == [1]
    _left_as_found(caller)


def _sweep_config(tmp_path: Path) -> dict:
    from lmpcil.studies.sweep import load_config

    path = tmp_path / "sweep.toml"
    path.write_text(
        '[sweep]\nexperiment = "d1-static"\nquick = true\nval_laps = "9"\ntest_laps = "10"\n'
        'metric = "imitation_sq"\n\n[settings]\nepochs = 1\n\n[grid]\nlr = [0.1]\n'
    )
    return load_config(path)


def test_run_point(caller, tmp_path, monkeypatch):
    import lmpcil.studies.training as training
    from lmpcil.studies.sweep import grid_points, run_point

    config = _sweep_config(tmp_path)
    spy = _Spy(error=RuntimeError("training stubbed out"))
    monkeypatch.setattr(training, "train_experiment", spy)
    row = run_point(config, grid_points(config)[0], tmp_path / "runs")  # a failed point: a row
    assert spy.threads == [1] and row["status"].startswith("failed: RuntimeError")
    _left_as_found(caller)
    with pytest.raises(KeyError, match="sweep"):  # a config without its [sweep] table
        run_point({}, grid_points(config)[0], tmp_path / "runs")
    _left_as_found(caller)


def test_run_comparison(caller, tmp_path, monkeypatch):
    """The study's parts are stubbed (a real tiny comparison takes half a minute)."""
    import lmpcil.plots as plots
    import lmpcil.problems.lane_keeping as lane_keeping
    import lmpcil.studies.compare as compare

    spy = _Spy(result={})
    monkeypatch.setattr(compare, "_layers", spy)
    x0, theta = torch.zeros(1, 6, dtype=torch.float64), torch.zeros(1, 4, dtype=torch.float64)
    monkeypatch.setattr(compare, "open_loop_states", lambda *a: (x0, theta, ["centre"]))
    monkeypatch.setattr(compare, "run_open_loop", lambda *a: ({}, {}, {}))
    monkeypatch.setattr(compare, "plot_open_loop", lambda *a: None)
    monkeypatch.setattr(compare, "run_closed_loop", lambda *a: ({}, {}))
    monkeypatch.setattr(plots, "plot_lap", lambda *a, **k: None)
    monkeypatch.setattr(plots, "save_figure", lambda *a: None)
    monkeypatch.setattr(compare, "run_learning", lambda *a: {})
    monkeypatch.setattr(lane_keeping, "LaneKeepingNLP", lambda *a, **k: None)
    monkeypatch.setattr(compare, "run_timing", lambda *a: {})
    monkeypatch.setattr(compare, "run_second_instance", lambda *a: {})
    monkeypatch.setattr(compare, "report_markdown", lambda res: "stub\n")
    res = compare.run_comparison(
        tmp_path / "compare", settings=compare.CompareSettings.tiny(), progress=False
    )
    assert spy.threads == [1] and res["closed_loop_steps"] == 15
    assert (tmp_path / "compare" / "results.json").is_file()
    _left_as_found(caller)
    spy = _Spy(error=RuntimeError("no layers today"))
    monkeypatch.setattr(compare, "_layers", spy)
    with pytest.raises(RuntimeError, match="no layers today"):
        compare.run_comparison(
            tmp_path / "again", settings=compare.CompareSettings.tiny(), progress=False
        )
    assert spy.threads == [1]
    _left_as_found(caller)


def test_run_benchmark(caller, tmp_path, monkeypatch):
    """The measurements are stubbed (a real tiny bench takes half a minute)."""
    import lmpcil.studies.bench.run as run

    spy = _Spy(result=_Anything(0.0))
    monkeypatch.setattr(run, "closed_loop_step_times", spy)
    for name in ("plant_step_times", "kinematic_car_times", "sparse_vs_condensed"):
        monkeypatch.setattr(run, name, lambda *a, **k: _Anything(0.0))
    for name in (
        "declared_step_times",
        "declared_fwd_bwd_times",
        "whole_map_rows",
        "training_step_times",
    ):
        monkeypatch.setattr(run, name, lambda *a, **k: [])
    kw = dict(batches=(2,), horizons=(), repeats=1, backends=("kkt",), progress=False)
    rows = run.run_benchmark(tmp_path / "bench.json", **kw)
    assert spy.threads == [1] and {r["torch_threads"] for r in rows} == {1}
    meta = (tmp_path / "bench.json.meta.json").read_text()
    assert f'"restored_torch_threads": {CALLER_THREADS}' in meta
    _left_as_found(caller)
    spy = _Spy(error=RuntimeError("the clock stopped"))
    monkeypatch.setattr(run, "closed_loop_step_times", spy)
    with pytest.raises(RuntimeError, match="the clock stopped"):
        run.run_benchmark(tmp_path / "again.json", **kw)
    assert spy.threads == [1] and not (tmp_path / "again.json").exists()
    _left_as_found(caller)


def test_reproduce(caller, tmp_path, monkeypatch):
    """The tasks, figures and report are stubbed (a real quick reproduction takes minutes)."""
    import lmpcil.studies.reproduction as reproduction

    shared = {"lrs": {}, "states": _Anything(None)}
    per_seed = [_Anything(dict)]  # every table of a seed: empty
    spy = _Spy(result=(shared, per_seed))
    monkeypatch.setattr(reproduction, "_run_all", spy)
    monkeypatch.setattr(reproduction, "_policy_from", lambda *a: None)
    monkeypatch.setattr(reproduction, "_reproduce_figures", lambda *a: None)
    monkeypatch.setattr(reproduction, "verdicts", lambda results: [])
    monkeypatch.setattr(reproduction, "report_markdown", lambda results: "stub\n")
    kw = dict(
        quick=True,
        progress=False,
        seeds=1,
        conditions=(),
        likeness=False,
        transfer=False,
        offline=False,
    )  # the d3rlpy rows (when installed) would need real tables
    res = reproduction.reproduce(tmp_path / "repro", **kw)
    assert spy.threads == [1] and res["seeds"] == [res["settings"]["seed"]]
    assert (tmp_path / "repro" / "results.json").is_file()
    _left_as_found(caller)
    with pytest.raises(InvalidInputError, match="seeds"):
        reproduction.reproduce(tmp_path / "bad", quick=True, progress=False, seeds=0)
    _left_as_found(caller)
    spy = _Spy(error=RuntimeError("a task died"))
    monkeypatch.setattr(reproduction, "_run_all", spy)
    with pytest.raises(RuntimeError, match="a task died"):
        reproduction.reproduce(tmp_path / "again", **kw)
    assert spy.threads == [1] and not (tmp_path / "again").exists()
    _left_as_found(caller)
