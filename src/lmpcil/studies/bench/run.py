"""Running the benchmark grid (:func:`run_benchmark`): every backend on every (batch, horizon) cell,
the extra rows, the machine and versions in ``<out>.meta.json``.
"""

from __future__ import annotations

import os
import platform
import uuid
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..._io import check_target, one_thread, write_json
from ...mpc.native import c_compiler
from .declared import declared_fwd_bwd_times, declared_step_times, whole_map_rows
from .extras import (
    closed_loop_step_times,
    kinematic_car_times,
    plant_step_times,
    sparse_vs_condensed,
    training_step_times,
)
from .layers import (
    OSQP_NN_EPS,
    OSQP_NN_EPS_FALLBACK,
    _cvxpylayers_note,
    _measure,
    _proxsuite_note,
    _qpth_note,
)
from .problem import (
    BACKENDS,
    FD_STEP,
    LANE_WIDTH,
    LEARNABLE,
    REF_SOLVER,
    _make_feasible,
    _make_mpc,
    finite_difference_grad,
    make_problem,
)

CELL_BUDGET_S = 8.0


ROW_KEYS = ("backend", "batch", "horizon", "forward_ms", "backward_ms", "grad_rel_err")


# ------------------------------------------------------------------------------- the driver
def _machine() -> dict:
    import osqp

    info = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "osqp": osqp.__version__,
    }
    from importlib import metadata

    for mod in ("cvxpylayers", "cvxpy", "proxsuite", "daqp"):
        try:
            info[mod] = getattr(__import__(mod), "__version__", None) or metadata.version(mod)
        except Exception:  # noqa: BLE001 - absent, or no version on record
            info[mod] = None
    from ...mpc.backends import _daqp_c  # whether DAQP's C function is called directly

    info["daqp_direct_call"] = _daqp_c.load({}) is not None
    return info


def run_benchmark(
    out: str | Path,
    batches: Sequence[int] = (1, 10, 128, 1024),
    horizons: Sequence[int] = (10, 20, 40),
    repeats: int = 15,
    backends: Sequence[str] = BACKENDS,
    progress: bool = True,
    quick: bool = False,
    seed: int = 0,
    budget_s: float = CELL_BUDGET_S,
    closed_loop_steps: int = 200,
    train_steps: int = 100,
    overwrite: bool = False,
) -> list[dict]:
    """Run the benchmark grid and write the rows (a JSON list) to ``out``.

    ``out`` and ``<out>.meta.json`` are each written atomically at the end, the metadata
    first and the rows last, and both carry the same ``run_id`` (in the metadata and in every
    row): a pair interrupted between the two writes, or mixed from two runs, shows as ids that
    differ. An existing ``out`` is refused before anything is measured, unless ``overwrite``.

    Parameters
    ----------
    out : path
        JSON file of rows (see the module docstring); ``<out>.meta.json`` gets the metadata
        (machine, versions, thread count, notes).
    batches, horizons : sequences of int
        The grid (every pair is measured for every backend).
    repeats : int
        Maximal timed repeats per cell (median reported); fewer when a call is slow, so that a
        cell stays within about ``budget_s`` seconds. One untimed warm-up call precedes them.
    backends : sequence of str
        Subset of :data:`BACKENDS`. ``proxsuite`` is skipped (with a note) if not importable.
    progress : bool
        Show a tqdm progress bar.
    quick : bool
        Reduced grid for smoke use: batches (1, 10), horizons (10, 20), 2 repeats, 30
        closed-loop steps, training steps of 20 steps.
    train_steps : int
        Rollout length of the timed MPC-BCO training steps (kkt and cvxpylayers rows,
        ``backend = "train-step-..."``; the paper's T = 10 s is 100).

    Returns
    -------
    list of dict
        The rows, also written to ``out``. ``torch.set_num_threads(1)`` holds during the run
        (the ops are tiny; more threads only add overhead) and is restored afterwards.
    """
    from tqdm.auto import tqdm

    from ...road import paper_track

    check_target(out, overwrite, kind="file")
    if quick:
        batches = tuple(b for b in batches if b <= 10) or (1,)
        horizons = tuple(h for h in horizons if h <= 20) or (10,)
        repeats = min(repeats, 2)
        closed_loop_steps = min(closed_loop_steps, 30)
        budget_s = min(budget_s, 2.0)
    backends, notes = _available_backends(backends)
    track = paper_track()
    old_threads = torch.get_num_threads()  # recorded in the metadata, restored at the end
    cells = [(b, n) for n in horizons for b in batches]
    bar = tqdm(
        total=len(cells) * (len(backends) + 1) + 1, disable=not progress, desc="lmpcil bench"
    )
    with one_thread(), bar:  # the bar closed, the thread count restored, also on an error
        rows = _grid_rows(track, cells, backends, seed, repeats, budget_s, bar)
        rows += _study_rows(track, batches, repeats, closed_loop_steps, train_steps, quick, bar)
    machine = f"{platform.machine()} {os.cpu_count()} cpus, {platform.system()}"
    run_id = uuid.uuid4().hex
    for row in rows:
        row.update(torch_threads=1, machine=machine, run_id=run_id)
    out = Path(out)
    meta = {
        "run_id": run_id,
        "machine": _machine(),
        "torch_threads": 1,
        "restored_torch_threads": old_threads,
        "seed": seed,
        "repeats_max": repeats,
        "cell_budget_s": budget_s,
        "backends": list(backends),
        "lane_width": LANE_WIDTH,
        "learnable": LEARNABLE,
        "notes": notes,
    }
    write_json(out.with_name(out.name + ".meta.json"), meta, indent=1)
    write_json(out, rows, indent=1)  # last: the rows are what readers take
    return rows


def _available_backends(backends: Sequence[str]) -> tuple[list[str], list[str]]:
    """``(backends, notes)``: the backends to measure (optional peers that are missing left
    out) and the metadata's notes (how each is measured, or why it is not)."""
    notes = [
        f"osqp.nn.torch: if it raises at eps {OSQP_NN_EPS} (it ignores max_iter), it is "
        f"retried at {OSQP_NN_EPS_FALLBACK}; the row's 'eps' is the one measured",
        "forward_ms includes linearization and condensing; every forward is a cold start "
        "(reset before each repeat)",
        "torch.set_num_threads(1) during the run",
        f"grad_fd: central differences, step {FD_STEP}, of the kkt pipeline with the "
        f"{REF_SOLVER} forward (exact active set, polished to round-off)",
        f"osqp.nn.torch: eps_abs = eps_rel = {OSQP_NN_EPS}, joblib threads "
        f"(n_jobs = cpu_count = {os.cpu_count()})",
    ]
    backends = list(backends)
    optional = {
        "cvxpylayers": (_cvxpylayers_note, "cvxpylayers: diffcp with Clarabel, dense mode"),
        "qpth": (
            _qpth_note,
            "qpth: QPFunction(PDIPM_BATCHED, maxIter 40), fed the same "
            "condensed QP as G v <= h (infinite bounds as 0 v <= 1)",
        ),
        "proxsuite": (
            _proxsuite_note,
            "proxsuite: QPFunction defaults (eps 1e-9, omp_parallel "
            "False); its backward runs with torch default dtype float64 (it allocates "
            "gradients without a dtype)",
        ),
    }
    for name, (missing, used) in optional.items():  # optional peers: measured, or a note why not
        if name in backends:
            why = missing()
            if why is not None:
                backends.remove(name)
            notes.append(used if why is None else why)
    return backends, notes


def _grid_rows(track, cells, backends, seed: int, repeats: int, budget_s: float, bar) -> list:
    """The grid's rows: per ``(batch, horizon)`` cell, the finite-difference reference and
    one row per backend."""
    rows: list[dict] = []
    for batch, horizon in cells:
        problem = make_problem(track, batch, seed=seed + 1000 * horizon + batch)
        ref = _make_mpc(track, horizon, solver=REF_SOLVER)
        _make_feasible(ref, problem)
        bar.set_postfix_str(f"B={batch} N={horizon} finite differences")
        grad_fd = finite_difference_grad(ref, problem)
        ref.reset()
        with torch.no_grad():
            res = ref(problem.x0, problem.theta)
        n_active = int(res.info.active_lane.any(-1).sum())
        n_sat = int((res.u0.abs() >= ref.vehicle.delta_rate_max - 1e-9).sum())
        bar.update(1)
        for name in backends:
            bar.set_postfix_str(f"B={batch} N={horizon} {name}")
            row = {
                "backend": name,
                "batch": batch,
                "horizon": horizon,
                "forward_ms": None,
                "backward_ms": None,
                "grad_rel_err": None,
                "repeats": 0,
                "n_active_lane": n_active,
                "n_rate_saturated_u0": n_sat,
                "grad_fd_norm": float(torch.linalg.norm(grad_fd)),
            }
            row.update(_measure(name, track, horizon, problem, grad_fd, repeats, budget_s))
            rows.append(row)
            bar.update(1)
    return rows


def _study_rows(
    track, batches, repeats: int, closed_loop_steps: int, train_steps: int, quick: bool, bar
) -> list:
    """The rows after the grid: closed-loop and plant steps, the kinematic car, the declared
    problems, whole-map gradients, sparse vs condensed OSQP and the training steps."""
    bar.set_postfix_str("closed loop")
    cl = closed_loop_step_times(track, steps=closed_loop_steps)
    ps = plant_step_times(track, steps=max(closed_loop_steps, 30))
    rows = _loop_rows(cl, ps)
    kc_batch = max(b for b in batches)
    kc_batch = 128 if 128 in batches else kc_batch
    kc = kinematic_car_times(track, batch=kc_batch, repeats=min(repeats, 7))
    rows.append(
        {
            "backend": "kinematic-car",
            "batch": kc_batch,
            "horizon": 20,
            "grad_rel_err": None,
            **kc,
        }
    )
    bar.set_postfix_str("declared problems")
    rows.extend(declared_step_times(track, steps=closed_loop_steps))
    # "compiled": the CasADi functions compiled to C (where the machine has a C compiler)
    jacobians = ("auto", "torch") + (("compiled",) if c_compiler() is not None else ())
    rows.extend(
        declared_fwd_bwd_times(
            track, batches=(1, kc_batch), repeats=min(repeats, 7), jacobians=jacobians
        )
    )
    bar.set_postfix_str("whole-map gradients")
    rows.extend(whole_map_rows(track, batch=kc_batch, repeats=2 if quick else 5))
    svc = sparse_vs_condensed(cl, qps=min(100, closed_loop_steps))
    rows.append(
        {
            "backend": "osqp-sparse-vs-condensed",
            "batch": 1,
            "horizon": 20,
            "forward_ms": svc["condensed_solve_ms"],
            "backward_ms": None,
            "grad_rel_err": None,
            "repeats": svc["qps"],
            **svc,
        }
    )
    bar.update(1)
    bar.set_postfix_str("training step")
    steps = min(train_steps, 20) if quick else train_steps
    rows.extend(
        training_step_times(
            track,
            diffs=("kkt", "cvxpylayers") if _cvxpylayers_note() is None else ("kkt",),
            steps=steps,
            t_start=steps // 2,
            repeats=1 if quick else 2,
        )
    )
    return rows


def _loop_rows(cl: dict, ps: dict) -> list[dict]:
    """The rows of the closed-loop step (``cl``) and of the plant step (``ps``)."""
    rows: list[dict] = []
    rows.append(
        {
            "backend": "kkt-closed-loop-step",
            "batch": 1,
            "horizon": 20,
            "forward_ms": cl["median_ms"],
            "backward_ms": None,
            "grad_rel_err": None,
            "p90_ms": cl["p90_ms"],
            "first_call_ms": cl["first_call_ms"],
            "steps": cl["steps"],
            "plant": cl["plant"],
            "final_d": cl["final_d"],
            "warm_active_set_share": cl["warm_active_set_share"],
            "repeats": cl["steps"] - 1,
        }
    )
    rows.append(
        {
            "backend": "plant-step",
            "batch": 1,
            "horizon": None,
            "forward_ms": ps["median_ms"],
            "backward_ms": None,
            "grad_rel_err": None,
            "plant": "lmpcil.vehicle.NonlinearPlant",
            "repeats": ps["steps"] - 1,
        }
    )
    return rows


__all__ = [
    "CELL_BUDGET_S",
    "ROW_KEYS",
    "run_benchmark",
]
