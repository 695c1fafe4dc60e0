"""Fingerprint of the package's results, to show that a refactoring changed none of them.

Run it before and after a change, then compare:

    python scripts/check_unchanged.py --out before.json
    ... change the code ...
    python scripts/check_unchanged.py --out after.json --compare before.json

It records, through the public API and the command line only (so that it runs unchanged on
both sides of a move of modules):

``lap``
    ``lmpcil lap --laps 0.25`` metrics (baseline controller and QP-MPC; wall times dropped).
``closed_loop``
    A 100-step QP-MPC closed loop on the Pacejka plant from a displaced start: every state and
    input, as the hex of each float64 (bit for bit).
``gradients``
    The QP-MPC layer's ``u0`` and the gradient of ``sum(w * u0)`` w.r.t. the four D1 cost
    parameters for a batch of 16 states, some against the lane edge (active lane rows).
``nlp``
    The paper's problem as an NLP (CasADi/IPOPT, polished): ``u`` and the gradient of
    ``sum(w * u0)`` for three states, one on each lane edge (needs the extra ``nlp``).
``reproduce``
    ``lmpcil reproduce --quick --workers 1`` ``results.json`` without its wall times and paths.
``bench``
    The bench's default row (``kkt``, batch 128, N 20) without its timings.

``--compare OLD.json`` prints, per section, ``equal`` (bit for bit) or the largest absolute
difference of its numbers, and exits 1 if any section differs. ``--skip SECTION`` leaves a
section out (the reproduction takes a few minutes).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

from lmpcil._io import write_text

SECTIONS = ("lap", "closed_loop", "gradients", "nlp", "reproduce", "bench")
DROP_KEYS = {"wall_s", "ms_per_step", "seconds_per_step", "forward_ms", "backward_ms", "data"}
DROP_KEYS |= {"repeats", "machine", "torch_threads", "seconds"}
# records of which car a figure comes from (added in 0.9: the plant's describe()), not results
DROP_KEYS |= {"plant", "plants", "train_plant_record"}
# the transfer section of reproduce (added in 0.9): a new section, not a change of an old figure
DROP_KEYS |= {"transfer", "transfer_models", "transfer_plants", "transfer_verdicts"}
DROP_KEYS |= {"transfer_skipped", "mpc_model"}


def _clean(x):
    """Drop timings and paths; floats as their exact hex."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in sorted(x.items()) if k not in DROP_KEYS}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, float):
        return x.hex() if math.isfinite(x) else repr(x)
    return x


def _cli(*args: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "lmpcil.cli", *args], capture_output=True, text=True
    )
    if proc.returncode != 0:
        sys.exit(f"lmpcil {' '.join(args)} failed:\n{proc.stderr[-3000:]}")


def _config(lmpcil, **kw):
    cls = getattr(lmpcil, "LaneKeepingConfig", None)
    if cls is None:
        return lmpcil.MPCConfig(**kw)
    return cls(**kw)


def section_lap(tmp: Path):
    _cli("lap", "--out", str(tmp / "lap"), "--laps", "0.25", "--no-progress")
    return json.loads((tmp / "lap" / "metrics.json").read_text())


def section_closed_loop(tmp: Path):
    import torch

    import lmpcil

    torch.set_num_threads(1)
    track = lmpcil.load_track()
    vehicle = lmpcil.VehicleParams()
    mpc = lmpcil.QPMPC(track, vehicle, _config(lmpcil, lane_width=4.5))
    policy = lmpcil.MPCPolicy(mpc, {"W_d": 1.0, "dbar": 0.5, "W_th": 1.0, "W_dd": 1.0})
    plant = lmpcil.NonlinearPlant(vehicle, track)
    x0 = torch.tensor([0.0, 0.0, 30.0, 1.2, 0.05, 0.0], dtype=torch.float64)
    run = lmpcil.closed_loop(plant, policy, x0, 100, progress=False)
    return {"x": run.x.tolist(), "u": run.u.tolist()}


def section_gradients(tmp: Path):
    import torch

    import lmpcil

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    track = lmpcil.load_track()
    mpc = lmpcil.QPMPC(
        track,
        config=_config(lmpcil, lane_width=4.5),
        parametrization=lmpcil.Parametrization(learnable=("W_d", "dbar", "W_th", "W_dd")),
    )
    B = 16
    x0 = torch.zeros(B, 6, dtype=torch.float64)
    x0[:, 2] = torch.rand(B, generator=g, dtype=torch.float64) * track.length
    x0[:, 3] = (torch.rand(B, generator=g, dtype=torch.float64) - 0.5) * 4.0
    x0[:, 4] = (torch.rand(B, generator=g, dtype=torch.float64) - 0.5) * 0.2
    theta = torch.tensor([[1.0, 0.0, 1.0, 1.0]] * B, dtype=torch.float64)
    theta[:, 1] = (torch.rand(B, generator=g, dtype=torch.float64) - 0.5) * 6.0
    theta.requires_grad_(True)
    w = torch.randn(B, 1, generator=g, dtype=torch.float64)
    res = mpc(x0, theta)
    (w * res.u0).sum().backward()
    d = res.x[..., 3]
    active = int(((d.abs() - 2.25).abs() < 1e-6).any(dim=1).sum())
    return {"u0": res.u0.tolist(), "grad": theta.grad.tolist(), "n_active_lane": active}


def section_nlp(tmp: Path):
    import torch

    import lmpcil

    torch.set_num_threads(1)
    track = lmpcil.load_track()
    par = (
        lmpcil.LaneKeepingParametrization
        if hasattr(lmpcil, "LaneKeepingParametrization")
        else lmpcil.Parametrization
    )
    learn = par(learnable=("W_d", "dbar", "W_th", "W_dd"))
    if hasattr(lmpcil, "LaneKeepingNLP"):
        nlp = lmpcil.LaneKeepingNLP(
            track, config=_config(lmpcil, lane_width=4.5), parametrization=learn
        )
    else:
        from lmpcil.mpc.nlp import NLPMPC

        nlp = NLPMPC(track, config=_config(lmpcil, lane_width=4.5), parametrization=learn)
    x0 = torch.zeros(3, 6, dtype=torch.float64)
    x0[:, 2] = torch.tensor([300.0, 620.0, 100.0], dtype=torch.float64)
    x0[:, 3] = torch.tensor([1.5, -1.9, 0.2], dtype=torch.float64)
    theta = torch.tensor(
        [[5.0, 2.6, 1.0, 1.0], [3.0, -2.6, 1.0, 0.5], [1.0, -0.3, 1.0, 1.0]], dtype=torch.float64
    ).requires_grad_(True)
    res = nlp(x0, theta)
    (torch.tensor([[1.0], [-2.0], [0.5]], dtype=torch.float64) * res.u0).sum().backward()
    return {"u": res.u.tolist(), "grad": theta.grad.tolist()}


def section_reproduce(tmp: Path):
    out = tmp / "reproduce"
    _cli("reproduce", "--quick", "--workers", "1", "--out", str(out), "--no-progress")
    return json.loads((out / "results.json").read_text())


def section_bench(tmp: Path):
    try:
        from lmpcil.studies.bench import run_benchmark
    except ImportError:
        from lmpcil.studies.bench import run_benchmark
    rows = run_benchmark(
        tmp / "bench.json",
        batches=(128,),
        horizons=(20,),
        repeats=1,
        backends=("kkt",),
        progress=False,
        closed_loop_steps=3,
        train_steps=6,
    )
    keep = [r for r in rows if r["backend"] == "kkt" and r["batch"] == 128 and r["horizon"] == 20]
    return [{k: v for k, v in r.items() if k != "run_id"} for r in keep]  # new every run


def _numbers(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _numbers(v, f"{path}/{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _numbers(v, f"{path}/{i}")
    else:
        yield path, x


def compare(old: dict, new: dict) -> bool:
    same = True
    old, new = _clean(old), _clean(new)  # a fingerprint of an older script kept dropped keys
    for name in SECTIONS:
        if name not in old or name not in new:
            print(f"{name:>12}: not in both files")
            continue
        if old[name] == new[name]:
            print(f"{name:>12}: equal (bit for bit)")
            continue
        same = False
        a, b = dict(_numbers(old[name])), dict(_numbers(new[name]))
        worst, where = 0.0, None
        for k in set(a) | set(b):
            va, vb = a.get(k), b.get(k)
            if va == vb:
                continue
            try:
                diff = abs(float.fromhex(va) - float.fromhex(vb))
            except (TypeError, ValueError):
                diff = math.inf
            if where is None or diff > worst:
                worst, where = diff, k
        print(f"{name:>12}: DIFFERS, largest difference {worst:.3g} at {where}")
    return same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="JSON file of the fingerprint")
    ap.add_argument("--compare", default=None, help="an earlier fingerprint to compare with")
    ap.add_argument("--skip", nargs="*", default=[], choices=SECTIONS)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", DeprecationWarning)
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in SECTIONS:
            if name in args.skip:
                continue
            print(f"{name} ...", flush=True)
            result[name] = _clean(globals()[f"section_{name}"](Path(tmp)))
    write_text(Path(args.out), json.dumps(result, indent=1, sort_keys=True))
    print(f"wrote {args.out}")
    if args.compare:
        return 0 if compare(json.loads(Path(args.compare).read_text()), result) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
