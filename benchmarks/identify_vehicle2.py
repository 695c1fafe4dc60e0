"""The car identified from its laps, on demonstrations driven by another car (issue 34).

Generates D2-style demonstrations on CommonRoad's vehicle 2 (BMW 320i, the multi-body
model; ``generate_demos(..., vehicle=2)``), identifies the Pacejka plant's parameters from
the training laps (:func:`lmpcil.vehicle.identify`, start and prior: ``VehicleParams()``),
and reports the prediction RMS 1 s and 3 s ahead on the held-out laps for

* the identified car,
* vehicle 2's known parameters in the same model (:func:`lmpcil.vehicle.car_of_commonroad`),
  with the default steering lag (0.05 s) and without one (the multi-body model has none),
* vehicle 1's: ``VehicleParams()`` (the package's default car) and its known parameters,

and the same for the MPC's linear-tire bicycle (cornering stiffnesses identified). The
criterion of the issue: the identified car's 3 s RMS of ``d`` at most 2x that of vehicle 2's
known parameters and at most half that of vehicle 1's (``VehicleParams()``). Prints the
tables (markdown) and writes JSON with the machine.

    python benchmarks/identify_vehicle2.py [--out benchmarks/identify_vehicle2.json]
        [--work DIR] [--laps 4] [--train-laps 1-2] [--val-laps 3-4] [--data DIR]

(the demonstrations are generated under ``--work``, a temporary directory by default)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from lmpcil.human import load_dataset
from lmpcil.human.generate import generate_demos
from lmpcil.studies.settings import parse_laps
from lmpcil.vehicle import VehicleParams, car_of_commonroad, identify, prediction_error
from lmpcil.vehicle.carfile import params_dict
from lmpcil.vehicle.identify import rms_table


def _rows(ds, val, model: str, res) -> dict:
    """Prediction RMS of every car of the comparison on the held-out laps."""
    v2, v1 = car_of_commonroad(2).params, car_of_commonroad(1).params
    cars = {
        "identified": res.car.params,
        "vehicle 2 known": v2,
        "vehicle 2 known, no steering lag": replace(v2, steer_lag_s=0.0),
        "vehicle 1: VehicleParams()": VehicleParams(),
        "vehicle 1 known": v1,
    }
    if model == "linear-bicycle":
        del cars["vehicle 2 known, no steering lag"]  # the linear bicycle has no lag
    return {k: prediction_error(ds, p, val, model=model) for k, p in cars.items()}


def _run_model(ds, train, val, model: str, max_iter: int) -> dict:
    t0 = time.perf_counter()
    res = identify(
        ds,
        train,
        val_laps=val,
        model=model,
        reference=car_of_commonroad(2),
        max_iter=max_iter,
        progress=False,
    )
    wall = time.perf_counter() - t0
    rows = _rows(ds, val, model, res)
    ident = rows["identified"]["3s"]["d"]
    v2 = rows["vehicle 2 known"]["3s"]["d"]
    v1 = rows["vehicle 1: VehicleParams()"]["3s"]["d"]
    return {
        "model": model,
        "identify_wall_s": wall,
        "optimizer": res.report["optimizer"],
        "windows": res.report["windows"],
        "fitted": res.report["fitted"],
        "params_identified": res.report["params"]["identified"],
        "params_vehicle2_known": params_dict(car_of_commonroad(2).params),
        "unidentifiable": res.unidentifiable,
        "prediction_rms": rows,
        "criterion": {
            "d_3s_identified": ident,
            "d_3s_vehicle2_known": v2,
            "d_3s_vehicle1_default": v1,
            "within_2x_of_vehicle2": ident <= 2.0 * v2,
            "at_most_half_of_vehicle1": ident <= 0.5 * v1,
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="benchmarks/identify_vehicle2.json", help="JSON to write")
    ap.add_argument("--work", default=None, help="directory of the generated demonstrations")
    ap.add_argument("--data", default=None, help="an existing vehicle-2 D2 dataset directory")
    ap.add_argument("--laps", type=int, default=4, help="laps to generate")
    ap.add_argument("--train-laps", default="1-2", help="laps identified on")
    ap.add_argument("--val-laps", default="3-4", help="held-out laps")
    ap.add_argument("--max-iter", type=int, default=100)
    ap.add_argument("--models", nargs="+", default=["pacejka", "linear-bicycle"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    gen_s = None
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        if args.data is None:
            t0 = time.perf_counter()
            generate_demos(
                work / "demos", datasets=("D2",), laps=args.laps, vehicle=2, progress=False,
                plots=False, overwrite=True,
            )  # fmt: skip
            gen_s = time.perf_counter() - t0
            data = work / "demos" / "D2"
        else:
            data = Path(args.data)
        ds = load_dataset(data)
    train, val = parse_laps(args.train_laps), parse_laps(args.val_laps)
    results = {
        "what": "lmpcil identify on D2-style demonstrations driven by CommonRoad vehicle 2",
        "machine": f"{platform.processor() or platform.machine()}, {platform.system()}, "
        f"{os.cpu_count()} cores, torch threads 1",
        "torch": torch.__version__,
        "command": "python " + " ".join(sys.argv),
        "data": {"plant": ds.meta.get("plant", {}).get("vehicle"), "laps": len(ds.laps)},
        "generate_wall_s": gen_s,
        "train_laps": train,
        "val_laps": val,
        "models": {},
    }
    for model in args.models:
        r = _run_model(ds, train, val, model, args.max_iter)
        results["models"][model] = r
        print(f"\n## {model} (identified on laps {train}, held out {val}; "
              f"{r['identify_wall_s']:.0f} s)\n")  # fmt: skip
        print(rms_table(r["prediction_rms"]))
        c = r["criterion"]
        print(
            f"\n3 s RMS of d: identified {c['d_3s_identified']:.4f} m, vehicle 2 known "
            f"{c['d_3s_vehicle2_known']:.4f} m, VehicleParams() {c['d_3s_vehicle1_default']:.4f}"
            f" m; within 2x of vehicle 2: {c['within_2x_of_vehicle2']}; at most half of "
            f"vehicle 1: {c['at_most_half_of_vehicle1']}"
        )
        print("not identifiable:", *(f"\n  {w}" for w in r["unidentifiable"]))
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
