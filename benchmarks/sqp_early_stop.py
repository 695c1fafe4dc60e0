"""SQP with converged elements stopping early: a batch where one element converges slowly.

A declared damped pendulum (the layer's generic path, ``torch.func`` Jacobians), batch 32:
31 elements start near rest and converge in a few linearizations, one starts far out and
needs many. Before, the whole batch iterated for the slowest element; now only the
unconverged elements are condensed and solved again. Writes the median wall time of a call
(cold, no grad) and each element's linearization count to JSON.

    python benchmarks/sqp_early_stop.py --out benchmarks/sqp_early_stop.json

Run it alone on the machine (timings under load are not comparable). Point PYTHONPATH at
another checkout's ``src`` to time that version of the layer with the same script.
``benchmarks/sqp_early_stop.json`` holds one row per ``--solver`` (daqp, osqp), each with the
same script's ``before_this_change`` time on the previous layer, taken in the same session.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch

from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem


def pendulum() -> MPCProblem:
    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -2.0 * mx.sin(th) - 0.2 * om + tau])

    return MPCProblem(
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, dt=0.1),
        horizon=20,
        cost=(
            LSQ("angle", states=("th", "om"), weight=[1.0, 0.1], stages=slice(1, None)),
            LSQ("torque", inputs=("tau",), weight=0.05),
        ),
        constraints=(Box("limit", inputs=("tau",), lower=-1.5, upper=1.5),),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None, help="JSON file to write")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--solver", default="daqp", help="the layer's forward QP solver")
    args = ap.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    x0 = 0.05 * torch.randn(32, 2, generator=g, dtype=torch.float64)
    x0[0] = torch.tensor([2.8, 0.0], dtype=torch.float64)  # far out: many linearizations
    mpc = LinearizedMPC(pendulum(), LayerConfig(solver=args.solver, sqp_iters=50, sqp_tol=1e-10))
    times = []
    with torch.no_grad():
        res = mpc(x0)  # warm-up
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = mpc(x0)
            times.append(time.perf_counter() - t0)
    info = res.info
    each = getattr(info, "sqp_iterations_each", None)
    row = {
        "batch": 32,
        "horizon": 20,
        "sqp_iters": 50,
        "solver": args.solver,
        "median_ms": 1e3 * statistics.median(times),
        "sqp_iterations": int(info.sqp_iterations),
        "iterations_each": None if each is None else each.tolist(),
        "machine": f"{platform.machine()} {platform.system()}, torch threads 1",
    }
    print(json.dumps({k: v for k, v in row.items() if k != "iterations_each"}))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(row, f, indent=1)


if __name__ == "__main__":
    main()
