"""Intent that transfers between cars: policies trained on car A drive car B (``reproduce``'s
transfer section).

The policies are trained on the shipped demonstrations, driven by CommonRoad's vehicle 1
(car A, the multi-body model), and drive CommonRoad's vehicles 2 (BMW 320i) and 3 (VW Vanagon),
each on its own multi-body model, against the same driver's demonstrations on that car
(``data/transfer/vehicleK``: ``lmpcil demos generate --vehicle K``, the shipped seed; laps 1,
2 and 10 shipped). The MPC policies of the section are trained with the MPC's model at car A's
known parameters (:func:`~lmpcil.vehicle.resolve_mpc_model` ``"auto"``:
:func:`~lmpcil.vehicle.car_of_commonroad` ``(1)``), and drive car B with that model

* ``"A"``: left at car A's,
* ``"B-known"``: switched to car B's known parameters (``car_of_commonroad(K)``),
* ``"B-identified"``: switched to car B's linear-tire bicycle identified from one lap of its
  own demonstrations (:func:`~lmpcil.vehicle.identify`, lap :data:`IDENTIFY_LAPS`, held-out
  report on :data:`IDENTIFY_VAL_LAPS`, start and prior car A's model);

BC, BC + BCO and BCO (networks: no model to switch) and SL (the supervised indirect
controller, with the model at A and at B's known parameters) beside them, and D2's MPC-BCO of
the main tables (the paper's model, ``VehicleParams()``) as it is. Every row's imitation is
against the demonstrations of the car it drives.

This module holds the section's cars, rows and verdicts; its tasks run in
:mod:`lmpcil.studies.reproduction`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from .._io import shipped
from ..vehicle import VehicleParams, car_of_commonroad, identify, resolve_mpc_model
from ..vehicle.carfile import params_dict

#: Car A, which drove the training demonstrations, and the cars B of the section.
SOURCE_VEHICLE = 1
TRANSFER_VEHICLES = (2, 3)
#: The shipped demonstrations of the same driver on each car B (``vehicleK/D1``, ``D2``).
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
#: The models SL drives car B with.
SL_MODELS = ("A", "B-known")


def vehicle_root(vehicle_id: int) -> Path:
    """The shipped demonstrations (``D1/``, ``D2/``) of the same driver on car ``vehicle_id``."""
    return TRANSFER_ROOT / f"vehicle{int(vehicle_id)}"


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
    """Every MPC model of the section: ``{"A": (params, record), K: {"B-known": ..., dataset
    name: {"B-identified": ...}}}`` for each car ``K`` of :data:`TRANSFER_VEHICLES`;
    ``datasets[K][name]`` is car K's dataset ``name``."""
    a_params, a_rec = model_a(meta_a)
    out: dict = {"A": (a_params, a_rec)}
    for vid in TRANSFER_VEHICLES:
        car = car_of_commonroad(vid, vx=a_params.vx)
        known = (car.params, {**car.describe(), "name": f"known: {car.name}"})
        out[vid] = {"B-known": known}
        for name, ds in datasets[vid].items():
            label = f"identified from {car.name}'s {name} lap {IDENTIFY_LAPS[0]}"
            out[vid][name] = {"B-identified": identified_model(ds, replace(a_params), label)}
    return out


def model_of(models: dict, vid: int, name: str, which: str) -> VehicleParams:
    """The parameters of model ``which`` (:data:`MODELS`) for car ``vid``'s dataset ``name``."""
    if which == "A" or vid == SOURCE_VEHICLE:
        return models["A"][0]
    if which == "B-known":
        return models[vid]["B-known"][0]
    return models[vid][name]["B-identified"][0]


def model_records(models: dict) -> dict:
    """The records of :func:`transfer_models` (JSON data for ``results.json``)."""
    out: dict = {"A": models["A"][1]}
    for vid in TRANSFER_VEHICLES:
        m = models[vid]
        out[f"vehicle{vid}"] = {
            "B-known": m["B-known"][1],
            **{f"{n}: B-identified": m[n]["B-identified"][1] for n in m if n != "B-known"},
        }
    return out


def transfer_plants(track: Any) -> dict:
    """Which car each of the section's columns drives: ``{"vehicleK": describe()}`` of the
    plant its demonstrations' ``meta.json`` names (car A's: the shipped data's)."""
    from ..human import SHIPPED_DEMOS, load_dataset
    from ..vehicle import plant_from_record
    from ..vehicle.plant import describe_record

    out = {}
    for vid in (SOURCE_VEHICLE, *TRANSFER_VEHICLES):
        root = SHIPPED_DEMOS if vid == SOURCE_VEHICLE else vehicle_root(vid)
        meta = load_dataset(root / "D2").meta
        out[f"vehicle{vid}"] = describe_record(plant_from_record(meta["plant"], track))
    return out


def transfer_rows() -> list[tuple[int, str, str, str, str]]:
    """Every evaluation of the section: ``(car, dataset, row key, policy source, model)``.

    ``policy source``: ``"t:KEY"`` a run of :data:`TRANSFER_RUNS` (car A's model), ``"sl"``
    the SL start of D2, or a run key of the main tables; ``model`` one of :data:`MODELS` or
    ``"own"`` (a network, or a policy with the model it was trained with)."""
    rows: list[tuple[int, str, str, str, str]] = []
    for vid in (SOURCE_VEHICLE, *TRANSFER_VEHICLES):
        models = ("A",) if vid == SOURCE_VEHICLE else MODELS
        sl_models = ("A",) if vid == SOURCE_VEHICLE else SL_MODELS
        rows += [(vid, "D1", f"mpc_bco:{m}", f"t:{TRANSFER_RUNS['D1']}", m) for m in models]
        if vid != SOURCE_VEHICLE:  # on car A the networks are Table 2's
            rows += [(vid, "D1", k, k, "own") for k in NETWORKS]
        rows += [(vid, "D2", f"mpc_bco:{m}", f"t:{TRANSFER_RUNS['D2']}", m) for m in models]
        rows += [(vid, "D2", f"sl:{m}", "sl", m) for m in sl_models]
        if vid != SOURCE_VEHICLE:
            rows.append((vid, "D2", "mpc_bco_paper", "d2_mpc_bco", "own"))
    return rows


def _mean(v: Any) -> float:
    return float(v["mean"]) if isinstance(v, dict) else float(v)


def transfer_verdicts(tr: dict, metric: str = "imitation_sq") -> list[dict]:
    """The issue's criteria on the aggregated section ``tr`` (``results["transfer"]``), per car
    B: D2's MPC-BCO with the model switched to B (known, identified) at most SL's imitation on
    B (SL with the model left at A) and at least 2x better than with the model left at A; every
    D1 MPC policy within 1.5x of its own imitation on car A (the networks' ratios reported,
    ``holds`` None); no lane violation of an MPC row."""
    out = []
    a = tr[f"vehicle{SOURCE_VEHICLE}"]
    own_a = {"mpc_bco": _mean(a["D1"]["mpc_bco:A"][metric])}
    own_a.update({k: _mean(a["D1"][k][metric]) for k in NETWORKS if k in a["D1"]})
    for vid in TRANSFER_VEHICLES:
        car = tr[f"vehicle{vid}"]
        d2 = car["D2"]
        at_a, sl = _mean(d2["mpc_bco:A"][metric]), _mean(d2["sl:A"][metric])
        for m in ("B-known", "B-identified"):
            v = _mean(d2[f"mpc_bco:{m}"][metric])
            out.append(
                {
                    "car": vid,
                    "what": f"D2 MPC-BCO, model {m}: <= SL's (model A) and <= half of model A's",
                    "value": v,
                    "sl": sl,
                    "model_a": at_a,
                    "holds": bool(v <= sl and 2.0 * v <= at_a),
                }
            )
        for k, ref in own_a.items():
            mpc = k == "mpc_bco"
            v = _mean(car["D1"][f"{k}:B-known" if mpc else k][metric])
            out.append(
                {
                    "car": vid,
                    "what": f"D1 {k}: within 1.5x of its imitation on car A"
                    + (" (model B-known)" if mpc else " (a network: reported, no criterion)"),
                    "value": v,
                    "on_a": ref,
                    "ratio": v / ref if ref > 0 else float("inf"),
                    "holds": bool(v <= 1.5 * ref) if mpc else None,
                }
            )
        viol = max(
            _mean(r["safety_violations"])
            for ds in ("D1", "D2")
            for key, r in car[ds].items()
            if key.startswith(("mpc_bco", "sl"))
        )
        out.append(
            {"car": vid, "what": "MPC rows: lane violations", "value": viol, "holds": viol == 0}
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
    cars = [f"vehicle{v}" for v in (SOURCE_VEHICLE, *TRANSFER_VEHICLES)]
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
            ax.bar(x + (j - 1) * width, mean, width, yerr=sd, capsize=2, label=car)
        ax.set_xticks(x, [lab for _, lab in rows], rotation=35, ha="right", fontsize=7)
        ax.set_ylabel(f"{metric} [m^2]")
        ax.set_title(f"{name}: trained on vehicle 1, test lap {results.get('test_laps', '')}")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, title="car driven (multi-body)", title_fontsize=7)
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
    cars = [f"vehicle{v}" for v in (SOURCE_VEHICLE, *TRANSFER_VEHICLES)]
    lines = [
        "",
        "## Transfer between cars: trained on vehicle 1 (car A), driving vehicles 2 and 3",
        "",
        "Each car is CommonRoad's multi-body model; imitation is against the same driver's "
        "demonstrations on the car driven (test lap 10). The section's MPC-BCO policies are "
        "trained with the MPC's model at car A's known parameters; model B known: CommonRoad's "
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
            lines.append(f"- vehicle {v['car']}: {v['what']}: {fmt(v['value'])}{ratio}, {mark}")
    return lines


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
    "SOURCE_VEHICLE",
    "TRANSFER_ROOT",
    "TRANSFER_RUNS",
    "TRANSFER_VEHICLES",
    "model_of",
    "model_records",
    "transfer_models",
    "transfer_rows",
    "transfer_verdicts",
    "vehicle_root",
]
