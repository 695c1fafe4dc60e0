"""Issue 36's fourth round, each change on and off, interleaved in one process.

    python benchmarks/issue36d_ab.py --out benchmarks/issue36d_ab.json

Forward + backward (cold, default configuration) of the bench's loss on the paper problem (B 1
and 128, N 20 and 40) and of ``sum(u0)`` on the bench's declared problems at B 128
(``compiled`` Jacobians), and the bench's warm closed-loop step (B 1, N 20, no gradient,
replayed along the bench's closed loop), with one switch at a time off, then both:

- ``rollout``: a declared model's cold-start rollout in one native call
  (``NativeJacobians.rollout``, CasADi's ``mapaccum``) against one native call per stage;
- ``checks``: the polish round's tests and the KKT optimality error by their compiled kernels
  (``_kernels.round_checks``, ``_kernels.optimality_error``) against NumPy;
- ``warm``: the warm closed-loop step in NumPy end to end (``lmpcil.mpc.warm_step``) against
  the layer's general path (``LinearizedMPC._warm_step``);
- ``all``: the three together.

The paper model's sparse Jacobian products are compiled in: they are compared across
processes by ``benchmarks/layer_before_after.py``. Each pair is measured in ``--rounds``
rounds of ``--calls`` calls, the two sides alternating (their order too); the median and the
least of the round medians are written. Run it alone.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from issue36c_ab import _declared, _paper  # noqa: E402

import lmpcil.mpc.kkt as kkt_module  # noqa: E402
import lmpcil.mpc.polish as polish_module  # noqa: E402
from lmpcil.mpc.layer import LinearizedMPC  # noqa: E402
from lmpcil.mpc.native import NativeJacobians  # noqa: E402
from lmpcil.road import paper_track  # noqa: E402
from lmpcil.studies.bench.declared import _cases, _user_cases  # noqa: E402
from lmpcil.studies.bench.extras import closed_loop_step_times  # noqa: E402


@contextlib.contextmanager
def _patched(owner, name, value, on: bool):
    orig = owner.__dict__[name]
    if not on:
        setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, orig)


def _switch(name: str, on: bool):
    if name == "rollout":
        return _patched(NativeJacobians, "rollout", lambda *a: None, on)
    if name == "checks":
        stack = contextlib.ExitStack()
        stack.enter_context(_patched(polish_module, "_checks_kernel", lambda: None, on))
        stack.enter_context(_patched(kkt_module, "_optimality_kernel", lambda: None, on))
        return stack
    if name == "warm":
        return _patched(LinearizedMPC, "_warm_step", False, on)
    stack = contextlib.ExitStack()
    for part in ("rollout", "checks", "warm"):
        stack.enter_context(_switch(part, on))
    return stack


def _warm_step(track):
    """One warm closed-loop step per call, cycling through the bench's closed loop."""
    cl = closed_loop_step_times(track, steps=60)
    mpc, theta = cl["mpc"], cl["theta"]
    states = [r[0] for r in cl["records"]]
    state = {"k": 0, "warm": None}

    def once():
        k = state["k"] % len(states)
        warm = None if k == 0 else state["warm"]
        with torch.no_grad():
            state["warm"] = mpc(states[k], theta, warm=warm).warm
        state["k"] += 1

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
    return {
        "on_ms": round(on, 3),
        "off_ms": round(off, 3),
        "off_over_on": round(off / on, 3),
        "least_on_ms": round(min(meds[True]), 3),
        "least_off_ms": round(min(meds[False]), 3),
        "least_off_over_on": round(min(meds[False]) / min(meds[True]), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=8)
    ap.add_argument("--switches", default="all,rollout,checks,warm")
    args = ap.parse_args()
    torch.set_num_threads(1)
    track = paper_track()
    cases = {c.name: c for c in _cases(track) + _user_cases()}
    cells = {
        "paper B 128 N 20": _paper(track, 128, 20),
        "paper B 128 N 40": _paper(track, 128, 40),
        "paper B 1 N 20": _paper(track, 1, 20),
        "paper warm closed-loop step": _warm_step(track),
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
            if switch == "rollout" and name.startswith("paper"):
                continue  # the paper model has its own compiled rollout
            if switch == "warm" and "warm" not in name:
                continue  # cold calls with a gradient: the general path either way
            out[switch][name] = _pair(once, switch, args.rounds, args.calls)
            print(switch, name, out[switch][name], flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
