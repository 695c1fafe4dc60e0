"""The d3rlpy baselines as rows of the reproduction's tables (the ``baselines`` extra).

:func:`offline_rows` exports each dataset to Minari (:func:`~lmpcil.human.minari_io.export_minari`),
trains d3rlpy's BC and TD3+BC (:data:`~lmpcil.learning.offline.OFFLINE_METHODS`) on laps 1-2
with d3rlpy's defaults and the reproduction's learning-rate search (the factors
:data:`~lmpcil.studies.training.LR_FACTORS` of d3rlpy's own rate, chosen on the first seed by
the closed-loop imitation loss on validation lap 9 on the training plant), then trains every
seed at the chosen rate and evaluates it on test lap 10 on every plant with the closed loops
and metrics of the other rows (:func:`~lmpcil.studies.evaluation.evaluate`).

:func:`merge_offline` puts those rows into a reproduction's ``results`` (Table 2 for D1, the D2
table for D2) and recomputes the win / tie / lose verdicts and significant differences, so the
MPC-BCO policies are judged against them by the same rule as against BC.
"""

from __future__ import annotations

import shutil
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..errors import InvalidInputError
from ..learning.offline import OFFLINE_METHODS, offline_policy, train_offline, transitions
from .evaluation import evaluate
from .settings import TRAIN_PAIRS, ExperimentSettings
from .training import LR_FACTORS

#: d3rlpy's own learning rate of each method (its config's default).
BASE_LR = {"d3rlpy_bc": 1e-3, "d3rlpy_td3bc": 3e-4}
#: Gradient steps of each method: the full run, and ``quick``.
STEPS = {"d3rlpy_bc": 2000, "d3rlpy_td3bc": 5000}
QUICK_STEPS = {"d3rlpy_bc": 200, "d3rlpy_td3bc": 200}
#: The results table each dataset's rows go into.
TABLES = {"D1": "table2", "D2": "d2"}
#: What the report says when the extra is not installed.
NOT_INSTALLED = (
    "d3rlpy baselines not run: the 'baselines' extra is not installed "
    "(pip install 'lmpcil[baselines]'); their rows appear when it is"
)


def offline_available() -> bool:
    """Whether d3rlpy (the ``baselines`` extra) can be imported."""
    import importlib.util

    return importlib.util.find_spec("d3rlpy") is not None


def offline_rows(
    datasets: dict[str, Any],
    settings: ExperimentSettings,
    seeds: list[int],
    plants: tuple[str, ...] = ("commonroad", "nonlinear"),
    quick: bool = False,
    progress: bool = True,
    val_laps=(9,),
    test_laps=(10,),
    ex=None,
    track_path: str | Path | None = None,
) -> dict:
    """The d3rlpy rows: ``{"table2"|"d2": {plant: {method: [metrics per seed]}}, "lr": ...,
    "steps": ..., "seconds": ...}`` (see the module docstring). ``datasets``: ``{"D1": Dataset,
    "D2": Dataset}`` (either may be left out), recorded on the road of ``track_path`` (None:
    the shipped lap), which each task reads. The runs are tasks of ``ex`` (a
    :class:`~lmpcil.studies.parallel.Executor`; default: in this process): first every
    method x learning rate on the first seed, then the other seeds at the chosen rates."""
    from .parallel import Executor

    steps = QUICK_STEPS if quick else STEPS
    out: dict = {"lr": {}, "steps": dict(steps), "seconds": {}}
    t0 = time.perf_counter()
    cases = [(n, m) for n in datasets for m in OFFLINE_METHODS]
    where = None if track_path is None else str(track_path)
    common = (settings, list(val_laps), list(test_laps), tuple(plants), where)

    def call(name, method, lr, seed, search):
        path = str(Path(datasets[name].path).resolve())
        return (_offline_task, (path, method, lr, seed, steps[method], search, *common), {})

    own = ex is None
    ex = Executor(1) if own else ex
    bar = _bar(progress, len(cases) * (len(LR_FACTORS) + len(seeds) - 1))
    try:
        tick = (lambda i, r: bar.update(1)) if bar is not None else None
        calls = [call(n, m, BASE_LR[m] * f, seeds[0], True) for n, m in cases for f in LR_FACTORS]
        first = ex.map(calls, on_result=tick)
        chosen: dict = {}
        for j, (n, m) in enumerate(cases):
            runs = first[j * len(LR_FACTORS) : (j + 1) * len(LR_FACTORS)]
            best = min(range(len(runs)), key=lambda i: runs[i]["val_loss"])  # first minimum
            chosen[n, m] = runs[best]
            out["lr"][f"{n}:{m}"] = {
                "lr": runs[best]["lr"],
                "search": [{"lr": r["lr"], "val_loss": r["val_loss"]} for r in runs],
            }
        later = [(n, m, s) for n, m in cases for s in seeds[1:]]
        again = [call(n, m, chosen[n, m]["lr"], s, False) for n, m, s in later]
        rest = ex.map(again, on_result=tick)
    finally:
        if bar is not None:
            bar.close()
        if own:
            ex.close()
    by_seed = {(n, m, seeds[0]): chosen[n, m] for n, m in cases}
    by_seed.update(dict(zip(later, rest, strict=True)))
    for n, m in cases:
        table = TABLES.get(n, n)
        for plant in plants:
            per = [by_seed[n, m, s]["test"][plant] for s in seeds]
            out.setdefault(table, {}).setdefault(plant, {})[m] = per
        out["seconds"][f"{n}:{m}"] = sum(by_seed[n, m, s]["seconds"] for s in seeds)
    out["wall_s"] = time.perf_counter() - t0
    return out


def _offline_task(
    data_path: str,
    method: str,
    lr: float,
    seed: int,
    steps: int,
    search: bool,
    settings: ExperimentSettings,
    val_laps: list,
    test_laps: list,
    plants: tuple,
    track_path: str | None,
) -> dict:
    """One d3rlpy run (a task: plain data in, plain data out): the dataset at ``data_path``
    exported to Minari in a temporary directory, ``method`` trained on laps 1-2 at ``lr``,
    evaluated on the validation laps (``search``) on the training plant, and on the test laps
    on every plant of ``plants``."""
    from ..human import load_dataset
    from ..human.minari_io import export_minari
    from ..road import load_track

    t0 = time.perf_counter()
    ds = load_dataset(data_path)
    track = load_track(track_path)
    with tempfile.TemporaryDirectory(prefix="lmpcil-minari-") as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Minari's notes on scores it does not compute
            export_minari(ds.path, Path(tmp) / "m", track=track)
        data, limit = transitions(Path(tmp) / "m" / "lmpcil" / f"{ds.name}-v0", TRAIN_PAIRS[0])
    algo = train_offline(method, data, lr, steps, seed)
    policy = offline_policy(algo, track, limit)
    st = replace(settings, seed=seed)
    res: dict = {"lr": lr, "seed": seed, "val_loss": None, "test": {}}
    if search:
        val, _ = evaluate(
            policy, ds, val_laps, st, track, with_laps=False, plant=settings.train_plant
        )
        res["val_loss"] = float(val["imitation_sq"])
    for plant in plants:
        res["test"][plant] = evaluate(policy, ds, test_laps, st, track, plant=plant)[0]
    res["seconds"] = time.perf_counter() - t0
    return res


def _bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(desc="d3rlpy baselines", unit="run", total=total)


def merge_offline(results: dict, rows: dict) -> dict:
    """``results`` with the d3rlpy rows (:func:`offline_rows`) in its tables (aggregated over
    the seeds as the other rows), their learning rates, and the verdicts and significant
    differences recomputed; refused if a table or plant of ``rows`` is not in ``results``."""
    from .verdicts import _aggregate, significant_differences, verdicts

    out = dict(results)
    for table in TABLES.values():
        if table not in rows:
            continue
        if table not in out:
            raise InvalidInputError(f"the results have no table {table!r} for the d3rlpy rows")
        out[table] = {plant: dict(v) for plant, v in out[table].items()}
        for plant, methods in rows[table].items():
            if plant not in out[table]:
                raise InvalidInputError(
                    f"the results' {table} has no plant {plant!r} (it has "
                    f"{', '.join(out[table])}); evaluate the d3rlpy rows on the same plants"
                )
            for method, per_seed in methods.items():
                out[table][plant][method] = _aggregate(per_seed)
    out["offline"] = {k: rows[k] for k in ("lr", "steps", "seconds") if k in rows}
    out["offline"]["methods"] = {k: v[1] for k, v in OFFLINE_METHODS.items()}
    out["verdicts"] = verdicts(out)
    out["significant"] = significant_differences(out)
    return out


def baselines_beside(
    results_path: str | Path,
    out: str | Path,
    quick: bool = False,
    progress: bool = True,
    overwrite: bool = False,
    workers: int = 1,
) -> dict:
    """The d3rlpy rows beside a finished reproduction on the shipped data (its
    ``results.json``, e.g. ``results/reproduce-full/results.json``): trained and evaluated
    with that run's settings, seeds and plants, merged into its tables
    (:func:`merge_offline`), written as ``out/results.json`` and ``out/REPORT.md``. The other
    rows are the reproduction's as it wrote them (same data, seeds and test lap).

    Raises
    ------
    InvalidInputError
        If the results are not a reproduction's on the shipped data (``data`` other than
        ``data/demos``, or an open road), or ``quick`` differs from the run's.
    """
    from .._io import check_target, output_dir, write_json, write_text
    from ..human import load_dataset
    from .parallel import Executor
    from .report import report_markdown

    path = Path(results_path)
    results = _read_results(path, quick)
    out = check_target(out, overwrite, kind="dir")
    settings = ExperimentSettings(**results["settings"])
    data = {"D1": load_dataset(name="D1"), "D2": load_dataset(name="D2")}
    t0 = time.perf_counter()
    with Executor(workers, name="lmpcil baselines") as ex:
        rows = offline_rows(
            data,
            settings,
            list(results["seeds"]),
            tuple(results["table2"]),
            quick=quick,
            progress=progress,
            val_laps=results["val_laps"],
            test_laps=results["test_laps"],
            ex=ex,
        )
    merged = merge_offline(results, rows)
    merged["offline"]["beside"] = str(path)
    merged["offline"]["wall_s"] = time.perf_counter() - t0
    with output_dir(out, "baselines", overwrite) as tmp:
        for fig in sorted(path.parent.glob("*.png")):  # the report's figures, as the run drew
            shutil.copyfile(fig, tmp / fig.name)
        write_json(tmp / "results.json", merged)
        write_text(tmp / "REPORT.md", report_markdown(merged))
    return merged


#: What :func:`baselines_beside` reads of a reproduction's results.
_NEEDED = ("table2", "d2", "settings", "seeds", "val_laps", "test_laps", "data", "track")


def _read_results(path: Path, quick: bool) -> dict:
    """A reproduction's ``results.json`` on the shipped data, checked for what
    :func:`baselines_beside` needs."""
    import dataclasses
    import json

    from ..errors import DataFormatError, MissingFileError
    from ..human import SHIPPED_DEMOS
    from .report import _display_path

    if not path.is_file():
        raise MissingFileError(
            f"{str(path)!r} does not exist; give the results.json a reproduction wrote "
            "(e.g. results/reproduce-full/results.json)"
        )
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(f"{str(path)!r} is not JSON ({exc})") from None
    missing = [k for k in _NEEDED if not isinstance(results, dict) or k not in results]
    if missing:
        raise DataFormatError(
            f"{str(path)!r} is not the results.json of `lmpcil reproduce` (no {', '.join(missing)})"
        )
    known = {f.name for f in dataclasses.fields(ExperimentSettings)}
    if not isinstance(results["settings"], dict) or set(results["settings"]) - known:
        raise DataFormatError(f"{str(path)!r}: 'settings' are not ExperimentSettings' fields")
    if results["track"] != "paper" or results["data"] != _display_path(SHIPPED_DEMOS):
        raise InvalidInputError(
            f"{str(path)!r} is a reproduction on data {results['data']!r}, track "
            f"{results['track']!r}; the d3rlpy rows beside it are trained on the shipped "
            "data: run `lmpcil reproduce` with the extra installed for other data"
        )
    if bool(results.get("quick")) != bool(quick):
        raise InvalidInputError(
            f"{str(path)!r} is a {'quick' if results.get('quick') else 'full'} run; give "
            f"{'--quick' if results.get('quick') else 'no --quick'} so the rows match it"
        )
    return results


__all__ = [
    "NOT_INSTALLED",
    "baselines_beside",
    "merge_offline",
    "offline_available",
    "offline_rows",
]
