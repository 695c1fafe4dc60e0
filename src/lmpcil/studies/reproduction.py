"""The reproduction of the paper's experiments (``lmpcil reproduce``): Table 1 (D1 static costs on
four lap pairs), Table 2 (the baselines BC, BC + BCO and BCO against MPC-BCO and the human),
the D2 study, the start-transient study, over seeds, on both plants, as tasks of one executor.
"""

from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .._io import check_target, one_thread, output_dir, save_torch, write_json, write_text
from ..errors import InvalidInputError
from ..mpc import WarmStart
from ..paper import DT
from ..vehicle import NonlinearPlant, VehicleParams, make_plant
from ..vehicle.plant import describe_record
from .evaluation import (
    _human_ay,
    _mean,
    _sample_windows,
    closed_loop_eval,
    evaluate,
    lap_trajectories,
)
from .experiments import bc_sources, repro_runs, sl_starts, static_sources
from .report import _NAMES, _display_path, report_markdown
from .runs import plot_loss
from .settings import (
    D1_POLICIES,
    D2_POLICIES,
    METRIC_KEYS,
    TRAIN_PAIRS,
    ExperimentSettings,
    select_laps,
)
from .training import LR_FACTORS, SL_TARGET, make_policy, supervised_pretrain, train_experiment
from .verdicts import (  # noqa: F401 - their names, here as before
    VERDICT_METRICS,
    _aggregate,
    _compare,
    _mean_sd,
    significant_differences,
    verdicts,
)

# ------------------------------------------------------------------------------ reproduce
#: Laps of :func:`reproduce`: training pairs, the validation lap (epoch selection and the
#: learning-rate searches) and the test lap (every reported table).
VAL_LAPS, TEST_LAPS = [9], [10]


#: The trained policies of :func:`reproduce`: ``key -> (experiment, dataset)``, one per
#: experiment of the registry :data:`lmpcil.studies.experiments.EXPERIMENTS`, in its order.
REPRO_RUNS = repro_runs()
#: The plants every policy of :func:`reproduce` is evaluated on: the demonstrator's car (its
#: batched integration) and the Pacejka plant.
EVAL_PLANTS = ("commonroad", "nonlinear")
#: The runs that start from a supervised (SL) pretraining, and the key of that start.
SL_STARTS = sl_starts()  # derived from the registry
_SL_RUN = {v: k for k, v in SL_STARTS.items()}  # SL start key -> its run key
#: The BC + BCO runs and the BC run whose chosen rate their BC start takes (D1's, D2's).
BC_SOURCES = bc_sources()
#: The runs whose static weights learn at another run's chosen rate, and that run (D1's
#: context controller at D1's static MPC-BCO's rate).
STATIC_SOURCES = static_sources()


@dataclass(frozen=True)
class _Source:
    """Where the tasks of :func:`reproduce` read their data: the root with ``D1/`` and
    ``D2/``, and the track file (None: the shipped track)."""

    root: str
    track: str | None = None


def _stamp(path: Path) -> tuple:
    """``(name, size, mtime)`` of the file ``path``, or of every file directly in the
    directory ``path``: what a load reads, so that a cached load is taken only while the files
    it came from are unchanged."""
    files = sorted(f for f in path.iterdir() if f.is_file()) if path.is_dir() else [path]
    return tuple((f.name, st.st_size, st.st_mtime_ns) for f in files for st in [f.stat()])


@functools.lru_cache(maxsize=8)
def _load_cached(root: str, track: str | None, name: str, _stamps: tuple):
    from ..human import load_dataset
    from ..road import load_track

    return load_track(track), load_dataset(Path(root) / name)


def _load(root: _Source, name: str):
    """The track and the dataset ``name`` of ``root``, read once per process while their files
    are unchanged (a task reads them again otherwise: 118 loads of a quick reproduction, 15 ms
    of validation per lap each). Nothing of the pair is modified by the tasks."""
    data = Path(root.root) / name
    stamps = (_stamp(data), _stamp(Path(root.track)) if root.track is not None else ())
    return _load_cached(root.root, root.track, name, stamps)


def _policy_from(kind: str, state: dict, track, dataset, seed: int, vehicle=None):
    """The policy of experiment ``kind`` with weights ``state``; an MPC policy's model of
    ``vehicle`` (default ``VehicleParams()``, the main tables')."""
    policy = make_policy(kind, track, dataset.lane_width, vehicle or VehicleParams(), seed)
    policy.load_state_dict(state)
    return policy


def _train_task(
    key: str,
    root: _Source,
    pair: list[int],
    settings: ExperimentSettings,
    lr: float,
    bc_lr: float | None = None,
    init_state: dict | None = None,
    mpc_model: VehicleParams | None = None,
    static_lr: float | None = None,
) -> dict:
    """One training run of :func:`reproduce` (a task: plain data in, plain data out); an MPC
    policy's model of ``mpc_model`` (default ``VehicleParams()``); ``static_lr``: its static
    weights' own rate (:func:`~lmpcil.studies.training.train_experiment`)."""
    kind, name = REPRO_RUNS[key]
    track, ds = _load(root, name)
    seed = settings.seed
    policy = (
        None if init_state is None else _policy_from(kind, init_state, track, ds, seed, mpc_model)
    )
    res = train_experiment(
        kind,
        ds,
        pair,
        VAL_LAPS,
        settings,
        track,
        progress=False,
        policy=policy,
        pretrain=init_state is None,
        lr=lr,
        bc_lr=bc_lr,
        mpc_model=mpc_model,
        static_lr=static_lr,
    )
    h = res["history"]
    return {
        "key": key,
        "lr": res["lr"],
        "static_lr": res.get("static_lr"),
        "val_loss": res["val_loss"],
        "learned": res["learned"],
        "seconds_per_step": res["seconds_per_step"],
        "bc": res.get("bc"),
        "history": {"val_loss": h.val_loss, "train_loss": h.train_loss, "best_epoch": h.best_epoch},
        "state": {k: v.detach().clone() for k, v in res["policy"].state_dict().items()},
    }


def _eval_task(
    kind: str, name: str, root: _Source, state: dict, settings: ExperimentSettings, plant: str
) -> tuple[dict, dict]:
    """:func:`evaluate` of a saved policy on the test lap (a task)."""
    track, ds = _load(root, name)
    return evaluate(
        _policy_from(kind, state, track, ds, settings.seed),
        ds,
        TEST_LAPS,
        settings,
        track,
        plant=plant,
    )


def _transfer_task(
    kind: str,
    name: str,
    root: _Source,
    state: dict,
    settings: ExperimentSettings,
    car: str,
    model: VehicleParams | None,
) -> tuple[dict, dict]:
    """:func:`evaluate` of a policy trained on car A (``root``'s data) on ``car`` (the plant
    its demonstrations' ``meta.json`` names) against the same driver's demonstrations on that
    car (test lap), the MPC's model of ``model`` (a task; :mod:`lmpcil.studies.transfer`)."""
    from .transfer import SOURCE_CAR, car_root

    track, ds_a = _load(root, name)
    policy = _policy_from(kind, state, track, ds_a, settings.seed, model)
    if car == SOURCE_CAR:
        return evaluate(policy, ds_a, TEST_LAPS, settings, track, plant="auto")
    _, ds_b = _load(_Source(str(car_root(car)), root.track), name)
    return evaluate(policy, ds_b, TEST_LAPS, settings, track, plant="auto")


def _transient_task(root: _Source, state: dict, settings: ExperimentSettings) -> dict:
    track, ds = _load(root, "D1")
    return transient_study(
        _policy_from("d1-static", state, track, ds, settings.seed), ds, TEST_LAPS, settings, track
    )


#: The policies of the generalization table and the human-likeness test: ``key -> (run key
#: or SL start of :data:`REPRO_RUNS`)``; the D2 ones are prefixed ``d2_``.
GEN_POLICIES = {
    "bc": "bc",
    "bc_bco": "bc_bco",
    "bco": "bco",
    "mpc_bco": "mpc_bco",
    "mpc_bco_context": "mpc_bco_context",
    "d2_sl": "sl",
    "d2_mpc_bco": "d2_mpc_bco",
    "d2_bc": "d2_bc",
    "d2_bc_bco": "d2_bc_bco",
}
#: The MPC policies of the generalization table again with soft lane rows (L1 + quadratic
#: slack): what the soft mode does where the hard one became infeasible.
GEN_SOFT = {
    "mpc_bco_soft": "mpc_bco",
    "mpc_bco_context_soft": "mpc_bco_context",
    "d2_sl_soft": "sl",
    "d2_mpc_bco_soft": "d2_mpc_bco",
}
#: Windows per condition and policy in the generalization table (random 10 s windows, seeded).
GEN_WINDOWS = 8
#: The laps of the human-likeness test (held out of the training pair 1-2), and the two
#: disjoint halves of its human-vs-human reference.
LIKENESS_LAPS = [3, 4, 5, 6, 7, 8, 9, 10]
LIKENESS_HALVES = ([3, 5, 7, 9], [4, 6, 8, 10])


def _gen_task(
    kind: str,
    name: str,
    root: _Source,
    state: dict,
    settings: ExperimentSettings,
    cond: str,
    soft: bool = False,
) -> tuple[dict, dict]:
    """:func:`evaluate_condition` of a saved policy (a task)."""
    from .conditions import evaluate_condition

    track, ds = _load(root, name)
    policy = _policy_from(kind, state, track, ds, settings.seed)
    return evaluate_condition(
        policy, kind, cond, ds, track, settings, laps=TEST_LAPS, windows=GEN_WINDOWS, soft=soft
    )


def _ladder_task(
    kind: str,
    name: str,
    root: _Source,
    state: dict,
    settings: ExperimentSettings,
    stress: str,
    soft: bool = False,
) -> dict:
    """:func:`~lmpcil.studies.ladders.evaluate_ladder` of a saved policy (a task)."""
    from .ladders import evaluate_ladder

    track, ds = _load(root, name)
    policy = _policy_from(kind, state, track, ds, settings.seed)
    return evaluate_ladder(
        policy, kind, stress, ds, track, settings, laps=TEST_LAPS, windows=GEN_WINDOWS, soft=soft
    )


def _likeness_task(
    kind: str | None, name: str, root: _Source, state: dict | None, settings: ExperimentSettings
) -> dict:
    """:func:`human_likeness` of a saved policy, or (``kind`` None) the human-vs-human
    reference (a task)."""
    from .likeness import human_likeness, human_vs_human

    track, ds = _load(root, name)
    if kind is None or state is None:
        return human_vs_human(ds, track, *LIKENESS_HALVES, seed=settings.seed)
    policy = _policy_from(kind, state, track, ds, settings.seed)
    return human_likeness(policy, kind, ds, track, LIKENESS_LAPS, seed=settings.seed)


def _policy_source(key: str, runs: dict, sl: dict) -> tuple[str, str, dict]:
    """``(kind, dataset, state)`` of a trained run key or an SL start key of one seed."""
    if key in REPRO_RUNS:
        kind, name = REPRO_RUNS[key]
        return kind, name, runs[key]["state"]
    run_key = _SL_RUN[key]
    kind, name = REPRO_RUNS[run_key]
    return kind, name, sl[run_key][0]


def _sl_start(root: _Source, settings: ExperimentSettings, key: str) -> tuple[dict, list[float]]:
    """The supervised starting point of run ``key`` (state dict, loss history)."""
    kind, name = REPRO_RUNS[key]
    track, ds = _load(root, name)
    policy = make_policy(kind, track, ds.lane_width, VehicleParams(), settings.seed)
    loss = supervised_pretrain(
        policy.head, select_laps(ds, TRAIN_PAIRS[0]), settings, track, SL_TARGET[kind]
    )
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}, loss


def _run_all(
    root: _Source,
    settings: ExperimentSettings,
    seeds: list[int],
    lr_factors,
    ex,
    progress: bool,
    conditions: tuple[str, ...] = (),
    likeness: bool = True,
    models: dict | None = None,
    ladders: tuple[str, ...] = (),
) -> tuple[dict, list[dict]]:
    """Every training and evaluation of :func:`reproduce`, as independent tasks on ``ex``.

    Phases: (1) the learning-rate searches of the first seed (every key x factor); (2) BC + BCO
    (it starts from the chosen BC) and Table 1's other lap pairs; (3) every run of the other
    seeds with the chosen rates, and (``models``: :func:`~lmpcil.studies.transfer.transfer_models`)
    the transfer section's runs with car A's known model; (4) every evaluation, the transient
    study, the generalization table (``conditions``), the human-likeness test and the transfer
    section.
    """
    tasks = _Tasks(root, settings, seeds, ex, progress)
    first = seeds[0]
    runs: dict[int, dict] = {s: {} for s in seeds}
    table1: dict[int, dict] = {s: {} for s in seeds}
    runs[first], lrs, table1[first] = _search_rates(tasks, settings, first, lr_factors)
    # the first seed's evaluations run beside the other seeds' training (one batch of tasks)
    first_evals = _evaluation_calls(tasks, [first], runs, conditions, likeness, ladders)
    evals = _train_other_seeds(tasks, seeds, lrs, runs, table1, models, first_evals)
    for s in seeds:
        table1[s]["1-2"] = runs[s]["mpc_bco"]
    calls, where = _evaluation_calls(tasks, seeds[1:], runs, conditions, likeness, ladders)
    if models is not None:  # the transfer section's evaluations in the same batch of tasks
        more, there = _transfer_calls(tasks, seeds, runs, models)
        calls, where = calls + more, where + there
    evals.update(zip(where, tasks.run(calls), strict=True))
    tasks.close()
    sl = tasks.sl
    per_seed = [
        _seed_results(s, runs[s], table1[s], sl[s], evals, conditions, likeness, ladders)
        for s in seeds
    ]
    for r in per_seed:
        r["transfer"] = _seed_transfer(r["seed"], evals) if models is not None else {}
    states = {k: runs[first][k]["state"] for k in REPRO_RUNS}
    for run_key, sl_key in SL_STARTS.items():
        states[sl_key] = sl[first][run_key][0]
    return {"lrs": lrs, "states": states}, per_seed


#: The order :meth:`_Tasks.run` submits tasks in: the longest kinds first.
_TASK_ORDER = {
    _train_task: 0,
    _ladder_task: 1,
    _transfer_task: 2,
    _gen_task: 3,
    _eval_task: 4,
    _likeness_task: 5,
    _transient_task: 6,
}


class _Tasks:
    """The executor of :func:`_run_all` with its progress bar, and each seed's settings and
    supervised starts (computed here, in this process)."""

    def __init__(self, root: _Source, settings: ExperimentSettings, seeds, ex, progress: bool):
        self.root, self.ex, self.bar = root, ex, None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(desc=f"reproduce [{ex.backend}]", unit="task", total=0)
        self.sts = {s: replace(settings, seed=s) for s in seeds}
        self.sl = {s: {k: _sl_start(root, self.sts[s], k) for k in SL_STARTS} for s in seeds}

    def run(self, calls):
        """The results of ``calls`` on the executor, in order (the progress bar counts them).

        The calls are submitted longest kind first (:data:`_TASK_ORDER`: trainings, then the
        ladders, ...), so that the workers are not left waiting on one long task at the end;
        the results come back in the order of ``calls``."""
        bar = self.bar
        if bar is not None:
            bar.total += len(calls)
            bar.refresh()
        order = sorted(range(len(calls)), key=lambda i: _TASK_ORDER.get(calls[i][0], 9))
        done = self.ex.map(
            [calls[i] for i in order],
            on_result=(lambda i, r: bar.update(1)) if bar is not None else None,
        )
        out: list = [None] * len(calls)
        for j, i in enumerate(order):
            out[i] = done[j]
        return out

    def train(self, key, s, lr, p=TRAIN_PAIRS[0], **kw):
        """The task training run ``key`` of seed ``s`` at rate ``lr`` on lap pair ``p``."""
        if key in SL_STARTS:
            kw["init_state"] = self.sl[s][key][0]
        return (_train_task, (key, self.root, p, self.sts[s], lr), kw)

    def close(self) -> None:
        """Closes the progress bar."""
        if self.bar is not None:
            self.bar.close()


def _search_rates(tasks: _Tasks, settings: ExperimentSettings, first: int, lr_factors):
    """Phases 1 and 2 on the first seed: the learning-rate searches (every key x factor), then
    BC + BCO (from BC's chosen rate) and Table 1's other lap pairs: ``(runs, lrs, table1)``."""
    runs: dict = {}
    lrs: dict = {}

    def choose(key, results):
        best = min(results, key=lambda r: r["val_loss"])  # first minimum, in factor order
        lrs[key] = {
            "lr": best["lr"],
            "search": [{"lr": r["lr"], "val_loss": r["val_loss"]} for r in results],
        }
        if best.get("static_lr") is not None:  # its static weights' own rate
            lrs[key]["static_lr"] = best["static_lr"]
        runs[key] = best

    # BC + BCO starts from BC's choice, the context controller's static weights learn at
    # D1's static choice: both are searched once those are chosen
    later = {**BC_SOURCES, **STATIC_SOURCES}
    keys = tuple(k for k in REPRO_RUNS if k not in later)
    base = {k: settings.base_lr(REPRO_RUNS[k][0]) for k in REPRO_RUNS}
    res = tasks.run([tasks.train(k, first, base[k] * f) for k in keys for f in lr_factors])
    for j, k in enumerate(keys):
        choose(k, res[j * len(lr_factors) : (j + 1) * len(lr_factors)])
    calls = [
        tasks.train(k, first, base[k] * f, **_later_rates(k, lrs))
        for k in later
        for f in lr_factors
    ]
    calls += [tasks.train("mpc_bco", first, lrs["mpc_bco"]["lr"], p=p) for p in TRAIN_PAIRS[1:]]
    res = tasks.run(calls)
    for j, k in enumerate(later):
        choose(k, res[j * len(lr_factors) : (j + 1) * len(lr_factors)])
    n = len(later) * len(lr_factors)
    table1 = dict(zip((f"{p[0]}-{p[1]}" for p in TRAIN_PAIRS[1:]), res[n:], strict=True))
    return runs, lrs, table1


def _later_rates(key: str, lrs: dict) -> dict:
    """The rates run ``key`` takes from other runs' choices: a BC + BCO run's BC start
    (``bc_lr``), the context controller's static weights (``static_lr``)."""
    kw = {}
    if key in BC_SOURCES:
        kw["bc_lr"] = lrs[BC_SOURCES[key]]["lr"]
    if key in STATIC_SOURCES:
        kw["static_lr"] = lrs[STATIC_SOURCES[key]]["lr"]
    return kw


def _train_other_seeds(
    tasks: _Tasks,
    seeds,
    lrs: dict,
    runs: dict,
    table1: dict,
    models: dict | None = None,
    beside: tuple[list, list] = ([], []),
) -> dict:
    """Phase 3: every run and Table 1 pair of the seeds after the first, at the chosen rates
    (into ``runs`` and ``table1``); with ``models``, every seed's runs of the transfer section
    (:data:`~lmpcil.studies.transfer.TRANSFER_RUNS`, car A's known model; into ``runs`` as
    ``"t:KEY"``). ``beside``: ``(calls, where)`` of evaluations that run in the same batch of
    tasks (the first seed's); their results are returned, keyed by ``where``."""
    calls, where = [], []
    if models is not None:
        from .transfer import TRANSFER_RUNS

        for s in seeds:
            for k in TRANSFER_RUNS.values():
                calls.append(tasks.train(k, s, lrs[k]["lr"], mpc_model=models["A"][0]))
                where.append((s, f"t:{k}"))
    for s in seeds[1:]:
        for k in REPRO_RUNS:
            calls.append(tasks.train(k, s, lrs[k]["lr"], **_later_rates(k, lrs)))
            where.append((s, k))
        for p in TRAIN_PAIRS[1:]:
            calls.append(tasks.train("mpc_bco", s, lrs["mpc_bco"]["lr"], p=p))
            where.append((s, f"{p[0]}-{p[1]}"))
    results = tasks.run(calls + list(beside[0]))
    for (s, k), r in zip(where, results[: len(calls)], strict=True):
        (runs if k in REPRO_RUNS or k.startswith("t:") else table1)[s][k] = r
    return dict(zip(beside[1], results[len(calls) :], strict=True))


def _transfer_calls(tasks: _Tasks, seeds, runs: dict, models: dict) -> tuple[list, list]:
    """The transfer section's evaluations (:func:`lmpcil.studies.transfer.transfer_rows`) and
    where each goes, ``(seed, "transfer:K:D", row key)``."""
    from .transfer import model_of, transfer_rows

    calls: list[tuple] = []
    where: list[tuple] = []
    for s in seeds:
        for car, name, row, src, which in transfer_rows():
            if src.startswith("t:"):
                kind, state = REPRO_RUNS[src[2:]][0], runs[s][src]["state"]
            else:
                kind, _, state = _policy_source(src, runs[s], tasks.sl[s])
            model = None if which == "own" else model_of(models, car, name, which)
            args = (kind, name, tasks.root, state, tasks.sts[s], car, model)
            calls.append((_transfer_task, args, {}))
            where.append((s, f"transfer:{car}:{name}", row))
    return calls, where


def _seed_transfer(s: int, evals: dict) -> dict:
    """The transfer section of seed ``s``: per car and dataset, the human's metrics on the
    same windows and every row's; car A's D1 networks are Table 2's (the same evaluation)."""
    from .transfer import NETWORKS, SOURCE_CAR

    out: dict = {}
    for (seed, where, row), result in evals.items():
        if seed != s or not str(where).startswith("transfer:"):
            continue
        metrics, human = result
        _, car, name = where.split(":")
        rows = out.setdefault(car, {}).setdefault(name, {"human": human})
        rows[row] = metrics
    a_d1 = out.get(SOURCE_CAR, {}).get("D1")
    if a_d1 is not None:
        for k in NETWORKS:
            a_d1[k] = evals[(s, "commonroad", k)][0]
    return out


def _evaluate_all(tasks: _Tasks, seeds, runs: dict, conditions, likeness: bool, ladders=()) -> dict:
    """Phase 4: every evaluation, the transient study, the generalization table, the stress
    ladders and the human-likeness test, keyed by ``(seed, plant or study, policy key)``."""
    calls, where_eval = _evaluation_calls(tasks, seeds, runs, conditions, likeness, ladders)
    return dict(zip(where_eval, tasks.run(calls), strict=True))


def _evaluation_calls(
    tasks: _Tasks, seeds, runs: dict, conditions, likeness: bool, ladders=()
) -> tuple[list, list]:
    """The tasks of :func:`_evaluate_all` for ``seeds`` and where each result goes; a
    generalization condition that is a size of a ladder that runs is not run again
    (:data:`~lmpcil.studies.ladders.GEN_FROM_LADDER`)."""
    from .ladders import GEN_FROM_LADDER

    root, sts, sl = tasks.root, tasks.sts, tasks.sl
    calls: list[tuple] = []
    where_eval: list[tuple[int, str | None, str]] = []
    for s in seeds:
        for plant in EVAL_PLANTS:
            for k in (*REPRO_RUNS, *SL_STARTS.values()):
                kind, name, state = _policy_source(k, runs[s], sl[s])
                calls.append((_eval_task, (kind, name, root, state, sts[s], plant), {}))
                where_eval.append((s, plant, k))
        calls.append((_transient_task, (root, runs[s]["mpc_bco"]["state"], sts[s]), {}))
        where_eval.append((s, None, "transient"))
        for cond in conditions:
            if GEN_FROM_LADDER.get(cond, ("",))[0] in ladders:
                continue  # the ladder's run gives its row
            for key, src in (*GEN_POLICIES.items(), *GEN_SOFT.items()):
                kind, name, state = _policy_source(src, runs[s], sl[s])
                soft = key in GEN_SOFT
                calls.append((_gen_task, (kind, name, root, state, sts[s], cond, soft), {}))
                where_eval.append((s, f"gen:{cond}", key))
        for stress in ladders:
            for key, src in (*GEN_POLICIES.items(), *GEN_SOFT.items()):
                kind, name, state = _policy_source(src, runs[s], sl[s])
                soft = key in GEN_SOFT
                calls.append((_ladder_task, (kind, name, root, state, sts[s], stress, soft), {}))
                where_eval.append((s, f"ladder:{stress}", key))
        if likeness:
            for key, src in GEN_POLICIES.items():
                kind, name, state = _policy_source(src, runs[s], sl[s])
                calls.append((_likeness_task, (kind, name, root, state, sts[s]), {}))
                where_eval.append((s, "likeness", key))
            for key, name in (("human", "D1"), ("d2_human", "D2")):
                calls.append((_likeness_task, (None, name, root, None, sts[s]), {}))
                where_eval.append((s, "likeness", key))
    return calls, where_eval


def _seed_tables(s: int, evals: dict, sl: dict) -> tuple[dict, dict]:
    """Table 2 and the D2 table of seed ``s``, per plant."""
    table2, d2_tab = {}, {}
    for plant in EVAL_PLANTS:
        row = {k: evals[(s, plant, k)][0] for k in D1_POLICIES if k != "human"}
        table2[plant] = {"human": evals[(s, plant, "mpc_bco")][1], **row}
        sl_m, d2_human = evals[(s, plant, "sl")]
        d2_tab[plant] = {
            "human": d2_human,
            "sl": {**sl_m, "sl_loss_final": sl["d2_mpc_bco"][1][-1]},
            "mpc_bco": evals[(s, plant, "d2_mpc_bco")][0],
            "bc": evals[(s, plant, "d2_bc")][0],
            "bc_bco": evals[(s, plant, "d2_bc_bco")][0],
        }
    return table2, d2_tab


def _seed_generalization(s: int, evals: dict, conditions, ladders=()) -> dict:
    """The generalization rows of seed ``s``: per condition, every policy's metrics (a
    condition that is a size of a ladder that ran: that size's)."""
    from .ladders import GEN_FROM_LADDER

    gen = {}
    for cond in conditions:
        stress, size = GEN_FROM_LADDER.get(cond, (None, None))
        if stress in ladders:
            got = {k: evals[(s, f"ladder:{stress}", k)][size] for k in (*GEN_POLICIES, *GEN_SOFT)}
        else:
            got = {k: evals[(s, f"gen:{cond}", k)] for k in (*GEN_POLICIES, *GEN_SOFT)}
        rows = {k: v[0] for k, v in got.items()}
        gen[cond] = {"human": got["mpc_bco"][1], "d2_human": got["d2_mpc_bco"][1], **rows}
    return gen


def _seed_ladders(s: int, evals: dict, ladders) -> dict:
    """The stress ladders of seed ``s``: ``{stress: {size: {policy: metrics}}}`` with the
    human's (D1, D2) metrics on the same windows."""
    from .ladders import get_ladder

    out: dict = {}
    for stress in ladders:
        by_size = {}
        for size in get_ladder(stress).labels():
            rows = {
                k: evals[(s, f"ladder:{stress}", k)][size][0] for k in (*GEN_POLICIES, *GEN_SOFT)
            }
            by_size[size] = {
                "human": evals[(s, f"ladder:{stress}", "mpc_bco")][size][1],
                "d2_human": evals[(s, f"ladder:{stress}", "d2_mpc_bco")][size][1],
                **rows,
            }
        out[stress] = by_size
    return out


def _seed_likeness(s: int, evals: dict, likeness: bool) -> dict:
    """The human-likeness accuracies of seed ``s`` (empty without the test)."""
    like = {}
    if likeness:
        for k in ("human", *GEN_POLICIES, "d2_human"):
            r = evals[(s, "likeness", k)]
            like[k] = {
                "accuracy": r["accuracy"],
                "cv_sd": r["sd"],
                "path": r["path"],
                "path_cv_sd": r["path_sd"],
                "windows": r["windows"],
                "by_signal": r["by_signal"],
            }
    return like


def _seed_results(
    s: int,
    runs: dict,
    table1: dict,
    sl: dict,
    evals: dict,
    conditions,
    likeness: bool,
    ladders=(),
) -> dict:
    """Everything of seed ``s``: its tables, studies, loss histories and timings."""
    table2, d2_tab = _seed_tables(s, evals, sl)
    gen = _seed_generalization(s, evals, conditions, ladders)
    like = _seed_likeness(s, evals, likeness)
    hist = runs["d2_mpc_bco"]["history"]["val_loss"]
    train_hist = runs["d2_mpc_bco"]["history"]["train_loss"]
    return {
        "seed": s,
        "table1": [
            {
                "laps": lp,
                **table1[lp]["learned"],
                "val_loss": table1[lp]["val_loss"],
                "seconds_per_step": table1[lp]["seconds_per_step"],
            }
            for lp in (f"{p[0]}-{p[1]}" for p in TRAIN_PAIRS)
        ],
        "table2": table2,
        "d2": d2_tab,
        "bc": {k: runs[k]["bc"] for k in ("bc", "bc_bco", "d2_bc", "d2_bc_bco")},
        "transient": evals[(s, None, "transient")],
        "d2_training": {
            "loss_history": hist,
            "train_loss_history": train_hist,
            "closed_loop_loss_change": (min(hist) - hist[0]) / hist[0],
        },
        "histories": {
            "d1 MPC-BCO": runs["mpc_bco"]["history"]["val_loss"],
            "d1 context MPC-BCO after SL": runs["mpc_bco_context"]["history"]["val_loss"],
            "BCO": runs["bco"]["history"]["val_loss"],
            "BC + BCO": runs["bc_bco"]["history"]["val_loss"],
            "d2 BC + BCO": runs["d2_bc_bco"]["history"]["val_loss"],
            "d2 MPC-BCO after SL": hist,
        },
        "seconds_per_step": {
            k: runs[k]["seconds_per_step"]
            for k in ("mpc_bco", "mpc_bco_context", "bco", "bc_bco", "d2_mpc_bco", "d2_bc_bco")
        },
        "learned_context": runs["mpc_bco_context"]["learned"],
        "generalization": gen,
        "ladders": _seed_ladders(s, evals, ladders),
        "human_likeness": like,
    }


def transient_study(policy, dataset, laps, settings: ExperimentSettings, track) -> dict:
    """Does a warm start from the demonstration's recent inputs remove the start transient?

    On the test windows of :func:`evaluate` (Pacejka plant), the MPC policy's first call is
    linearized (a) along zero input (the cold start of every table) and (b) along the
    demonstrated input just before the window, held over the horizon. Reported: comfort over
    the first second and over the window, and the peak ``|a_y|`` in the first second, for
    both and for the human.
    """
    from ..metrics import comfort as comfort_of

    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    sel = select_laps(dataset, laps)
    x0, d_ref, items = _sample_windows(
        sel, settings, track, settings.val_windows, settings.seed + 1
    )
    steps = d_ref.shape[1] - 1
    by_lap = {lap.number: lap for lap in sel}
    prev = torch.tensor(
        [
            float(by_lap[int(it["lap"])]["steering_rate"][max(int(it["start"]) - 1, 0)])
            for it in items
        ],
        dtype=torch.float64,
    )
    horizon = policy.mpc.horizon
    guess = prev.reshape(-1, 1, 1).expand(-1, horizon, 1).clone()
    # the human's own next N inputs: an oracle linearization point, to see whether the
    # linearization matters at all
    nxt = []
    for it in items:
        u = by_lap[int(it["lap"])]["steering_rate"]
        seg = u[int(it["start"]) : int(it["start"]) + horizon]
        nxt.append(np.concatenate([seg, np.full(horizon - len(seg), seg[-1])]))
    oracle = torch.as_tensor(np.stack(nxt), dtype=torch.float64).unsqueeze(-1)
    first = round(1.0 / DT)
    out = {}
    human_ay = _human_ay(items)
    out["human"] = {
        "comfort_first_s": _mean([comfort_of(a[: first + 1]).integral_ay2 for a in human_ay]),
        "peak_ay_first_s": _mean([np.abs(a[: first + 1]).max() for a in human_ay]),
    }
    u_first = {}
    for name, g in (
        ("cold", None),
        ("warm_recent_input", guess),
        ("warm_demo_next_inputs", oracle),
    ):
        _, a_y = closed_loop_eval(policy, plant, x0, steps, dataset.lane_width, initial_guess=g)
        ay = a_y.numpy()
        policy.reset(None if g is None else WarmStart.from_inputs(g))
        with torch.no_grad():
            u_first[name] = policy(x0).reshape(-1)
        out[name] = {
            "comfort_first_s": _mean([comfort_of(r[: first + 1]).integral_ay2 for r in ay]),
            "peak_ay_first_s": float(np.mean(np.abs(ay[:, : first + 1]).max(axis=1))),
            "comfort": _mean([comfort_of(r).integral_ay2 for r in ay]),
            "mean_abs_guess": 0.0 if g is None else float(g.abs().mean()),
            "first_input_change_vs_cold": float((u_first[name] - u_first["cold"]).abs().max()),
        }
    return out


@one_thread()
def reproduce(
    out: Path,
    data_root: Path | None = None,
    quick: bool = False,
    progress: bool = True,
    seeds: int | None = None,
    train_plant: str = "commonroad",
    lr_factors=LR_FACTORS,
    workers: int = 1,
    address: str | None = None,
    track_path: str | Path | None = None,
    conditions: tuple[str, ...] | None = None,
    likeness: bool = True,
    overwrite: bool = False,
    transfer: bool = True,
    ladders: tuple[str, ...] | None = None,
    offline: bool | None = None,
) -> dict:
    """Table 1, Table 2 (BC, BC + BCO, BCO, MPC-BCO) and the D2 study on both plants, the
    generalization table and the human-likeness test, over ``seeds`` seeds (default 3, quick
    1); writes ``out/REPORT.md``, ``out/results.json`` and the figures.

    ``conditions``: the names of :data:`lmpcil.studies.conditions.CONDITIONS` of the
    generalization table (default all; ``()`` none), each policy evaluated on the
    demonstrator's car under each (:func:`~lmpcil.studies.conditions.evaluate_condition`);
    ``likeness``: the discriminator test of :mod:`lmpcil.studies.likeness` on laps
    :data:`LIKENESS_LAPS`; ``transfer``: :mod:`lmpcil.studies.transfer`'s section (shipped data
    and track only; else ``results["transfer_skipped"]`` says why); ``ladders``: the stress
    ladders of :data:`lmpcil.studies.ladders.LADDERS` (default all, quick none; ``()`` none),
    every generalization policy at every size, with the breaking points; ``offline``: the
    d3rlpy baselines' rows in Table 2 and the D2 table (:mod:`lmpcil.studies.offline`; default:
    when the ``baselines`` extra is installed, else ``results["offline"]["note"]`` says so).

    The learning rates are searched on the first seed (lowest closed-loop loss on validation lap
    :data:`VAL_LAPS`) and kept for the others; every table is on test lap :data:`TEST_LAPS`.
    ``lr_factors``: the multiples of each base rate tried (:data:`LR_FACTORS`). The runs and
    evaluations are tasks of a :class:`lmpcil.studies.parallel.Executor`: in this process
    (``workers=1``), on a local Ray instance (``workers > 1``) or on the cluster at
    ``address``; the results do not depend on which. ``track_path``: the track file the
    demonstrations were recorded on (default: the shipped track).
    """
    from .parallel import Executor

    seeds, conditions = _check_seeds_conditions(seeds, quick, conditions)
    ladders = _check_ladders(ladders, quick)
    out = check_target(out, overwrite, kind="dir")
    settings = ExperimentSettings.quick() if quick else ExperimentSettings()
    settings = replace(settings, train_plant=train_plant)
    root, track_path, track, d1, d2 = _load_inputs(data_root, track_path)
    models, skipped = _transfer_inputs(transfer, data_root, track_path, d1, train_plant)
    t_all = time.perf_counter()
    seed_list = [settings.seed + i for i in range(seeds)]
    with Executor(workers, address, name="lmpcil reproduce") as ex:
        backend = ex.backend
        shared, per_seed = _run_all(
            _Source(str(root.resolve()), None if track_path is None else str(track_path)),
            settings,
            seed_list,
            tuple(lr_factors),
            ex,
            progress,
            conditions,
            likeness,
            models,
            ladders,
        )
        rows = _offline(
            offline, (d1, d2, track, track_path), settings, seed_list, quick, progress, ex
        )
    results = {
        "data": _display_path(root),
        "track": track.name + ("" if track.closed else " (open road)"),
        "quick": quick,
        "settings": asdict(settings),
        "seeds": seed_list,
        "train_plant": train_plant,
        # which car each table's plant is, name and parameters (the tables are keyed by name)
        "plants": {name: describe_record(make_plant(name, track)) for name in EVAL_PLANTS},
        "train_plant_record": describe_record(make_plant(train_plant, track)),
        "val_laps": VAL_LAPS,
        "test_laps": TEST_LAPS,
        "lr": shared["lrs"],
        "backend": backend,
        "workers": workers,
        **_aggregate_seeds(per_seed),
        "per_seed": [{k: r[k] for k in ("seed", "table2", "d2")} for r in per_seed],
    }
    results["significant"] = significant_differences(results) if seeds > 1 else []
    results["verdicts"] = verdicts(results)
    results = _with_offline(results, rows, len(seed_list))
    results.update(_ladder_results(results, ladders))
    results.update(_transfer_results(results["transfer"], models, skipped, track))
    states = shared["states"]
    policies = _final_policies(states, track, d1, d2, seed_list[0])
    with output_dir(out, "reproduce", overwrite) as tmp:
        _write_outputs(tmp, results, states, policies, per_seed, (d1, d2, track), conditions)
        results["wall_s"] = time.perf_counter() - t_all
        write_json(tmp / "results.json", results)
        write_text(tmp / "REPORT.md", report_markdown(results))
    return results


def _offline(offline, data, settings, seeds, quick: bool, progress: bool, ex) -> dict:
    """The d3rlpy rows on ``ex`` (:func:`~lmpcil.studies.offline.offline_rows`; ``offline``
    None: when the extra is installed), or ``{"note": why not}``: not installed, not asked
    for, or failed (the rest of the reproduction is kept, the note says what failed)."""
    from .offline import NOT_INSTALLED, offline_available, offline_rows

    if offline is False:
        return {"note": "d3rlpy baselines not run: not asked for (offline=False, --no-offline)"}
    if not offline_available():
        return {"note": NOT_INSTALLED}
    d1, d2, _, track_path = data
    try:
        return offline_rows(
            {"D1": d1, "D2": d2}, settings, seeds, tuple(EVAL_PLANTS), quick=quick,
            progress=progress, val_laps=VAL_LAPS, test_laps=TEST_LAPS, ex=ex,
            track_path=track_path,
        )  # fmt: skip
    except Exception as exc:  # noqa: BLE001 - an optional extra must not lose the run
        return {"note": f"d3rlpy baselines failed ({type(exc).__name__}: {exc}"[:500] + ")"}


def _with_offline(results: dict, rows: dict, seeds: int) -> dict:
    """``results`` with the d3rlpy rows (:func:`~lmpcil.studies.offline.merge_offline`), or the
    note that says why they are not there."""
    from .offline import merge_offline

    if "note" in rows:
        return {**results, "offline": {"note": rows["note"]}}
    merged = merge_offline(results, rows)
    if seeds == 1:
        merged["significant"] = []
    return merged


def _write_outputs(tmp: Path, results: dict, states, policies, per_seed, data, conditions):
    """:func:`reproduce`'s policies file and figures into ``tmp``, the figures' names and the
    conditions' records into ``results``."""
    from .conditions import get_condition

    d1, d2, track = data
    seed = results["seeds"][0]
    save_torch(
        {
            "kinds": {k: REPRO_RUNS[k if k in REPRO_RUNS else _SL_RUN[k]][0] for k in states},
            "seed": seed,
            "states": states,
        },
        tmp / "policies.pt",
    )
    plant = results["train_plant"]
    _reproduce_figures(tmp, per_seed[0]["histories"], policies, d1, d2, track, plant)
    roads = [r for r in (get_condition(c).road for c in conditions) if r is not None]
    results["road_figures"] = _road_figures(tmp, policies, roads)
    _transfer_figure(tmp, results)
    results["ladder_figures"] = _ladder_figures(tmp, results)
    results["conditions"] = {c: _condition_record(get_condition(c)) for c in conditions}


def _check_ladders(ladders, quick: bool) -> tuple[str, ...]:
    """The ladders of :func:`reproduce` (default all, quick none), checked before anything
    runs."""
    from .ladders import LADDERS, get_ladder

    if ladders is None:
        return () if quick else tuple(LADDERS)
    if isinstance(ladders, str):
        ladders = (ladders,)
    for stress in ladders:
        get_ladder(stress)
    if len(set(ladders)) != len(ladders):
        raise InvalidInputError(f"ladders name a stress more than once: {list(ladders)}")
    return tuple(ladders)


#: The ladders' pairs of an MPC policy and the BC policy of the same dataset: where the BC
#: policy holds, does the MPC policy?
LADDER_PAIRS = (
    ("mpc_bco", "bc"),
    ("mpc_bco_context", "bc"),
    ("d2_mpc_bco", "d2_bc"),
    ("d2_sl", "d2_bc"),
    ("mpc_bco_soft", "bc"),
    ("mpc_bco_context_soft", "bc"),
    ("d2_mpc_bco_soft", "d2_bc"),
    ("d2_sl_soft", "d2_bc"),
)


def _ladder_results(results: dict, ladders) -> dict:
    """The ladders' breaking points, the cases where an MPC policy fails where BC holds, the
    ladders' sizes and why (empty without ladders)."""
    if not ladders:
        return {"ladders_skipped": "no ladder asked for (quick, or ladders=())"}
    from .ladders import breaking_points, get_ladder, mpc_fails_where_bc_holds

    mpc, bc = zip(*LADDER_PAIRS, strict=True)
    return {
        "breaking_points": breaking_points(results["ladders"]),
        "ladder_mpc_fails_where_bc_holds": mpc_fails_where_bc_holds(results["ladders"], mpc, bc),
        "ladder_sizes": {
            s: {
                "unit": get_ladder(s).unit,
                "sizes": get_ladder(s).labels(),
                "why": get_ladder(s).why,
                "what": [c.what for c in get_ladder(s).conditions],
            }
            for s in ladders
        },
    }


def _ladder_figures(out: Path, results: dict) -> list[str]:
    """``ladder_<stress>.png`` per ladder (:func:`~lmpcil.studies.ladders.plot_ladder`)."""
    from ..plots import save_figure
    from .ladders import plot_ladder
    from .report import _GEN_NAMES

    names = []
    for stress in results.get("ladders") or {}:
        fname = f"ladder_{stress}.png"
        save_figure(plot_ladder({**results, "ladder_names": _GEN_NAMES}, stress), out / fname)
        names.append(fname)
    return names


def _transfer_figure(out: Path, results: dict) -> None:
    """``transfer.png`` (:func:`~lmpcil.studies.transfer.plot_transfer`) when the section ran."""
    if results.get("transfer"):
        from ..plots import save_figure
        from .transfer import plot_transfer

        save_figure(plot_transfer(results), out / "transfer.png")


def _condition_record(condition) -> dict:
    """What a condition of the generalization table is, and why it is there."""
    return {"what": condition.what, "why": condition.why}


def _transfer_results(transfer: dict, models: dict | None, skipped: str, track) -> dict:
    """The transfer section's records beside its tables: its MPC models, its cars and its
    criteria, or why it was skipped."""
    if models is None:
        return {"transfer_skipped": skipped}
    from .transfer import model_records, transfer_plants, transfer_verdicts

    return {
        "transfer_models": model_records(models),
        "transfer_plants": transfer_plants(track),
        "transfer_verdicts": transfer_verdicts(transfer),
    }


def _transfer_inputs(
    transfer: bool, data_root, track_path, d1, train_plant: str = "commonroad"
) -> tuple[dict | None, str]:
    """The transfer section's MPC models (:func:`~lmpcil.studies.transfer.transfer_models`;
    car B's identified from its lap), or None and why the section is skipped."""
    if not transfer:
        return None, "not asked for (transfer=False, --no-transfer)"
    if train_plant != "commonroad":
        return None, (
            f"the policies train on {train_plant!r}, not on car A (CommonRoad's vehicle 1, "
            "train_plant 'commonroad'), which the section transfers from"
        )
    from ..human import SHIPPED_DEMOS, load_dataset

    if data_root is not None and Path(data_root).resolve() != SHIPPED_DEMOS.resolve():
        return None, (
            "the demonstrations are not the shipped ones: the other cars' demonstrations of "
            "their driver are not shipped (lmpcil.studies.transfer)"
        )
    if track_path is not None:
        return None, "the track is not the shipped one, on which the other cars' laps were driven"
    from .transfer import TRANSFER_CARS, car_root, transfer_models

    cars = {c: {n: load_dataset(car_root(c) / n) for n in ("D1", "D2")} for c in TRANSFER_CARS}
    return transfer_models(d1, cars), ""


def _check_seeds_conditions(seeds, quick: bool, conditions) -> tuple[int, tuple[str, ...]]:
    """:func:`reproduce`'s seed count (default 3, quick 1) and conditions (default all),
    checked before anything runs."""
    from .conditions import CONDITIONS, get_condition, road_files

    seeds = (1 if quick else 3) if seeds is None else seeds
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise InvalidInputError(f"seeds must be an integer >= 1, got {seeds!r}")
    conditions = tuple(CONDITIONS) if conditions is None else tuple(conditions)
    for cond in conditions:  # before anything runs
        c = get_condition(cond)
        if c.road is not None:
            road_files(c.road)
    return seeds, conditions


def _load_inputs(data_root, track_path):
    """``(root, track_path, track, d1, d2)`` of :func:`reproduce`: the demonstrations, checked
    against their track before any task starts or anything is written."""
    from ..human import SHIPPED_DEMOS, check_dataset_track, load_dataset
    from ..road import load_track

    root = Path(data_root) if data_root is not None else SHIPPED_DEMOS
    if track_path is not None:
        track_path = Path(track_path).resolve()  # the tasks may run in another directory
    track = load_track(track_path)
    d1 = load_dataset(root / "D1")
    d2 = load_dataset(root / "D2")
    for ds in (d1, d2):  # before any task starts or anything is written
        check_dataset_track(ds, track)
    return root, track_path, track, d1, d2


#: The per-seed results :func:`reproduce` aggregates over the seeds (mean and sd).
_AGGREGATED = (
    "table1",
    "table2",
    "d2",
    "bc",
    "transient",
    "d2_training",
    "seconds_per_step",
    "learned_context",
    "generalization",
    "ladders",
    "human_likeness",
    "transfer",
)


def _aggregate_seeds(per_seed: list[dict]) -> dict:
    """The results of :data:`_AGGREGATED` over the seeds (:func:`_aggregate`)."""
    return _aggregate([{k: r[k] for k in _AGGREGATED} for r in per_seed])


def _final_policies(states: dict, track, d1, d2, seed: int) -> dict:
    """Every trained policy and SL start of the first seed, rebuilt from its state."""
    policies = {
        k: _policy_from(
            REPRO_RUNS[k][0], states[k], track, d1 if REPRO_RUNS[k][1] == "D1" else d2, seed
        )
        for k in REPRO_RUNS
    }
    for run_key, sl_key in SL_STARTS.items():
        kind, name = REPRO_RUNS[run_key]
        ds = d1 if name == "D1" else d2
        policies[sl_key] = _policy_from(kind, states[sl_key], track, ds, seed)
    return policies


def _reproduce_figures(
    out: Path, histories: dict, policies: dict, d1, d2, track, plant: str
) -> None:
    """The loss curves and the test laps of D1 and D2, driven on ``plant`` (the training
    plant)."""
    from ..plots import plot_lap, save_figure

    where = "demonstrator's car" if plant.startswith("commonroad") else "Pacejka plant"

    save_figure(plot_loss(histories), out / "loss.png")

    def lap_runs(dataset, named):
        lap = select_laps(dataset, [TEST_LAPS[0]])[0]
        car = make_plant(plant, track)
        return lap, lap_trajectories(named, lap, track, dataset.lane_width, plant=car)

    lap, runs = lap_runs(
        d2,
        (
            ("SL", policies["sl"]),
            ("MPC-BCO", policies["d2_mpc_bco"]),
            ("BC", policies["d2_bc"]),
            ("BC + BCO", policies["d2_bc_bco"]),
        ),
    )
    save_figure(
        plot_lap(runs, track, d2.lane_width, title=f"D2, lap {lap.number} ({where})"),
        out / "d2_lap.png",
    )
    before = make_policy("d1-static", track, d1.lane_width, VehicleParams())
    lap, runs = lap_runs(
        d1,
        (
            ("before imitation", before),
            ("MPC-BCO", policies["mpc_bco"]),
            ("context MPC-BCO", policies["mpc_bco_context"]),
            ("BC", policies["bc"]),
            ("BC + BCO", policies["bc_bco"]),
            ("BCO", policies["bco"]),
        ),
    )
    save_figure(
        plot_lap(runs, track, d1.lane_width, title=f"D1, lap {lap.number} ({where})"),
        out / "d1_lap.png",
    )


def _road_figures(out: Path, policies: dict, roads: list[str]) -> list[str]:
    """Per unseen road, the first demonstration of D1 and D2 and every policy's path from its
    start on the demonstrator's car, against the lane edges (``road_<name>_<D>.png``)."""
    from ..human import load_dataset
    from ..plots import plot_lap, save_figure
    from ..road import load_track
    from .conditions import adapt_policy, road_files

    names = []
    for road in roads:
        track_file, root = road_files(road)
        track = load_track(track_file)
        for ds_name, keys in (
            ("D1", ("mpc_bco", "mpc_bco_context", "bc", "bc_bco", "bco")),
            ("D2", ("sl", "d2_mpc_bco", "d2_bc", "d2_bc_bco")),
        ):
            ds = load_dataset(root / ds_name)
            lap = ds.laps[0]
            named = []
            for k in keys:
                kind = REPRO_RUNS[_SL_RUN.get(k, k)][0]
                label = "MPC-BCO" if k == "d2_mpc_bco" else _NAMES[k]
                named.append((label, adapt_policy(policies[k], kind, track, ds.lane_width)))
            runs = lap_trajectories(
                named, lap, track, ds.lane_width, plant=make_plant("commonroad", track)
            )
            fname = f"road_{road}_{ds_name}.png"
            save_figure(
                plot_lap(
                    runs,
                    track,
                    ds.lane_width,
                    title=f"{ds_name} on {road} (unseen; demonstrator's car)",
                ),
                out / fname,
            )
            names.append(fname)
    return names


__all__ = [
    "D1_POLICIES",
    "GEN_POLICIES",
    "GEN_SOFT",
    "D2_POLICIES",
    "METRIC_KEYS",
    "REPRO_RUNS",
    "TEST_LAPS",
    "TRAIN_PAIRS",
    "VAL_LAPS",
    "reproduce",
    "significant_differences",
    "transient_study",
    "verdicts",
]
