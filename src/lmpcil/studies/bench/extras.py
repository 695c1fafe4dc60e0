"""The benchmark's rows beyond the layer grid: a warm closed-loop step, a plant step, the
kinematic car, OSQP on the sparse against the condensed QP, and MPC-BCO training steps.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ...mpc import LayerConfig
from ...mpc.config import DiffMethod
from ...mpc.validate import DTYPE
from ...paper import DELTA, HORIZON, NX, TH, D
from ...problems.lane_keeping import QPMPC, LaneKeepingConfig
from ...vehicle import FrenetBicycle, VehicleParams
from .problem import LANE_WIDTH, _make_mpc, make_problem


def plant_step_times(track, steps: int = 300) -> dict:
    """Median time of one :class:`lmpcil.vehicle.NonlinearPlant` step (batch 1, no grad)."""
    from ...vehicle import NonlinearPlant

    plant = NonlinearPlant(VehicleParams(), track)
    x = torch.zeros(1, NX, dtype=DTYPE)
    x[0, D] = 0.5
    xp = plant.initial_state(x)
    u = torch.full((1, 1), 0.01, dtype=DTYPE)
    times = []
    with torch.no_grad():
        for _ in range(steps):
            t0 = time.perf_counter()
            xp = plant.step(xp, u)
            times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times[1:]), "steps": steps}


def kinematic_car_times(track, batch: int = 128, horizon: int = HORIZON, repeats: int = 7) -> dict:
    """Forward + backward of the second instance (:mod:`lmpcil.problems.kinematic_car`,
    ``torch.func`` Jacobians, default configuration), cold start, loss ``sum(u0)`` w.r.t.
    ``(W_d, d_ref)``; seeded states along the track."""
    from ...mpc import LinearizedMPC
    from ...problems.kinematic_car import kinematic_car_problem

    mpc = LinearizedMPC(kinematic_car_problem(track, horizon=horizon))
    g = torch.Generator().manual_seed(batch)
    x0 = torch.zeros(batch, 5, dtype=DTYPE)
    x0[:, 0] = torch.rand(batch, generator=g, dtype=DTYPE) * float(track.length)
    x0[:, 1] = torch.rand(batch, generator=g, dtype=DTYPE) * 2 - 1
    x0[:, 3] = 10 + 4 * torch.rand(batch, generator=g, dtype=DTYPE)
    runtime = {
        "v_ref": torch.full((batch, horizon, 1), 12.0, dtype=DTYPE),
        "a_prev": torch.zeros(batch, 1, dtype=DTYPE),
    }
    fw, bw = [], []
    for i in range(repeats + 1):
        theta = {
            "W_d": torch.ones(batch, dtype=DTYPE, requires_grad=True),
            "d_ref": torch.zeros(batch, dtype=DTYPE, requires_grad=True),
        }
        mpc.reset()
        t0 = time.perf_counter()
        res = mpc(x0, theta, runtime)
        t1 = time.perf_counter()
        res.u0.sum().backward()
        t2 = time.perf_counter()
        if i:  # the first call compiles torch.func's transforms
            fw.append((t1 - t0) * 1e3)
            bw.append((t2 - t1) * 1e3)
    return {
        "forward_ms": statistics.median(fw),
        "backward_ms": statistics.median(bw),
        "repeats": repeats,
    }


# ---------------------------------------------------------------------------- closed loop
def closed_loop_step_times(track, steps: int = 200, horizon: int = HORIZON) -> dict:
    """Median / p90 of warm-started single-instance ``QPMPC`` calls (RTI) in a closed loop.

    The plant is :class:`lmpcil.vehicle.NonlinearPlant` (Pacejka tires, steering lag); the MPC
    uses the default cost with ``W_N = 1``. Also returns the QPs' linearization data, reused by
    :func:`sparse_vs_condensed`.
    """
    from ...vehicle import NonlinearPlant

    vehicle = VehicleParams()
    mpc = _make_mpc(track, horizon)
    plant = NonlinearPlant(vehicle, track, dt=mpc.config.dt)
    x = torch.zeros(1, NX, dtype=DTYPE)
    x[0, D] = 0.5
    xp = plant.initial_state(x)
    theta = torch.tensor([[1.0, 0.0, 1.0, 1.0, 1.0, 0.0]], dtype=DTYPE)
    times, records, solved_by = [], [], []
    warm = None  # the closed loop's warm start: each call from the previous one's answer
    with torch.no_grad():
        for _ in range(steps):
            x = plant.observe(xp)
            p = mpc.parametrization.resolve(theta, 1)
            xbar, ubar = mpc.linearization_point(x, p, warm)  # what the call below uses
            t0 = time.perf_counter()
            res = mpc(x, theta, warm=warm)
            times.append((time.perf_counter() - t0) * 1e3)
            warm = res.warm
            records.append((x.clone(), xbar.clone(), ubar.clone(), res.u.clone()))
            solved_by.append(res.info.solved_by[0])
            xp = plant.step(xp, res.u0)
    warm = times[1:]
    return {
        "median_ms": statistics.median(warm),
        "p90_ms": float(np.percentile(warm, 90)),
        "first_call_ms": times[0],
        "steps": steps,
        "final_d": float(plant.observe(xp)[0, D]),
        "warm_active_set_share": solved_by.count("warm_active_set") / max(len(solved_by), 1),
        "plant": "lmpcil.vehicle.NonlinearPlant",
        "records": records,
        "mpc": mpc,
        "theta": theta,
    }


def _sparse_qp(model: FrenetBicycle, x0, xbar, ubar, p, cfg: LaneKeepingConfig, vehicle):
    """The non-condensed QP (states and inputs as variables) of one linearization, numpy.

    Variables ``w = (x_0..x_N, u_0..u_{N-1})`` (``6 (N+1) + N``); rows: ``x_0 = x0``, the
    ``6 N`` dynamics equalities, then a box row on every variable (lane on ``d_k``, steering
    on ``delta_k``, rate on ``u_k``, infinite elsewhere). Returns ``(P_diag, q, A_data_coo,
    A_rows, A_cols, l, u, shape)``.
    """
    n = cfg.horizon
    x_next, a, bm = model.step_jacobians(xbar, ubar, p["stiffness_scale"])
    c = x_next - (a @ xbar.unsqueeze(-1)).squeeze(-1) - (bm @ ubar.unsqueeze(-1)).squeeze(-1)
    a, bm, c = a[0].numpy(), bm[0].numpy(), c[0].numpy()
    nxv = NX * (n + 1)
    nv = nxv + n
    pd = np.zeros(nv)
    q = np.zeros(nv)
    val = {k: float(v[0]) for k, v in p.items()}
    for k in range(1, n + 1):
        wd, ref = (val["W_d"], val["dbar"]) if k < n else (val["W_N"], val["dbar_N"])
        pd[NX * k + D] = 2.0 * wd
        q[NX * k + D] = -2.0 * wd * ref
        if k < n:
            pd[NX * k + TH] = 2.0 * val["W_th"]
    pd[nxv:] = 2.0 * val["W_dd"]
    rows, cols, data = [], [], []
    for i in range(NX):  # x_0 = x0
        rows.append(i)
        cols.append(i)
        data.append(1.0)
    for k in range(n):  # x_{k+1} - A_k x_k - B_k u_k = c_k
        r0 = NX * (k + 1)
        for i in range(NX):
            rows.append(r0 + i)
            cols.append(NX * (k + 1) + i)
            data.append(1.0)
            for j in range(NX):
                rows.append(r0 + i)
                cols.append(NX * k + j)
                data.append(-a[k, i, j])
            rows.append(r0 + i)
            cols.append(nxv + k)
            data.append(-bm[k, i, 0])
    neq = NX * (n + 1)
    for i in range(nv):
        rows.append(neq + i)
        cols.append(i)
        data.append(1.0)
    lo = np.full(neq + nv, -np.inf)
    up = np.full(neq + nv, np.inf)
    lo[:NX], up[:NX] = x0[0].numpy(), x0[0].numpy()
    lo[NX:neq], up[NX:neq] = c.reshape(-1), c.reshape(-1)
    half = float(cfg.lane_width) / 2.0 - val["lane_margin"]
    for k in range(1, n + 1):
        lo[neq + NX * k + D], up[neq + NX * k + D] = -half, half
        lo[neq + NX * k + DELTA] = -vehicle.delta_max
        up[neq + NX * k + DELTA] = vehicle.delta_max
    lo[neq + nxv :], up[neq + nxv :] = -vehicle.delta_rate_max, vehicle.delta_rate_max
    return (pd, q, np.array(data), np.array(rows), np.array(cols), lo, up, (neq + nv, nv))


def sparse_vs_condensed(closed_loop: dict, eps: float = 1e-6, qps: int = 100) -> dict:
    """OSQP warm update+solve of the sparse vs the condensed QP along the closed loop (N=20).

    The QPs are the first ``qps`` linearizations of :func:`closed_loop_step_times`, solved in
    sequence by one persistent OSQP object per form (``update`` of all values, warm start),
    ``eps_abs = eps_rel = eps``, no polishing. DAQP on the condensed QP for comparison.
    """
    import daqp

    mpc, theta = closed_loop["mpc"], closed_loop["theta"]
    cfg, vehicle, model = mpc.config, mpc.vehicle, mpc.model
    settings = {
        "verbose": False,
        "polishing": False,
        "warm_starting": True,
        "eps_abs": eps,
        "eps_rel": eps,
        "max_iter": 20000,
    }
    sparse_s, cond_s, daqp_s, assemble_s, cond_build_s, diffs = [], [], [], [], [], []
    sparse_it, cond_it = [], []
    sp_solver: Any = None
    cd_solver: Any = None
    perm = None
    n = cfg.horizon
    lo_c, lo_r = np.tril_indices(n)  # swapped: the upper triangle in column-major order
    ut = (lo_r, lo_c)
    for x0, xbar, ubar, _ in closed_loop["records"][:qps]:
        p = mpc.parametrization.resolve(theta, 1)
        t0 = time.perf_counter()
        sparse = _sparse_qp(model, x0, xbar, ubar, p, cfg, vehicle)
        assemble_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        qp = mpc.condense(x0, xbar, ubar, p)
        cond_build_s.append(time.perf_counter() - t0)
        H, g, C = qp.H[0].numpy(), qp.g[0].numpy(), qp.C[0].numpy()
        cl, cu = qp.lower[0].numpy(), qp.upper[0].numpy()
        dense = (H, g, C, cl, cu)
        if sp_solver is None:
            sp_solver, cd_solver, perm = _osqp_pair(sparse, dense, ut, settings)
            res_s, res_c = sp_solver.solve(), cd_solver.solve()
        else:
            res_s, res_c, t_s, t_c = _warm_solves(sp_solver, cd_solver, perm, sparse, dense, ut)
            sparse_s.append(t_s)
            cond_s.append(t_c)
            sparse_it.append(res_s.info.iter)
            cond_it.append(res_c.info.iter)
        gd = np.vstack((C, -C))
        t0 = time.perf_counter()
        xd, *_ = daqp.solve(H, g, gd, np.concatenate((cu, -cl)))
        daqp_s.append(time.perf_counter() - t0)
        u_sparse = res_s.x[NX * (n + 1) :]
        diffs.append(
            max(
                float(np.abs(u_sparse - res_c.x).max()),
                float(np.abs(np.asarray(xd) - res_c.x).max()),
            )
        )
    shape = sparse[-1]
    return {
        "sparse_vars": int(shape[1]),
        "sparse_rows": int(shape[0]),
        "condensed_vars": n,
        "condensed_rows": 3 * n,
        "sparse_solve_ms": 1e3 * statistics.median(sparse_s),
        "condensed_solve_ms": 1e3 * statistics.median(cond_s),
        "condensed_daqp_ms": 1e3 * statistics.median(daqp_s),
        "sparse_osqp_iters": statistics.median(sparse_it),
        "condensed_osqp_iters": statistics.median(cond_it),
        "sparse_assembly_ms_numpy_loops": 1e3 * statistics.median(assemble_s),
        "condense_torch_ms": 1e3 * statistics.median(cond_build_s),
        "max_solution_diff": max(diffs),
        "qps": len(cond_s),
        "eps": eps,
    }


def _osqp_pair(sparse: tuple, dense: tuple, ut, settings: dict):
    """The sparse and the condensed OSQP solvers, set up on the first QP, and the permutation
    of the sparse constraint values into CSC order."""
    import osqp
    import scipy.sparse as sp

    pd, q, data, rows, cols, lo, up, shape = sparse
    H, g, C, cl, cu = dense
    n = H.shape[0]
    a_csc = sp.csc_matrix((np.arange(1.0, len(data) + 1), (rows, cols)), shape=shape)
    perm = a_csc.data.astype(int) - 1
    sp_solver = osqp.OSQP()
    sp_solver.setup(
        sp.diags(pd, format="csc"),
        q,
        sp.csc_matrix((data[perm], a_csc.indices, a_csc.indptr), shape=shape),
        lo,
        up,
        **settings,
    )
    cd_solver = osqp.OSQP()
    # Dense patterns (explicit zeros kept), as lmpcil.mpc.backends.OSQPBackend sets them up.
    c_rows, c_cols = np.tile(np.arange(3 * n), n), np.repeat(np.arange(n), 3 * n)
    cd_solver.setup(
        sp.csc_matrix((H[ut], ut), shape=(n, n)),
        g,
        sp.csc_matrix((C.T.reshape(-1), (c_rows, c_cols)), shape=(3 * n, n)),
        cl,
        cu,
        **settings,
    )
    return sp_solver, cd_solver, perm


def _warm_solves(sp_solver, cd_solver, perm, sparse: tuple, dense: tuple, ut):
    """One timed warm update+solve of each form: ``(res_sparse, res_condensed, s_sparse,
    s_condensed)``."""
    _, q, data, _, _, lo, up, _ = sparse
    H, g, C, cl, cu = dense
    t0 = time.perf_counter()
    sp_solver.update(q=q, l=lo, u=up, Ax=data[perm])
    res_s = sp_solver.solve()
    t_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    cd_solver.update(
        Px=np.ascontiguousarray(H[ut]),
        q=g,
        Ax=np.ascontiguousarray(C.T.reshape(-1)),
        l=cl,
        u=cu,
    )
    res_c = cd_solver.solve()
    return res_s, res_c, t_s, time.perf_counter() - t0


def training_step_times(
    track,
    diffs: Sequence[DiffMethod] = ("kkt", "cvxpylayers"),
    batch: int = 10,
    steps: int = 100,
    t_start: int = 50,
    repeats: int = 2,
) -> list[dict]:
    """Time one MPC-BCO training step (closed-loop rollout + BPTT + Adam) per backward method:
    the median of ``repeats`` steps after one untimed step.

    Batch ``batch`` windows of ``steps`` steps (the paper's 10 s at 0.1 s), BPTT from
    ``t_start`` (5 s), static cost head, the Pacejka plant with the MPC model's Jacobians for
    the simulator gradient (``gradient="model"``, the experiments' default).
    """
    from ...learning import MPCPolicyNet, StaticHead, imitation_loss, rollout
    from ...vehicle import FrenetBicycle, NonlinearPlant

    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    model = FrenetBicycle(vehicle, track)
    problem = make_problem(track, batch, seed=7)
    x0 = problem.x0.clone()
    x0[:, D] = x0[:, D].clamp(-1.0, 1.0)
    x0[:, TH] = 0.0
    d_ref = torch.full((batch, steps + 1), -0.3, dtype=DTYPE)
    rows = []
    for diff in diffs:
        mpc = QPMPC(
            track, vehicle, LaneKeepingConfig(lane_width=LANE_WIDTH, layer=LayerConfig(diff=diff))
        )
        policy = MPCPolicyNet(StaticHead(LANE_WIDTH), mpc, track)
        opt = torch.optim.Adam(policy.parameters(), lr=0.05)
        times = []
        for k in range(repeats + 1):  # the first, untimed: imports, caches, compiled kernels
            t0 = time.perf_counter()
            opt.zero_grad()
            loss = imitation_loss(
                rollout(policy, plant, x0, steps, t_start, "model", model), d_ref, t_start
            )
            loss.backward()
            opt.step()
            if k:
                times.append(time.perf_counter() - t0)
        rows.append(
            {
                "backend": f"train-step-{diff}",
                "batch": batch,
                "horizon": 20,
                "forward_ms": None,
                "backward_ms": None,
                "grad_rel_err": None,
                "step_ms": 1e3 * float(np.median(times)),
                "rollout_steps": steps,
                "bptt_from_step": t_start,
                "repeats": repeats,
            }
        )
    return rows


__all__ = [
    "closed_loop_step_times",
    "kinematic_car_times",
    "plant_step_times",
    "sparse_vs_condensed",
    "training_step_times",
]
