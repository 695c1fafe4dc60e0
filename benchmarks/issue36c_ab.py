"""Issue 36's third round, each change on and off, interleaved in one process.

    python benchmarks/issue36c_ab.py --out benchmarks/issue36c_ab.json

Forward + backward (cold, default configuration) of the bench's loss on the paper problem (B 1
and 128, N 20 and 40, soft lane rows at N 20) and of ``sum(u0)`` on the bench's declared
problems at B 128 (``compiled`` Jacobians), with one switch at a time off, then all:

- ``factors``: the cost Hessian's gradient by its factors in the KKT backward
  (``condense.CostHessian``) against a dense ``dH`` through the cost kernel's VJP;
- ``rows``: a nonlinear group's rows by the compiled kernel against gathers and products;
- ``pd``: the Cholesky check of ``H`` skipped where its condition is bounded, against always;
- ``kkt``: the reduced KKT solves (polish, backward) by the compiled range-space method
  against the LU path (bounds eliminated, groups);
- ``all``: the four together.

Each pair is measured in ``--rounds`` rounds of ``--calls`` calls, the two sides alternating
(their order too), so that the machine's drift hits both; the median and the least of the
round medians are written. Run it alone.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import subprocess
import time
from pathlib import Path

import torch

import lmpcil.mpc.condense as condense_module
import lmpcil.mpc.kkt as kkt_module
from lmpcil import QPMPC, LaneKeepingConfig, LayerConfig
from lmpcil.mpc import Parametrization
from lmpcil.road import paper_track
from lmpcil.studies.bench import LANE_WIDTH, LEARNABLE, make_problem
from lmpcil.studies.bench.declared import _case_inputs, _cases, _user_cases

LAYERS: list = []


@contextlib.contextmanager
def _patched(module, name, value, on: bool):
    orig = getattr(module, name)
    if not on:
        setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, orig)


@contextlib.contextmanager
def _pd(on: bool):
    saved = [(m.compiled, m.compiled.inputs_span) for m in LAYERS]
    if not on:
        for cp, _ in saved:
            cp.inputs_span = False
    try:
        yield
    finally:
        for cp, value in saved:
            cp.inputs_span = value


def _switch(name: str, on: bool):
    if name == "factors":
        return _patched(condense_module, "CostHessian", lambda *a: None, on)
    if name == "rows":
        return _patched(condense_module, "_compiled_rows", lambda *a: False, on)
    if name == "kkt":
        return _patched(kkt_module, "_range_space", lambda: None, on)
    if name == "pd":
        return _pd(on)
    stack = contextlib.ExitStack()
    for part in ("factors", "rows", "pd", "kkt"):
        stack.enter_context(_switch(part, on))
    return stack


def _paper(track, batch: int, horizon: int, soft: bool = False):
    prob = make_problem(track, batch, seed=1000 * horizon + batch)
    cfg = LaneKeepingConfig(lane_width=LANE_WIDTH, horizon=horizon, soft=soft, layer=LayerConfig())
    mpc = QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARNABLE))
    LAYERS.append(mpc)

    def once():
        th = prob.theta.clone().requires_grad_(True)
        prob.loss(mpc(prob.x0, th).u0).backward()

    return once


def _declared(case, batch: int = 128):
    x0, theta, runtime = _case_inputs(case, batch)
    mpc = case.layer(jacobians="compiled")
    LAYERS.append(mpc)

    def once():
        th = theta.clone().requires_grad_(True)
        mpc(x0, th, runtime).u0.sum().backward()

    return once


def _pair(once, switch: str, rounds: int, calls: int) -> dict:
    meds: dict[bool, list[float]] = {True: [], False: []}
    for on in (True, False):  # compile and fill caches
        with _switch(switch, on):
            once()
            once()
    for r in range(rounds):
        for on in (True, False) if r % 2 == 0 else (False, True):
            with _switch(switch, on):
                times = []
                for _ in range(calls):
                    t0 = time.perf_counter()
                    once()
                    times.append((time.perf_counter() - t0) * 1e3)
                meds[on].append(statistics.median(times))
    on, off = statistics.median(meds[True]), statistics.median(meds[False])
    least_on, least_off = min(meds[True]), min(meds[False])
    return {
        "on_ms": round(on, 3),
        "off_ms": round(off, 3),
        "off_over_on": round(off / on, 3),
        "least_on_ms": round(least_on, 3),
        "least_off_ms": round(least_off, 3),
        "least_off_over_on": round(least_off / least_on, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=8)
    ap.add_argument("--switches", default="all,factors,rows,pd,kkt")
    args = ap.parse_args()
    torch.set_num_threads(1)
    track = paper_track()
    cases = {c.name: c for c in _cases(track) + _user_cases()}
    cells = {
        "paper B 128 N 20": _paper(track, 128, 20),
        "paper B 128 N 40": _paper(track, 128, 40),
        "paper B 1 N 20": _paper(track, 1, 20),
        "paper B 128 N 20 soft": _paper(track, 128, 20, soft=True),
        **{
            f"{n} B 128 (compiled)": _declared(cases[n])
            for n in ("kinematic-car", "cartpole", "obstacles-hard", "obstacles-soft")
        },
    }
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    out: dict = {
        "machine": f"{platform.machine()} {platform.system()}, {platform.processor() or 'cpu'}, "
        "torch threads 1",
        "commit": commit,
        "rounds": args.rounds,
        "calls": args.calls,
    }
    for switch in args.switches.split(","):
        out[switch] = {}
        for name, once in cells.items():
            out[switch][name] = _pair(once, switch, args.rounds, args.calls)
            print(switch, name, out[switch][name], flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
