"""Sweeps: grids of independent training runs, in process or on Ray (local or a cluster).

A sweep is a TOML file (``lmpcil sweep --config SWEEP.toml --out DIR``)::

    [sweep]
    experiment = "d1-static"        # one of lmpcil.studies.settings.EXPERIMENTS
    data = "my/demos"               # a dataset directory or a root holding D1/ and D2/
                                    # (relative to the working directory; default: shipped)
    track = "my/road.json"          # the track file of the data (default: the shipped lap)
    quick = true                    # base sizes: ExperimentSettings.quick() (else the full ones)
    val_laps = "9"                  # epoch selection
    test_laps = "10"                # the reported metrics (5 seeded windows, as the tables)
    eval_plant = "nonlinear"        # or "commonroad" (the demonstrator's car)
    condition = "unseen-road"       # evaluate under a named condition (default: none, the
                                    # test laps as the tables; lmpcil.studies.conditions)
    metric = "imitation_sq"         # the metric REPORT.md plots
    max_points = 5000               # refuse a larger grid (default MAX_POINTS); raise it to
                                    # run one anyway
    allow_overlap = false           # allow training laps that are also val_laps or
                                    # test_laps, and val_laps that are test_laps

    [settings]                      # fixed ExperimentSettings fields for every point
    epochs = 2

    [grid]                          # the cartesian product of these lists is the sweep
    seed = [0, 1, 2]
    lr = [0.03, 0.1, 0.3]
    laps = ["1-2", "3-4"]           # training laps (special key); also "experiment", "data"

Grid keys are ``ExperimentSettings`` fields (``lr``, ``epochs``, ``seed``, ``window_s``, ...)
and the special keys ``laps``, ``experiment``, ``data`` and ``condition`` (a list of names of
:data:`lmpcil.studies.conditions.CONDITIONS`: each point is trained, then evaluated under its
condition on ``test_laps``, ``val_windows`` windows). Each point writes its own run
directory ``DIR/runs/<point>`` in the layout of ``lmpcil train`` (``config.json``,
``checkpoint.pt``, ``metrics.json``, ``loss.png``, ``lap.png``) plus ``row.json``; it is built
in a temporary directory and renamed into place, so a directory that exists is complete.
Size: the grid's point count is known before anything runs. Above :data:`WARN_POINTS` the
sweep warns (``UserWarning`` naming the count) before it starts; above ``max_points`` in
[sweep] (default :data:`MAX_POINTS`) :func:`load_config` refuses it. The laps, the
``ExperimentSettings`` of every point and the disjointness of training, validation and test
laps (unless ``allow_overlap``; test laps where a point is evaluated on them) are checked
before any point runs.

The file is UTF-8 text (:func:`lmpcil._io.read_text`: another encoding is refused, naming
it). Each field has its TOML type: ``quick`` and ``allow_overlap`` booleans (``true``, not
``"no"``), names and paths strings (``condition`` in [sweep] one name: several go in [grid]),
lap texts strings or lap numbers. ``metric`` is one that every point's row holds
(:data:`ROW_METRICS`; under a condition also :data:`CONDITION_METRICS`, else the experiment's
:data:`LEARNED_METRICS`). A [grid] list names each value once (``"1-2"`` and ``"01-02"`` are
the same laps) and a key is given in one table only ([sweep], [settings] or [grid]).
:func:`load_config` refuses anything else with an :class:`InvalidInputError` naming the
file, the table and the field.

A failing point (an infeasible MPC, a diverging loss, a killed worker) gets a row with its
error as ``status`` and never stops the others. ``--resume`` keeps the complete points.

The summary is ``DIR/results.json`` (``{"rows": [...]}``, one row per point: ``point``,
``settings`` (the swept values), ``metrics``, ``seconds``, ``status``; and ``ok``, ``failed``
(counts of points) and ``all_failed``, True when no point succeeded) and ``DIR/REPORT.md``
with a table and ``DIR/sweep.png`` (the metric against the swept field(s), mean and spread
over seeds).

Execution: ``workers=1`` without an address runs in this process and never imports Ray.
Otherwise each point is one Ray task (``num_cpus=1``, one torch thread): a local Ray instance
with ``workers`` CPUs, or the cluster at ``address`` (``ray start --head`` elsewhere, workers
joining it). Ray is the optional extra ``lmpcil[sweep]``.
"""

from __future__ import annotations

import itertools
import json
import math
import time
import tomllib
import traceback
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from .._io import one_thread, read_text, verify_manifest, write_json, write_text
from ..errors import IncompleteOutputError, InvalidInputError, LmpcilError
from .experiments import EXPERIMENTS
from .settings import METRIC_KEYS
from .tables import header

SPECIAL_KEYS = ("laps", "experiment", "data", "condition")
SWEEP_KEYS = (
    "condition",
    "experiment",
    "data",
    "track",
    "quick",
    "val_laps",
    "test_laps",
    "eval_plant",
    "metric",
    "max_points",
    "allow_overlap",
)

#: A grid of more points than this warns before it starts (each point trains a policy: a
#: quick one takes seconds to minutes, so a few hundred points already take hours).
WARN_POINTS = 200
#: A grid of more points than this is refused unless ``max_points`` in [sweep] allows it.
MAX_POINTS = 5000


def _setting_names() -> set[str]:
    from .settings import ExperimentSettings

    return {f.name for f in fields(ExperimentSettings)}


def _type_name(value) -> str:
    """The TOML name of ``value``'s type, for the messages."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__  # dates and times


def _refuse_type(path, where: str, value, accepted: str, hint: str = "") -> None:
    raise InvalidInputError(
        f"sweep config {path}: {where} must be {accepted}, got {_type_name(value)} {value!r}"
        + (f"; {hint}" if hint else "")
    )


def _is_laps(value) -> bool:
    """A lap text (``"1-2"``) or a single lap number; not a boolean, a float or an array."""
    return isinstance(value, str) or (isinstance(value, int) and not isinstance(value, bool))


_LAPS_TYPE = 'a lap text (a string such as "1-2" or "9,10") or one lap number'

#: Every metric a point's row holds (``REPORT.md``'s ``metric``): the window metrics of
#: :func:`lmpcil.studies.evaluation.window_metrics`, the validation loss and the learning rate
#: used; for points evaluated on the test laps (no condition), the learned parameters of the
#: experiment (:data:`LEARNED_METRICS`, :func:`lmpcil.studies.evaluation.learned_values`);
#: for points evaluated under a condition, the metrics
#: :func:`lmpcil.studies.conditions.evaluate_condition` adds (every row has ``infeasible``
#: and ``fallback_steps``: the soft fallback's counts of every closed loop).
ROW_METRICS = (*METRIC_KEYS, "val_loss", "lr_used", "fallback_steps", "infeasible")
CONDITION_METRICS = (
    "max_deviation_m",
    "max_deviation_after_ts_m",
    "start_outside_lane",
    "fallback_windows",
    "left_road",
    "failed_cars",
    "windows_requested",
    "windows",
)
#: The learned parameters in the rows of an experiment's points (none for the others): D1's
#: static cost, and its context cost's static weights (``dbar`` depends on the road ahead).
LEARNED_METRICS: dict[str, tuple[str, ...]] = {
    name: e.learned for name, e in EXPERIMENTS.items() if e.learned
}


#: The [sweep] fields a file leaves out, in the order of a sweep's ``config``.
_SWEEP_DEFAULTS: dict[str, Any] = {
    "experiment": "d1-static",
    "data": None,
    "track": None,
    "quick": True,
    "val_laps": "9",
    "test_laps": "10",
    "eval_plant": "nonlinear",
    "metric": "imitation_sq",
    "condition": None,
    "max_points": MAX_POINTS,
    "allow_overlap": False,
}


def load_config(path: str | Path) -> dict:
    """Read and check a sweep file; returns ``{"sweep", "settings", "grid"}``.

    The file is UTF-8 (:func:`lmpcil._io.read_text`). Every [sweep] field has its TOML type
    (``quick`` and ``allow_overlap`` booleans, ``max_points`` an integer, the laps strings
    or lap numbers, the names strings), ``metric`` is one the rows hold, a [grid] list names
    each value once (laps compared as the laps they denote, ``data`` as the directory), and a
    key is given in one table only.

    Raises
    ------
    InvalidInputError
        Naming the file, the table and the field, and what is accepted.
    DataFormatError
        If the file is not UTF-8 text (naming the encoding it looks like).
    """
    path = Path(path)
    raw = _read_tables(path)
    given = dict(raw.get("sweep", {}))
    sweep = {**_SWEEP_DEFAULTS, **given}
    bad = set(sweep) - set(SWEEP_KEYS)
    if bad:
        raise InvalidInputError(
            f"sweep config {path}: unknown [sweep] key(s) {sorted(bad)}; "
            f"allowed: {list(SWEEP_KEYS)}"
        )
    settings = dict(raw.get("settings", {}))
    grid = dict(raw.get("grid", {}))
    _check_fields(path, settings, grid)
    twice = sorted(set(given) & set(grid))
    if twice:
        raise InvalidInputError(
            f"sweep config {path}: field(s) {twice} are in both [sweep] and [grid] (the grid "
            "would silently override [sweep]); give each in one table"
        )
    _check_types(path, sweep, grid)
    config = {"sweep": sweep, "settings": settings, "grid": grid, "path": str(path)}
    check_size(config)
    conditions = _check_names(path, sweep, grid)
    _check_metric(
        path,
        sweep["metric"],
        list(grid.get("experiment", [sweep["experiment"]])),
        under_condition=conditions != [None],
    )
    if sweep["track"] is not None:
        from ..road import load_track

        load_track(sweep["track"])  # a bad track file fails here, not in every point
        sweep["track"] = str(Path(sweep["track"]).resolve())  # workers may start elsewhere
    _check_laps_and_settings(config)
    _check_duplicates(config)
    return config


def _read_tables(path: Path) -> dict:
    """The TOML tables of the sweep file ``path``: only [sweep], [settings] and [grid], each
    a table (:class:`InvalidInputError` naming the file otherwise)."""
    if not path.is_file():
        raise InvalidInputError(f"sweep config {path} does not exist")
    try:
        text = read_text(path, "sweep config")
    except OSError as exc:
        raise InvalidInputError(
            f"sweep config {path} cannot be read ({exc.strerror or exc}); check its permissions"
        ) from exc
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"sweep config {path} is not valid TOML: {exc}") from exc
    unknown = set(raw) - {"sweep", "settings", "grid"}
    if unknown:
        raise InvalidInputError(
            f"sweep config {path}: unknown table(s) {sorted(unknown)}; "
            "expected [sweep], [settings], [grid]"
        )
    for table, value in raw.items():
        if not isinstance(value, dict):
            _refuse_type(path, table, value, f"a table ([{table}] on a line of its own)")
    return raw


def _check_fields(path, settings: dict, grid: dict) -> None:
    """Every [settings] key an ``ExperimentSettings`` field, every [grid] key one or a special
    key, and every [grid] entry a non-empty list (at least one)."""
    names = _setting_names()
    for table, keys, allowed in (
        ("settings", settings, names),
        ("grid", grid, names | set(SPECIAL_KEYS)),
    ):
        unknown_fields = sorted(set(keys) - allowed)
        if unknown_fields:
            raise InvalidInputError(
                f"sweep config {path}: [{table}] has unknown field(s) "
                f"{unknown_fields};"
                f" ExperimentSettings fields are {sorted(names)}"
                + (
                    f" (and the [grid] keys {list(SPECIAL_KEYS)})"
                    if table == "grid"
                    else f"; {sorted(set(unknown_fields) & set(SPECIAL_KEYS))} go in [grid]"
                    if set(unknown_fields) & set(SPECIAL_KEYS)
                    else ""
                )
            )
    if not grid:
        raise InvalidInputError(f"sweep config {path}: [grid] is empty; give at least one list")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise InvalidInputError(
                f"sweep config {path}: [grid] {k} must be a non-empty list, got {v!r}"
            )


def _check_names(path, sweep: dict, grid: dict) -> list:
    """The experiments, the evaluation plant and the conditions named exist (a condition's
    road files too; one that changes the car needs the CommonRoad plant); returns the
    conditions (``[None]``: none)."""
    from ..vehicle import PLANTS
    from .conditions import get_condition, road_files
    from .settings import EXPERIMENTS

    for kind in grid.get("experiment", [sweep["experiment"]]):
        if kind not in EXPERIMENTS:
            raise InvalidInputError(
                f"sweep config {path}: unknown experiment {kind!r}; expected one of {EXPERIMENTS}"
            )
    if sweep["eval_plant"] not in PLANTS:
        raise InvalidInputError(
            f"sweep config {path}: [sweep] eval_plant must be one of {PLANTS}, got "
            f"{sweep['eval_plant']!r}"
        )
    conditions = grid.get("condition", [sweep["condition"]])
    for name in conditions:
        if name is None:
            continue
        try:
            cond = get_condition(name)
        except InvalidInputError as exc:
            raise InvalidInputError(f"sweep config {path}: {exc}") from exc
        if cond.road is not None:
            road_files(cond.road)
        if cond.changes_car and sweep["eval_plant"] != "commonroad":
            raise InvalidInputError(
                f"sweep config {path}: condition {name!r} changes the demonstrator's car; "
                f'set eval_plant = "commonroad" in [sweep]'
            )  # (the other conditions run on the sweep's eval_plant)
    return conditions


def _check_types(path, sweep: dict, grid: dict) -> None:
    """Every [sweep] field and every special [grid] entry of its TOML type, before any is
    used (a list where a name belongs, a string where a boolean belongs)."""
    for key in ("quick", "allow_overlap"):
        if not isinstance(sweep[key], bool):
            _refuse_type(
                path, f"[sweep] {key}", sweep[key], "true or false (a TOML boolean, no quotes)"
            )
    mp = sweep["max_points"]
    if isinstance(mp, bool) or not isinstance(mp, int) or mp < 1:
        raise InvalidInputError(
            f"sweep config {path}: [sweep] max_points must be an integer >= 1, got {mp!r}"
        )
    for key in ("experiment", "eval_plant", "metric"):
        if not isinstance(sweep[key], str):
            _refuse_type(path, f"[sweep] {key}", sweep[key], "a name (a string)")
    if sweep["condition"] is not None and not isinstance(sweep["condition"], str):
        _refuse_type(
            path,
            "[sweep] condition",
            sweep["condition"],
            "the name of one condition (a string)",
            "to evaluate under several, list them in [grid] as condition = [...]",
        )
    for key in ("data", "track"):
        if sweep[key] is not None and not isinstance(sweep[key], str):
            _refuse_type(path, f"[sweep] {key}", sweep[key], "a file or directory name (a string)")
    for key in ("val_laps", "test_laps"):
        if not _is_laps(sweep[key]):
            _refuse_type(path, f"[sweep] {key}", sweep[key], _LAPS_TYPE)
    accepted = {
        "experiment": "experiment names (strings)",
        "condition": "condition names (strings)",
        "data": "directory names (strings)",
        "laps": 'lap texts (strings such as "1-2") or lap numbers',
    }
    for key, what in accepted.items():
        for i, v in enumerate(grid.get(key, [])):
            if not (_is_laps(v) if key == "laps" else isinstance(v, str)):
                _refuse_type(path, f"[grid] {key} entry {i + 1}", v, f"one of {what}")


def _row_metrics(kind: str, under_condition: bool) -> tuple[str, ...]:
    """The metrics in the row of a point of experiment ``kind``."""
    extra = CONDITION_METRICS if under_condition else LEARNED_METRICS.get(kind, ())
    return (*ROW_METRICS, *extra)


def _check_metric(path, metric: str, kinds: list[str], under_condition: bool) -> None:
    """Refuse a ``metric`` that the rows of some point would not hold (a misspelt name would
    give REPORT.md a column of ``-``), listing the metrics every point's row holds."""
    held = {kind: _row_metrics(kind, under_condition) for kind in kinds}
    common = [m for m in held[kinds[0]] if all(m in h for h in held.values())]
    if metric in common:
        return
    lacking = [kind for kind, h in held.items() if metric not in h]
    if metric in CONDITION_METRICS and not under_condition:
        why = "is measured only under a condition; set condition in [sweep] or [grid], or"
    elif metric in CONDITION_METRICS or any(metric in ms for ms in LEARNED_METRICS.values()):
        shown = ", ".join(lacking)
        why = (
            f"is not in the rows of experiment(s) {shown}"
            + (" (a learned parameter: only without a condition)" if under_condition else "")
            + "; drop them from the sweep, or"
        )
    else:
        why = "is not a metric of the rows;"
    raise InvalidInputError(
        f"sweep config {path}: [sweep] metric {metric!r} {why} choose one of {', '.join(common)}"
    )


def _same(key: str, value):
    """What a [grid] value denotes, for finding repeated points: the laps as their sorted
    numbers, a data directory resolved, anything else itself."""
    from .settings import parse_laps

    if key == "laps":
        return tuple(sorted(parse_laps(str(value))))
    if key == "data":
        return str(Path(value).expanduser().resolve())
    return value


def _check_duplicates(config: dict) -> None:
    """Refuse a [grid] list naming the same value twice (every point with it would run again):
    ``"1-2"`` and ``"01-02"`` are the same laps, ``1`` and ``1.0`` the same number."""
    path = config.get("path", "")
    for key, values in config["grid"].items():
        seen: dict = {}
        for v in values:
            seen.setdefault(_same(key, v), []).append(v)
        repeated = [vs for vs in seen.values() if len(vs) > 1]
        if repeated:
            what = "; ".join(
                " and ".join(repr(v) for v in vs)
                + (f" are the same laps {list(_same(key, vs[0]))}" if key == "laps" else "")
                + (f" are the same directory {_same(key, vs[0])}" if key == "data" else "")
                for vs in repeated
            )
            raise InvalidInputError(
                f"sweep config {path}: [grid] {key} names the same value more than once "
                f"({what}); every point with it would run again: give each value once"
            )


def grid_size(config: dict) -> int:
    """The number of points of the grid (the product of its lists' lengths, not expanded)."""
    return math.prod(len(v) for v in config["grid"].values())


def check_size(config: dict) -> int:
    """The grid's point count; :class:`InvalidInputError` above ``max_points`` in [sweep]
    (default :data:`MAX_POINTS`)."""
    n = grid_size(config)
    cap = config["sweep"].get("max_points", MAX_POINTS)
    if n > cap:
        dims = " x ".join(f"{k}: {len(v)}" for k, v in config["grid"].items())
        raise InvalidInputError(
            f"sweep config {config.get('path', '')}: the grid has {n} points ({dims}), more "
            f"than max_points = {cap}; make the grid smaller, or set max_points = {n} in "
            "[sweep] to run it anyway"
        )
    return n


def _check_laps_and_settings(config: dict) -> None:
    """Before any point runs: every lap text reads, training laps are neither validation
    laps nor test laps and validation laps are not test laps (unless ``allow_overlap``; the
    test laps only where a point is evaluated on them: not under a condition on another
    road), and the ``ExperimentSettings`` of every point are valid."""
    from .conditions import get_condition
    from .settings import ExperimentSettings, check_laps, parse_laps

    sweep, grid, path = config["sweep"], config["grid"], config.get("path", "")

    def laps_of(text, where: str) -> list[int]:
        try:
            return parse_laps(str(text))
        except InvalidInputError as exc:
            raise InvalidInputError(f"sweep config {path}: {where}: {exc}") from exc

    allow = bool(sweep.get("allow_overlap", False))
    hint = "choose other laps, or set allow_overlap = true in [sweep]"
    val = laps_of(sweep["val_laps"], "[sweep] val_laps")
    test = laps_of(sweep["test_laps"], "[sweep] test_laps")
    on_test = not allow and any(
        c is None or get_condition(c).road is None
        for c in grid.get("condition", [sweep["condition"]])
    )
    both = sorted(set(val) & set(test)) if on_test else []
    if both:
        raise InvalidInputError(
            f"sweep config {path}: lap(s) {both} are both [sweep] val_laps {val} and "
            f"test_laps {test}: the epoch would be selected on the laps the metrics are "
            f"reported on; {hint}"
        )
    for text in grid.get("laps", ["1-2"]):
        train = laps_of(text, "[grid] laps")
        try:
            check_laps(train, val, allow_overlap=allow, hint=hint)
        except InvalidInputError as exc:
            raise InvalidInputError(f"sweep config {path}: [grid] laps {text!r}: {exc}") from exc
        both = sorted(set(train) & set(test)) if on_test else []
        if both:
            raise InvalidInputError(
                f"sweep config {path}: [grid] laps {text!r}: lap(s) {both} are both training "
                f"laps {train} and [sweep] test_laps {test}: the metrics would be measured on "
                f"the training data; {hint}"
            )
    names = _setting_names()
    twice = sorted(set(config["settings"]) & set(grid))
    if twice:
        raise InvalidInputError(
            f"sweep config {path}: field(s) {twice} are in both [settings] and [grid]; "
            "give each in one table"
        )
    keys = [k for k in grid if k in names]
    base = ExperimentSettings.quick() if sweep["quick"] else ExperimentSettings()
    for combo in itertools.product(*(grid[k] for k in keys)):
        values = dict(zip(keys, combo, strict=True))
        try:
            replace(base, **{**config["settings"], **values})
        except (InvalidInputError, TypeError) as exc:
            where = ", ".join(f"{k}={v!r}" for k, v in values.items())
            raise InvalidInputError(
                f"sweep config {path}: the settings"
                f"{' of the grid point ' + where if where else ''} are invalid: {exc}"
            ) from exc


def grid_points(config: dict) -> list[dict]:
    """The points of the grid, in a fixed order: ``{"index", "name", "values"}``."""
    grid = config["grid"]
    keys = list(grid)
    points = []
    for i, combo in enumerate(itertools.product(*(grid[k] for k in keys))):
        values = dict(zip(keys, combo, strict=True))
        label = "_".join(f"{k}={v}" for k, v in values.items())
        safe = "".join(c if c.isalnum() or c in "=-_." else "-" for c in label)
        points.append({"index": i, "name": f"{i:03d}_{safe}"[:120], "values": values})
    return points


def _check_tracks(config: dict) -> None:
    """Refuse, before any point runs, data recorded on another road than the sweep's track
    (data that cannot be loaded is left to its points, which record the error)."""
    from ..human import SHIPPED_DEMOS, check_dataset_track, dataset_dir, load_dataset
    from ..road import load_track

    sweep, grid = config["sweep"], config["grid"]
    track = load_track(sweep["track"])
    for data in grid.get("data", [sweep["data"]]):
        for kind in grid.get("experiment", [sweep["experiment"]]):
            try:
                ds = load_dataset(dataset_dir(SHIPPED_DEMOS if data is None else data, kind))
            except LmpcilError:
                continue
            try:
                check_dataset_track(ds, track)
            except InvalidInputError as exc:
                raise InvalidInputError(f"sweep config {config['path']}: {exc}") from exc


@one_thread()
def run_point(config: dict, point: dict, runs_dir: str | Path) -> dict:
    """Train and evaluate one grid point into ``runs_dir/<name>`` (atomically); its row."""
    from ..human import dataset_dir, load_dataset
    from ..road import load_track
    from .runs import save_run
    from .settings import ExperimentSettings, parse_laps
    from .training import train_experiment

    sweep, values = config["sweep"], dict(point["values"])
    kind = values.pop("experiment", sweep["experiment"])
    data = values.pop("data", sweep["data"])
    if data is None:
        from ..human import SHIPPED_DEMOS

        data = SHIPPED_DEMOS
    laps = values.pop("laps", "1-2")
    condition = values.pop("condition", sweep.get("condition"))
    base = ExperimentSettings.quick() if sweep["quick"] else ExperimentSettings()
    row = {
        "index": point["index"],
        "point": point["name"],
        "settings": point["values"],
        "metrics": None,
        "seconds": None,
        "status": "ok",
    }
    t0 = time.perf_counter()
    final = Path(runs_dir) / point["name"]
    try:
        settings = replace(base, **config["settings"], **values)
        track = load_track(sweep["track"])
        ddir = dataset_dir(data, kind)
        ds = load_dataset(ddir)
        train_laps, val_laps = parse_laps(str(laps)), parse_laps(str(sweep["val_laps"]))
        test_laps = parse_laps(str(sweep["test_laps"]))
        res = train_experiment(
            kind,
            ds,
            train_laps,
            val_laps,
            settings,
            track,
            progress=False,
            allow_overlap=bool(sweep.get("allow_overlap", False)),
        )
        loss = res["history"].val_loss[res["history"].best_epoch]
        if not math.isfinite(loss):
            raise LmpcilError(f"training diverged (validation loss {loss})")
        metrics, human = _evaluate_point(
            res["policy"], kind, condition, ds, test_laps, settings, track, sweep["eval_plant"]
        )
        metrics = {**metrics, "val_loss": loss, "lr_used": res["lr"]}
        row.update(metrics=metrics, seconds=time.perf_counter() - t0)
        save_run(  # all or nothing, row.json inside its manifest; replaces a stale point
            final,
            kind,
            str(ddir),
            train_laps,
            val_laps,
            settings,
            res,
            {"policy": metrics, "human": human},
            track,
            overwrite=True,
            extra_json={"row.json": row},
        )
    except Exception as exc:  # noqa: BLE001 - a failing point is a result, not a crash
        row.update(
            status=f"failed: {type(exc).__name__}: {exc}"[:500],
            seconds=time.perf_counter() - t0,
            traceback=traceback.format_exc(limit=5)[-2000:],
        )
    return row


def _evaluate_point(policy, kind: str, condition, ds, test_laps, settings, track, plant: str):
    """The metrics of a point's trained ``policy`` and of the human: on the ``test_laps``
    (:func:`~lmpcil.studies.evaluation.evaluate`), or under ``condition``
    (:func:`~lmpcil.studies.conditions.evaluate_condition`, ``val_windows`` windows)."""
    if condition is None:
        from .evaluation import evaluate

        return evaluate(policy, ds, test_laps, settings, track, with_laps=False, plant=plant)
    from .conditions import evaluate_condition

    return evaluate_condition(
        policy,
        kind,
        condition,
        ds,
        track,
        settings,
        laps=test_laps,
        windows=settings.val_windows,
        plant=plant,
    )


def _complete_row(runs_dir: Path, point: dict) -> dict | None:
    """The row of a finished point (its run directory complete: the manifest checks and lists
    ``row.json``), or None: the point runs again."""
    path = runs_dir / point["name"]
    try:
        verify_manifest(path, kind="train", required=("row.json",))
        return json.loads((path / "row.json").read_text(encoding="utf-8"))
    except (IncompleteOutputError, json.JSONDecodeError, OSError):
        return None


def run_sweep(
    config: dict | str | Path,
    out: str | Path,
    workers: int = 1,
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Run every point of the sweep (see the module docstring); returns ``{"rows": [...],
    "ok": n, "failed": n, "all_failed": bool, ...}`` (``all_failed``: no point succeeded; the
    CLI exits non-zero then).

    Raises :class:`InvalidInputError` if ``out`` holds runs and ``resume`` is False, or the
    grid has more than ``max_points`` points; warns before starting a grid of more than
    :data:`WARN_POINTS`.
    """
    if not isinstance(config, dict):
        config = load_config(config)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidInputError(f"workers must be an integer >= 1, got {workers!r}")
    out = Path(out)
    runs_dir = out / "runs"
    if runs_dir.exists() and any(runs_dir.iterdir()) and not resume:
        raise InvalidInputError(
            f"{runs_dir} already holds runs; pass --resume to keep the "
            "complete ones, or choose another --out"
        )
    n_points = check_size(config)
    _check_tracks(config)
    runs_dir.mkdir(parents=True, exist_ok=True)
    points = grid_points(config)
    rows, todo = _kept_rows(runs_dir, points, resume)
    if n_points > WARN_POINTS:
        warnings.warn(
            f"sweep {config.get('path', '')}: {n_points} points ({len(todo)} to run, "
            f"{workers} worker(s)), more than WARN_POINTS = {WARN_POINTS}; each point trains "
            "a policy, so this may run for many hours (the progress bar's ETA tells after "
            "the first points)",
            UserWarning,
            stacklevel=2,
        )
    t0 = time.perf_counter()
    backend = _run_points(config, todo, runs_dir, rows, len(points), workers, address, progress)
    ordered = [rows[p["index"]] for p in points]
    n_ok = sum(r["status"] == "ok" for r in ordered)
    result = {
        "rows": ordered,
        "ok": n_ok,
        "failed": len(ordered) - n_ok,
        "all_failed": bool(ordered) and n_ok == 0,
        "backend": backend,
        "workers": workers,
        "wall_s": time.perf_counter() - t0,
        "config": config,
    }
    _plot(config, ordered, out / "sweep.png")  # first: the likeliest to fail
    write_json(out / "results.json", result)
    write_text(out / "REPORT.md", report_markdown(config, result))
    return result


def _kept_rows(runs_dir: Path, points: list[dict], resume: bool) -> tuple[dict, list[dict]]:
    """The rows of the points already complete and ok (with ``resume``; by index) and the
    points still to run."""
    rows: dict[int, dict] = {}
    todo = []
    for p in points:
        kept = _complete_row(runs_dir, p) if resume else None
        if kept is not None and kept.get("status") == "ok":
            rows[p["index"]] = kept
        else:
            todo.append(p)
    return rows, todo


def _failed_row(point: dict, error) -> dict:
    """The row of a point whose task failed outside :func:`run_point` (a killed worker)."""
    return {
        "index": point["index"],
        "point": point["name"],
        "settings": point["values"],
        "metrics": None,
        "seconds": None,
        "status": f"failed: {error}"[:500],
    }


def _run_points(
    config: dict,
    todo: list[dict],
    runs_dir: Path,
    rows: dict,
    total: int,
    workers: int,
    address: str | None,
    progress: bool,
) -> str:
    """Run the points ``todo`` (:func:`run_point`, on the executor of ``workers`` and
    ``address``), adding their rows to ``rows`` as they finish, with a progress bar over all
    ``total`` points; returns the backend's name."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=len(rows), desc="lmpcil sweep", unit="point")
    counts = {"running": 0, "finished": len(rows), "failed": 0}

    def record(row):
        rows[row["index"]] = row
        counts["finished" if row["status"] == "ok" else "failed"] += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(counts)

    backend = "in-process"
    if todo:
        from .parallel import Executor, TaskFailure

        with Executor(workers, address, name="lmpcil sweep") as ex:
            backend = ex.backend
            slots = 1 if ex.backend.startswith("in-process") else workers
            counts["running"] = min(len(todo), slots)
            finished = [0]

            def done(i, row):
                if isinstance(row, TaskFailure):  # e.g. a killed worker
                    row = _failed_row(todo[i], row.error)
                finished[0] += 1
                counts["running"] = min(slots, len(todo) - finished[0])
                record(row)

            ex.map(
                [(run_point, (config, p, str(runs_dir)), {}) for p in todo],
                capture=True,
                on_result=done,
            )
        counts["running"] = 0
    if bar is not None:
        bar.close()
    return backend


def _group(config: dict, rows: list[dict]):
    """Rows grouped by the swept values other than ``seed``: ``{label: [metric values]}``."""
    metric = config["sweep"]["metric"]
    keys = [k for k in config["grid"] if k != "seed"]
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        key = tuple(r["settings"][k] for k in keys)
        if r["status"] == "ok" and r["metrics"] and metric in r["metrics"]:
            groups.setdefault(key, []).append(float(r["metrics"][metric]))
        else:
            groups.setdefault(key, [])
    return keys, groups


def _plot(config: dict, rows: list[dict], path: Path) -> None:
    import numpy as np
    from matplotlib.figure import Figure

    from ..plots import save_figure

    metric = config["sweep"]["metric"]
    keys, groups = _group(config, rows)
    fig = Figure(figsize=(6.5, 3.8), constrained_layout=True)
    ax = fig.subplots()
    if len(keys) == 2 and all(isinstance(g[0], (int, float)) for g in groups):
        # first swept field on the x axis, one line per value of the second
        for j, second in enumerate(dict.fromkeys(g[1] for g in groups)):
            sub = [(g[0], v) for g, v in groups.items() if g[1] == second]
            xs = [x for x, _ in sub]
            color = f"C{j % 10}"
            for x, v in sub:
                ax.scatter([x] * len(v), v, s=14, color=color, alpha=0.5, zorder=2)
            ax.plot(
                xs,
                [np.mean(v) if v else np.nan for _, v in sub],
                marker="o",
                color=color,
                label=f"{keys[1]}={second}: mean over seeds",
                zorder=3,
            )
            ax.fill_between(
                xs,
                [min(v) if v else np.nan for _, v in sub],
                [max(v) if v else np.nan for _, v in sub],
                color=color,
                alpha=0.12,
            )
        ax.set_xlabel(keys[0])
        xs_all = [g[0] for g in groups]
        if all(x > 0 for x in xs_all) and max(xs_all) / min(xs_all) > 20:
            ax.set_xscale("log")
        ax.set_ylabel(metric)
        ax.set_title(f"sweep: {metric} ({len(rows)} points; bands: min-max over seeds)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        save_figure(fig, path)
        return
    labels = [", ".join(f"{k}={v}" for k, v in zip(keys, g, strict=True)) or "all" for g in groups]
    numeric = len(keys) == 1 and all(isinstance(g[0], (int, float)) for g in groups)
    xs = [g[0] for g in groups] if numeric else list(range(len(groups)))
    means = [np.mean(v) if v else np.nan for v in groups.values()]
    lo = [min(v) if v else np.nan for v in groups.values()]
    hi = [max(v) if v else np.nan for v in groups.values()]
    for x, v in zip(xs, groups.values(), strict=True):
        ax.scatter([x] * len(v), v, s=14, color="0.6", zorder=2)
    ax.plot(xs, means, marker="o", color="C0", label="mean over seeds", zorder=3)
    ax.fill_between(xs, lo, hi, color="C0", alpha=0.15, label="min-max over seeds")
    if numeric:
        ax.set_xlabel(keys[0])
        if all(x > 0 for x in xs) and max(xs) / min(xs) > 20:
            ax.set_xscale("log")
    else:
        ax.set_xticks(xs, labels, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(metric)
    ax.set_title(f"sweep: {metric} ({len(rows)} points)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def report_markdown(config: dict, result: dict) -> str:
    """REPORT.md of a sweep: the rows, the failures, the mean and spread per group."""
    import numpy as np

    metric = config["sweep"]["metric"]
    rows = result["rows"]
    swept = list(config["grid"])
    n_ok = sum(r["status"] == "ok" for r in rows)
    lines = [
        f"# Sweep `{config.get('path', '')}`",
        "",
        f"{len(rows)} points ({n_ok} ok, {len(rows) - n_ok} failed), "
        f"{result['backend']}, wall time {result['wall_s']:.0f} s. Experiment "
        f"`{config['sweep']['experiment']}`, evaluated on laps "
        f"{config['sweep']['test_laps']} ({config['sweep']['eval_plant']} plant).",
        "",
        *(
            ["**Every point failed**: no result; the statuses below say why.", ""]
            if rows and n_ok == 0
            else []
        ),
        *header("point", *swept, metric, "val loss", "s", "status"),
    ]
    for r in rows:
        m = r["metrics"] or {}
        val = m.get(metric)
        lines.append(
            f"| {r['point'][:3]} | "
            + " | ".join(str(r["settings"][k]) for k in swept)
            + f" | {'-' if val is None else f'{val:.4g}'} | "
            f"{'-' if 'val_loss' not in m else format(m['val_loss'], '.4g')} | "
            f"{'-' if r['seconds'] is None else format(r['seconds'], '.0f')} | "
            f"{r['status']} |"
        )
    keys, groups = _group(config, rows)
    if "seed" in config["grid"]:
        lines += [
            "",
            f"Mean and sample standard deviation of {metric} over seeds:",
            "",
            *header(*(keys or ["all"]), "mean", "sd", "seeds ok"),
        ]
        for g, v in groups.items():
            sd = float(np.std(v, ddof=1)) if len(v) > 1 else float("nan")
            mean = f"{np.mean(v):.4g}" if v else "-"
            lines.append(
                "| "
                + (" | ".join(str(x) for x in g) or "all")
                + f" | {mean} | {sd:.2g} | {len(v)} |"
            )
    lines += ["", "![sweep](sweep.png)", ""]
    return "\n".join(lines)


__all__ = [
    "CONDITION_METRICS",
    "LEARNED_METRICS",
    "MAX_POINTS",
    "ROW_METRICS",
    "WARN_POINTS",
    "check_size",
    "grid_points",
    "grid_size",
    "load_config",
    "report_markdown",
    "run_point",
    "run_sweep",
]
