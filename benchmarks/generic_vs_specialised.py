"""The generic layer on the paper's instance vs the specialised layer it replaced, in one run.

Times forward + backward (loss on ``u0`` w.r.t. the 6 cost parameters of ``lmpcil bench``) of
``QPMPC`` (now :class:`lmpcil.mpc.LinearizedMPC` on the declared lane-keeping problem) and of
the previous hand-written implementation, kept as the test oracle ``tests/_legacy_qpmpc.py``,
on the bench's seeded states (``lmpcil.bench.make_problem``), batch 1, 10 and 128, N = 20,
with the OSQP (default) and DAQP forwards; calls alternate between the two layers so that both
see the same machine state. Also: the warm closed-loop step (batch 1, RTI, no grad) of both,
and the kinematic car (second instance, torch.func Jacobians) for reference.

Run alone on a quiet machine (nothing else running)::

    python benchmarks/generic_vs_specialised.py --out benchmarks/generic_vs_specialised.json
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "problems"))

import _legacy_qpmpc as legacy  # noqa: E402

from lmpcil._io import write_json  # noqa: E402
from lmpcil.mpc import LayerConfig, LinearizedMPC  # noqa: E402
from lmpcil.problems.kinematic_car import kinematic_car_problem  # noqa: E402
from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig  # noqa: E402
from lmpcil.problems.lane_keeping import LaneKeepingParametrization as Parametrization  # noqa: E402
from lmpcil.road import paper_track  # noqa: E402
from lmpcil.studies.bench import LEARNABLE, make_problem  # noqa: E402
from lmpcil.vehicle import NonlinearPlant, VehicleParams  # noqa: E402


def one_call(mpc, problem) -> float:
    mpc.reset()
    theta = problem.theta.clone().requires_grad_(True)
    t0 = time.perf_counter()
    u0 = mpc(problem.x0, theta).u0
    problem.loss(u0).backward()
    return 1e3 * (time.perf_counter() - t0)


def interleaved(layers: dict, problem, repeats: int) -> dict:
    for mpc in layers.values():
        one_call(mpc, problem)  # warm-up
    times = {k: [] for k in layers}
    for _ in range(repeats):
        for k, mpc in layers.items():
            times[k].append(one_call(mpc, problem))
    return {k: statistics.median(v) for k, v in times.items()}


def closed_loop(mpc, plant, steps: int) -> float:
    x = torch.zeros(1, 6, dtype=torch.float64)
    x[0, 2], x[0, 3] = 100.0, 0.5
    theta = {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0}
    mpc.reset()
    times = []
    xp = plant.initial_state(x)
    with torch.no_grad():
        for _ in range(steps):
            x = plant.observe(xp)
            t0 = time.perf_counter()
            u = mpc(x, theta).u0
            times.append(1e3 * (time.perf_counter() - t0))
            xp = plant.step(xp, u)
    return statistics.median(times[1:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/generic_vs_specialised.json")
    ap.add_argument("--repeats", type=int, default=31)
    ap.add_argument("--steps", type=int, default=150)
    args = ap.parse_args()
    torch.set_num_threads(1)
    track = paper_track()
    rows = []
    for solver in ("osqp", "daqp"):
        for batch in (1, 10, 128):
            problem = make_problem(track, batch, seed=1000 * 20 + batch)
            layers = {
                "specialised": legacy.QPMPC(
                    track,
                    config=legacy.MPCConfig(solver=solver),
                    parametrization=legacy.Parametrization(learnable=LEARNABLE),
                ),
                "generic": QPMPC(
                    track,
                    config=LaneKeepingConfig(layer=LayerConfig(solver=solver)),
                    parametrization=Parametrization(learnable=LEARNABLE),
                ),
            }
            try:
                med = interleaved(layers, problem, args.repeats)
            except Exception as exc:  # noqa: BLE001 - an infeasible seed is reported
                rows.append({"solver": solver, "batch": batch, "error": str(exc)[:300]})
                continue
            rows.append(
                {
                    "what": "forward+backward",
                    "solver": solver,
                    "batch": batch,
                    "horizon": 20,
                    "specialised_ms": med["specialised"],
                    "generic_ms": med["generic"],
                    "ratio_generic_over_specialised": med["generic"] / med["specialised"],
                }
            )
            print(rows[-1], flush=True)
    plant = NonlinearPlant(VehicleParams(), track)
    for solver in ("osqp", "daqp"):
        spec = legacy.QPMPC(track, config=legacy.MPCConfig(solver=solver))
        gen = QPMPC(track, config=LaneKeepingConfig(layer=LayerConfig(solver=solver)))
        a, b = [], []
        for _ in range(3):
            a.append(closed_loop(spec, plant, args.steps))
            b.append(closed_loop(gen, plant, args.steps))
        rows.append(
            {
                "what": "closed-loop step (batch 1, warm RTI, no grad)",
                "solver": solver,
                "batch": 1,
                "horizon": 20,
                "specialised_ms": statistics.median(a),
                "generic_ms": statistics.median(b),
                "ratio_generic_over_specialised": statistics.median(b) / statistics.median(a),
            }
        )
        print(rows[-1], flush=True)
    kc = kinematic_car_problem(track)
    for batch in (1, 10, 128):
        mpc = LinearizedMPC(kc, LayerConfig(solver="daqp"))
        g = torch.Generator().manual_seed(batch)
        x0 = torch.zeros(batch, 5, dtype=torch.float64)
        x0[:, 0] = torch.rand(batch, generator=g, dtype=torch.float64) * 1100
        x0[:, 1] = torch.rand(batch, generator=g, dtype=torch.float64) * 2 - 1
        x0[:, 3] = 10 + 4 * torch.rand(batch, generator=g, dtype=torch.float64)
        runtime = {
            "v_ref": torch.full((batch, 20, 1), 12.0, dtype=torch.float64),
            "a_prev": torch.zeros(batch, 1, dtype=torch.float64),
        }
        times = []
        for i in range(6):
            theta = {
                "W_d": torch.ones(batch, dtype=torch.float64, requires_grad=True),
                "d_ref": torch.zeros(batch, dtype=torch.float64, requires_grad=True),
            }
            mpc.reset()
            t0 = time.perf_counter()
            res = mpc(x0, theta, runtime)
            res.u0.sum().backward()
            if i:
                times.append(1e3 * (time.perf_counter() - t0))
        rows.append(
            {
                "what": "kinematic car forward+backward (torch.func Jacobians)",
                "solver": "daqp",
                "batch": batch,
                "horizon": 20,
                "generic_ms": statistics.median(times),
            }
        )
        print(rows[-1], flush=True)
    meta = {
        "machine": f"{platform.machine()} {os.cpu_count()} cpus, {platform.system()}",
        "processor": platform.processor(),
        "torch": torch.__version__,
        "torch_threads": 1,
        "note": "run alone on the machine; calls of the two layers alternate",
    }
    write_json(args.out, {"meta": meta, "rows": rows}, indent=1)


if __name__ == "__main__":
    main()
