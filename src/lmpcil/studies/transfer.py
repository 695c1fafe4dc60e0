"""Intent that transfers between cars: policies trained on car A drive car B (``reproduce``'s
transfer section).

The policies are trained on the shipped demonstrations, driven by CommonRoad's vehicle 1
(car A, the multi-body model), and drive each car B of :data:`TRANSFER_CARS`: CommonRoad's
vehicles 2 (BMW 320i) and 3 (VW Vanagon), each on its own multi-body model, and the Pacejka
plant (:class:`~lmpcil.vehicle.NonlinearPlant` of ``VehicleParams()``: softer tires, a steering
lag), against the same driver's demonstrations on that car (``data/transfer/<car>``: ``lmpcil
demos generate --vehicle K`` or ``--plant nonlinear``, the shipped seed; laps 1, 2 and 10
shipped). The MPC policies of the section are trained with the MPC's model at car A's known
parameters (:func:`~lmpcil.vehicle.resolve_mpc_model` ``"auto"``:
:func:`~lmpcil.vehicle.car_of_commonroad` ``(1)``), and drive car B with that model

* ``"A"``: left at car A's,
* ``"B-known"``: switched to the known parameters of car B (``"auto"`` of car B's data:
  ``car_of_commonroad(K)``, or the Pacejka plant's ``VehicleParams()``),
* ``"B-identified"``: switched to car B's linear-tire bicycle identified from one lap of its
  own demonstrations (:func:`~lmpcil.vehicle.identify`, lap :data:`IDENTIFY_LAPS`, held-out
  report on :data:`IDENTIFY_VAL_LAPS`, start and prior car A's model);

BC, BC + BCO and BCO (networks: no model to switch) and SL (the supervised indirect
controller, learned from the data alone, with each of the three models) beside them, and D2's
MPC-BCO of the main tables (the paper's model, ``VehicleParams()``) as it is. Every row's
imitation is against the demonstrations of the car it drives.

This module holds the section's cars, rows and verdicts; its tasks run in
:mod:`lmpcil.studies.reproduction`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from .._io import shipped
from ..errors import InvalidInputError
from ..vehicle import VehicleParams, identify, resolve_mpc_model
from ..vehicle.carfile import params_dict

#: Car A, which drove the training demonstrations, and the cars B of the section.
SOURCE_CAR = "vehicle1"
TRANSFER_CARS = ("vehicle2", "vehicle3", "pacejka")
#: The shipped demonstrations of the same driver on each car B (``<car>/D1``, ``D2``).
TRANSFER_ROOT = shipped("transfer")
#: The lap of car B's demonstrations its model is identified from, and the held-out lap of
#: the identification's report.
IDENTIFY_LAPS, IDENTIFY_VAL_LAPS = [1], [2]
#: The run keys of :data:`~lmpcil.studies.reproduction.REPRO_RUNS` trained again with car A's
#: known model for the section, per dataset.
TRANSFER_RUNS = {"D1": "mpc_bco", "D2": "d2_mpc_bco"}
#: The networks of D1 evaluated on each car as they are (run keys of the main tables).
NETWORKS = ("bc", "bc_bco", "bco")
#: The MPC models of the section's rows.
MODELS = ("A", "B-known", "B-identified")
#: The models SL (whose target is learned from the data alone) drives car B with.
SL_MODELS = MODELS


def car_root(car: str) -> Path:
    """The shipped demonstrations (``D1/``, ``D2/``) of the same driver on car B ``car``."""
    if car not in TRANSFER_CARS:
        raise InvalidInputError(f"unknown car {car!r}; the section's are {TRANSFER_CARS}")
    return TRANSFER_ROOT / car


def model_a(meta: Any) -> tuple[VehicleParams, dict]:
    """Car A's known model: the car the training data's ``meta.json`` names."""
    return resolve_mpc_model("auto", meta=meta)


def identified_model(dataset: Any, start: VehicleParams, name: str) -> tuple[VehicleParams, dict]:
    """Car B's linear-tire bicycle identified from lap :data:`IDENTIFY_LAPS` of ``dataset``
    (its own demonstrations), from ``start``; the parameters and their record (with the
    identification's held-out prediction RMS)."""
    res = identify(
        dataset,
        IDENTIFY_LAPS,
        val_laps=IDENTIFY_VAL_LAPS,
        model="linear-bicycle",
        start=start,
        name=name,
    )
    rec = {
        "name": res.car.name,
        "params": params_dict(res.car.params),
        "laps": list(IDENTIFY_LAPS),
        "val_laps": list(IDENTIFY_VAL_LAPS),
        "fitted": list(res.report["fitted"]),
        "prediction_rms": res.report.get("prediction_rms"),
    }
    return res.car.params, rec


def transfer_models(meta_a: Any, datasets: dict) -> dict:
    """Every MPC model of the section: ``{"A": (params, record), car: {"B-known": ..., dataset
    name: {"B-identified": ...}}}`` for each car of :data:`TRANSFER_CARS`;
    ``datasets[car][name]`` is that car's dataset ``name`` (its ``meta.json`` names the car)."""
    a_params, a_rec = model_a(meta_a)
    out: dict = {"A": (a_params, a_rec)}
    for car, sets in datasets.items():
        params, rec = resolve_mpc_model("auto", meta=sets["D2"])
        out[car] = {"B-known": (params, rec)}
        for name, ds in sets.items():
            label = f"identified from {car}'s {name} lap {IDENTIFY_LAPS[0]}"
            out[car][name] = {"B-identified": identified_model(ds, replace(a_params), label)}
    return out


def model_of(models: dict, car: str, name: str, which: str) -> VehicleParams:
    """The parameters of model ``which`` (:data:`MODELS`) for ``car``'s dataset ``name``."""
    if which == "A" or car == SOURCE_CAR:
        return models["A"][0]
    if which == "B-known":
        return models[car]["B-known"][0]
    return models[car][name]["B-identified"][0]


def model_records(models: dict) -> dict:
    """The records of :func:`transfer_models` (JSON data for ``results.json``)."""
    out: dict = {"A": models["A"][1]}
    for car in TRANSFER_CARS:
        m = models[car]
        out[car] = {
            "B-known": m["B-known"][1],
            **{f"{n}: B-identified": m[n]["B-identified"][1] for n in m if n != "B-known"},
        }
    return out


def transfer_plants(track: Any) -> dict:
    """Which car each of the section's columns drives: ``{car: describe()}`` of the plant its
    demonstrations' ``meta.json`` names (car A's: the shipped data's)."""
    from ..human import SHIPPED_DEMOS, load_dataset
    from ..vehicle import plant_from_record
    from ..vehicle.plant import describe_record

    out = {}
    for car in (SOURCE_CAR, *TRANSFER_CARS):
        root = SHIPPED_DEMOS if car == SOURCE_CAR else car_root(car)
        meta = load_dataset(root / "D2").meta
        out[car] = describe_record(plant_from_record(meta["plant"], track))
    return out


def transfer_rows() -> list[tuple[str, str, str, str, str]]:
    """Every evaluation of the section: ``(car, dataset, row key, policy source, model)``.

    ``policy source``: ``"t:KEY"`` a run of :data:`TRANSFER_RUNS` (car A's model), ``"sl"``
    the SL start of D2, or a run key of the main tables; ``model`` one of :data:`MODELS` or
    ``"own"`` (a network, or a policy with the model it was trained with)."""
    rows: list[tuple[str, str, str, str, str]] = []
    for car in (SOURCE_CAR, *TRANSFER_CARS):
        on_a = car == SOURCE_CAR
        models = ("A",) if on_a else MODELS
        rows += [(car, "D1", f"mpc_bco:{m}", f"t:{TRANSFER_RUNS['D1']}", m) for m in models]
        if not on_a:  # on car A the networks are Table 2's
            rows += [(car, "D1", k, k, "own") for k in NETWORKS]
        rows += [(car, "D2", f"mpc_bco:{m}", f"t:{TRANSFER_RUNS['D2']}", m) for m in models]
        rows += [(car, "D2", f"sl:{m}", "sl", m) for m in (("A",) if on_a else SL_MODELS)]
        if not on_a:
            rows.append((car, "D2", "mpc_bco_paper", "d2_mpc_bco", "own"))
    return rows


def _mean(v: Any) -> float:
    return float(v["mean"]) if isinstance(v, dict) else float(v)


def transfer_verdicts(tr: dict, metric: str = "imitation_sq") -> list[dict]:
    """The issue's criteria on the aggregated section ``tr`` (``results["transfer"]``), per car
    B: D2's MPC-BCO with the model switched to B (known, identified) at most SL's imitation on
    B (SL with the model left at A) and at least 2x better than with the model left at A; every
    D1 MPC policy within 1.5x of its own imitation on car A (the networks' ratios reported,
    ``holds`` None); no lane violation of an MPC row."""
    out: list[dict] = []
    a = tr.get(SOURCE_CAR)
    if a is None:  # the section did not run
        return out
    own_a = {"mpc_bco": _mean(a["D1"]["mpc_bco:A"][metric])}
    own_a.update({k: _mean(a["D1"][k][metric]) for k in NETWORKS})
    for name in TRANSFER_CARS:
        if name not in tr:
            continue
        car = tr[name]
        d2 = car["D2"]
        at_a, sl = _mean(d2["mpc_bco:A"][metric]), _mean(d2["sl:A"][metric])
        for m in ("B-known", "B-identified"):
            v = _mean(d2[f"mpc_bco:{m}"][metric])
            out.append(
                {
                    "car": name,
                    "what": f"D2 MPC-BCO, model {m}: <= SL's (model A) and <= half of model A's",
                    "value": v,
                    "sl": sl,
                    "model_a": at_a,
                    "holds": bool(v <= sl and 2.0 * v <= at_a),
                }
            )
        d1_rows = [(f"mpc_bco:{m}", f"D1 MPC-BCO, model {m}", "mpc_bco") for m in MODELS]
        d1_rows += [(k, f"D1 {k} (a network: reported, no criterion)", k) for k in NETWORKS]
        for key, what, own in d1_rows:
            v, ref = _mean(car["D1"][key][metric]), own_a[own]
            out.append(
                {
                    "car": name,
                    "what": f"{what}: within 1.5x of its imitation on car A",
                    "value": v,
                    "on_a": ref,
                    "ratio": v / ref if ref > 0 else float("inf"),
                    "holds": bool(v <= 1.5 * ref) if own == "mpc_bco" else None,
                }
            )
        viol = max(
            _mean(r["safety_violations"])
            for ds in ("D1", "D2")
            for key, r in car[ds].items()
            if key.startswith(("mpc_bco", "sl"))
        )
        out.append(
            {"car": name, "what": "MPC rows: lane violations", "value": viol, "holds": viol == 0}
        )
    return out


#: The section's rows in the report, in order, with their labels.
ROW_LABELS = {
    "D1": (
        ("mpc_bco:A", "MPC-BCO, model A"),
        ("mpc_bco:B-known", "MPC-BCO, model B known"),
        ("mpc_bco:B-identified", "MPC-BCO, model B identified"),
        ("bc", "BC"),
        ("bc_bco", "BC + BCO"),
        ("bco", "BCO"),
    ),
    "D2": (
        ("mpc_bco:A", "MPC-BCO, model A"),
        ("mpc_bco:B-known", "MPC-BCO, model B known"),
        ("mpc_bco:B-identified", "MPC-BCO, model B identified"),
        ("sl:A", "SL, model A"),
        ("sl:B-known", "SL, model B known"),
        ("sl:B-identified", "SL, model B identified"),
        ("mpc_bco_paper", "MPC-BCO of the main tables (paper's model)"),
    ),
}
#: The metrics of the section's tables.
REPORT_METRICS = ("imitation_sq", "lap_imitation_sq", "safety_violations", "comfort")


def plot_transfer(results: dict, metric: str = "imitation_sq"):
    """The section's imitation per car (bars: mean over seeds; whiskers: sd) for D1 and D2,
    every row of :data:`ROW_LABELS`; returns a Figure. Title and axes say what and where from
    (the cars' multi-body models, test lap, ``results["seeds"]``)."""
    import numpy as np
    from matplotlib.figure import Figure

    tr = results["transfer"]
    cars = [c for c in (SOURCE_CAR, *TRANSFER_CARS) if c in tr]
    fig = Figure(figsize=(11, 4.2), constrained_layout=True)
    axes = fig.subplots(1, 2)
    width = 0.8 / len(cars)
    for ax, name in zip(axes, ("D1", "D2"), strict=True):
        rows = [(k, lab) for k, lab in ROW_LABELS[name] if k != "bco"]  # BCO: off the scale
        x = np.arange(len(rows))
        for j, car in enumerate(cars):
            cells = [tr.get(car, {}).get(name, {}).get(k, {}).get(metric) for k, _ in rows]
            mean = [np.nan if c is None else _mean(c) for c in cells]
            sd = [c["sd"] if isinstance(c, dict) else 0.0 for c in cells]
            ax.bar(x + (j - (len(cars) - 1) / 2) * width, mean, width, yerr=sd, label=car)
        ax.set_xticks(x, [lab for _, lab in rows], rotation=35, ha="right", fontsize=7)
        ax.set_ylabel(f"{metric} [m^2]")
        ax.set_title(f"{name}: trained on vehicle 1, test lap {results.get('test_laps', '')}")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, title="car driven", title_fontsize=7)
    fig.suptitle(
        f"Transfer between cars: imitation against each car's own driver (seeds "
        f"{results.get('seeds', '')}; BCO left out, off the scale)",
        fontsize=9,
    )
    return fig


def transfer_lines(results: dict) -> list[str]:
    """The transfer section of REPORT.md (empty when it did not run)."""
    from .tables import fmt, header, row

    tr = results.get("transfer") or {}
    if not tr:
        why = results.get("transfer_skipped")
        return ["", "## Transfer between cars", "", f"Skipped: {why}."] if why else []
    cars = [c for c in (SOURCE_CAR, *TRANSFER_CARS) if c in tr]
    lines = [
        "",
        "## Transfer between cars: trained on vehicle 1 (car A), driving other cars",
        "",
        "vehicle1-3: CommonRoad's multi-body model of that vehicle; pacejka: the Pacejka plant "
        "(`VehicleParams()`, softer tires, a steering lag). Imitation is against the same "
        "driver's demonstrations on the car driven (test lap 10). The section's MPC-BCO policies "
        "are trained with the MPC's model at car A's known parameters; model B known: the known "
        "parameters of car B; B identified: the linear bicycle fitted to lap 1 of car B's own "
        "demonstrations (`transfer_models` in results.json).",
    ]
    for name in ("D1", "D2"):
        for metric in REPORT_METRICS:
            if not any(metric in r for c in cars for r in tr.get(c, {}).get(name, {}).values()):
                continue
            lines += ["", f"### {name}: {metric}", "", *header("policy", *cars)]
            for key, label in (("human", "human (own car)"), *ROW_LABELS[name]):
                cells = [tr.get(c, {}).get(name, {}).get(key, {}).get(metric) for c in cars]
                if any(v is not None for v in cells):
                    lines.append(row(label, *("-" if v is None else fmt(v) for v in cells)))
    verdicts = results.get("transfer_verdicts") or []
    if verdicts:
        lines += ["", "### Criteria (imitation_sq, means over seeds)", ""]
        for v in verdicts:
            mark = {True: "holds", False: "does not hold", None: "reported"}[v["holds"]]
            ratio = f" ({fmt(v['ratio'])}x car A's {fmt(v['on_a'])})" if "ratio" in v else ""
            lines.append(f"- {v['car']}: {v['what']}: {fmt(v['value'])}{ratio}, {mark}")
    return [*lines, "", "![transfer](transfer.png)"]


__all__ = [
    "ROW_LABELS",
    "plot_transfer",
    "transfer_lines",
    "transfer_plants",
    "IDENTIFY_LAPS",
    "IDENTIFY_VAL_LAPS",
    "MODELS",
    "NETWORKS",
    "SL_MODELS",
    "SOURCE_CAR",
    "TRANSFER_ROOT",
    "TRANSFER_RUNS",
    "TRANSFER_CARS",
    "model_of",
    "model_records",
    "transfer_models",
    "transfer_rows",
    "transfer_verdicts",
    "car_root",
]
